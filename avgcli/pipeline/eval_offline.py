"""``avg eval-offline``: the paper's offline experiments in one report.

* ``--audio-only``: Table I (:mod:`avgcli.pipeline.eval_audio`);
* ``--grounding-only``: TRA per scene type and instruction type, held-out phrasings, the
  candidate head's COCO mAP@[.5:.95] and mAP@0.5 (pycocotools' COCOeval)
  (:func:`avgcli.grounding.evaluate.evaluate_grounding`);
* no flag: Table I, the grounding metrics and Table III (:mod:`avgcli.pipeline.eval_system`),
  all into one report folder; ``--scene N`` restricts Table III to scene type N;
* ``--compare``: Table I of the paper recipe's model and the best one side by side, and
  Table III of the paper's system and ours on the same instructions and clips
  (:mod:`avgcli.pipeline.systems`; ``"table3_compare"`` in the JSON).

Every fraction comes with its 95 % interval ``x_ci`` (:mod:`avgcli.stats`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgcli.errors import UsageError, on_disk_full
from avgcli.manifest.io import Dataset
from avgcli.pipeline.models import model_dir
from avgcli.pipeline.systems import ListenSettings
from avgcli.report import Report
from avgcli.stats import fmt

Progress = Callable[[int, int, str], None]


@dataclass
class EvalOfflineConfig:
    dataset: Path = Path("datasets/paper")
    audio_only: bool = False
    grounding_only: bool = False
    scene: int | None = None
    model: str | None = None  # audio model key or folder
    grounding_model: Path | None = None
    report: Path | None = None
    compare: bool = False
    split: str = "test"
    method: str | None = None
    limit: int | None = None
    observer: Any = None  # sees each grounding test instruction (avgcli.view.scenes)
    paper_model: str | None = None  # --compare: the paper system's audio model
    bench: bool = False  # also evaluate on the bench set (avgcli.pipeline.bench)
    bench_scale: int = 10  # the bench set is this many times the test split
    bench_seed: int | None = None  # another bench set from this seed (DATASET/bench-seedN)
    phrasings: Path | None = None  # re-word the test instructions with this file's phrasings
    shift: bool = False  # also score grounding on shifted-look test scenes (pipeline.shift)
    shift_seed: int | None = None  # another shift set from this seed (DATASET/shift-seedN)
    listen: ListenSettings | None = None  # active listening: --confidence, --max-actions
    same_grounding: bool = False  # --compare: both systems ground as ours (listening alone)
    hold_out: str | None = None  # --audio-only: the model was trained without this contents
    device: str = "cpu"  # where the networks run: cpu, cuda, cuda:N or auto (compute.py)


@on_disk_full(  # a bench set being recorded says more (record resumes)
    saved="the recordings and models are untouched",
    rerun="run the same command again: it evaluates again from the start",
)
def run_eval_offline(cfg: EvalOfflineConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Run the parts ``cfg`` asks for; returns the JSON result plus ``markdown`` to print. The
    networks run on ``cfg.device`` (:func:`avgcli.compute.using`)."""
    from avgcli import compute

    if cfg.audio_only and cfg.grounding_only:
        raise UsageError("--audio-only and --grounding-only exclude each other; pick one")
    with compute.using(cfg.device):
        return _run_eval_offline(cfg, progress)


def _run_eval_offline(cfg: EvalOfflineConfig, progress: Progress | None) -> dict[str, Any]:
    from avgcli.pipeline.eval_audio import EvalAudioConfig, run_eval_audio

    if cfg.audio_only and cfg.scene is not None:
        raise UsageError("--scene restricts Table III; it does not go with --audio-only")
    if cfg.observer is not None and cfg.audio_only:
        raise UsageError("--rrd logs the grounding test scenes; it does not go with --audio-only")
    if cfg.observer is not None and cfg.scene is not None:
        raise UsageError("--rrd logs the grounding test scenes of all types; drop --scene")
    if cfg.hold_out is not None and not cfg.audio_only:
        raise UsageError(
            "--hold-out scores a model trained without one contents; it goes with --audio-only"
        )
    if cfg.same_grounding and not cfg.compare:
        raise UsageError("--same-grounding goes with --compare")
    if cfg.paper_model is not None and not cfg.compare:
        raise UsageError("--paper-model names the paper system's model; it goes with --compare")
    if not cfg.bench and (cfg.bench_seed is not None or cfg.bench_scale != 10):
        raise UsageError("--bench-scale and --bench-seed go with --bench")
    if cfg.shift_seed is not None and not cfg.shift:
        raise UsageError("--shift-seed goes with --shift")
    if cfg.shift:
        from avgcli.pipeline.shift import shift_usage

        shift_usage(cfg.audio_only, cfg.scene, cfg.phrasings)
    ds = Dataset.open(cfg.dataset)
    if cfg.shift:
        from avgcli.pipeline.shift import check_shift

        check_shift(ds, cfg.shift_seed)
    if cfg.bench:  # refuse a bad --bench-scale / --bench-seed before anything is evaluated
        from avgcli.pipeline.bench import check_bench

        check_bench(ds, cfg.bench_scale, cfg.bench_seed)
    rewrite = None
    if cfg.phrasings is not None:
        from avgcli.grounding.phrasings import Rephraser

        if cfg.audio_only:
            raise UsageError("--phrasings re-words instructions; it does not go with --audio-only")
        rewrite = Rephraser.load(cfg.phrasings, ds.manifest)
    report_dir = cfg.report or ds.root / "reports" / "eval-offline"
    out: dict[str, Any] = {}
    md: list[str] = []
    want_table1 = not cfg.grounding_only and cfg.scene is None
    want_grounding = cfg.grounding_only
    want_table3 = not cfg.audio_only and not cfg.grounding_only
    if want_table1 or cfg.audio_only:
        audio = run_eval_audio(
            EvalAudioConfig(
                dataset=cfg.dataset,
                model=cfg.model,
                report=report_dir,
                compare=cfg.compare,
                split=cfg.split,
                method=cfg.method,
                paper_model=cfg.paper_model,
                hold_out=cfg.hold_out,
            ),
            progress=progress,
        )
        md.append(audio.pop("markdown"))
        if "unknown" in audio:
            from avgcli.pipeline.eval_unknown import unknown_markdown

            md.append(unknown_markdown(audio["unknown"]))
        out.update({k: v for k, v in audio.items() if k != "report_dir"})
        if cfg.compare:  # how each system's listening decides a bottle, and calibration
            from avgcli.pipeline.listening import listening_section

            rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
            out["listening"], text = listening_section(
                ds, ds, cfg.split, rep, cfg.listen, cfg.paper_model, cfg.model,
                f"Listening: decisions against actions, calibration ({cfg.split} split)",
            )  # fmt: skip
            rep.write()
            md.append(text)
    scored: dict[tuple[str, str], Any] = {}  # the test split scored once, for Table III too
    if want_grounding or (want_table3 and cfg.scene is None):
        from avgcli.grounding.evaluate import evaluate_grounding

        g_dir = model_dir(ds, "grounding", cfg.grounding_model, "--grounding-model")
        rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
        # Re-worded instructions get sections of their own: one report can hold both.
        name = cfg.phrasings.name if cfg.phrasings is not None else None
        grounding = evaluate_grounding(
            ds, g_dir, rep, scored=scored, observer=cfg.observer, rewrite=rewrite,
            section="Grounding" if name is None else f"Grounding, instructions re-worded by {name}",
            key="grounding" if name is None else "phrasings.grounding",
        )
        if rewrite is not None:
            rep.add_section(f"Phrasings: {name}", _phrasings_markdown(rewrite.summary()))
            rep.set("phrasings.summary", rewrite.summary())
        out["grounding"] = grounding
        md.append(_grounding_markdown(grounding))
        if cfg.shift:
            from avgcli.pipeline.shift import run_shift

            out["shift"], text = run_shift(ds, g_dir, grounding, rep, progress, cfg.shift_seed)
            md.append(text)
        rep.write()
    if want_table3 and cfg.compare:
        out["table3_compare"] = _table3_compare(
            cfg, ds, report_dir, md, progress, scored if rewrite is None else {}, rewrite
        )
    elif want_table3:
        from avgcli.pipeline.eval_audio import resolve_model
        from avgcli.pipeline.eval_system import Table3Config, run_table3, table3_markdown

        audio_dir = resolve_model(ds, cfg.model)[1] if cfg.model is not None else None
        rows = run_table3(
            Table3Config(
                dataset=cfg.dataset,
                scene=cfg.scene,
                audio_model=audio_dir,
                grounding_model=cfg.grounding_model,
                limit=cfg.limit,
                # re-worded instructions are grounded again (their texts are drawn anew)
                scored=scored if scored and rewrite is None else None,
                rewrite=rewrite,
                listen=cfg.listen,
            ),
            progress=progress,
        )
        table = table3_markdown(rows)
        rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
        rep.add_section(
            "Table III: the audio-visual system (offline, test split)",
            table + "\n\nTRA: grounding right; ARA: audio decisions right; OTSR: whole task "
            "right (docs/task.md). The paper's numbers are given for reference.",
        )
        rep.set("table3", rows)
        rep.write()
        out["table3"] = rows
        md.append("Table III: the audio-visual system (offline, test split)\n\n" + table)
    if cfg.bench:
        out["bench"] = _bench(cfg, ds, report_dir, md, progress)
    if rewrite is not None:
        out["phrasings"] = rewrite.summary()
        md.append(_phrasings_markdown(out["phrasings"]))
    out["report_dir"] = str(report_dir)
    out["markdown"] = "\n\n".join(md)
    _check_keys(out)
    return out


def _bench(
    cfg: EvalOfflineConfig,
    ds: Dataset,
    report_dir: Path,
    md: list[str],
    progress: Progress | None,
) -> dict[str, Any]:
    """The same parts on the bench set, with the models resolved on ``ds``."""
    from avgcli.pipeline.bench import run_bench
    from avgcli.pipeline.eval_audio import EvalAudioConfig, audio_models

    want_table1 = not cfg.grounding_only and cfg.scene is None
    want_table3 = not cfg.audio_only and not cfg.grounding_only
    audio = (
        audio_models(
            ds,
            EvalAudioConfig(
                dataset=cfg.dataset, model=cfg.model, compare=cfg.compare,
                paper_model=cfg.paper_model,
            ),
        )
        if want_table1
        else {}
    )
    rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
    result, text = run_bench(
        ds,
        cfg.bench_scale,
        {"table1": want_table1, "grounding": cfg.grounding_only, "table3": want_table3},
        {
            "audio": {label: folder for label, (_, folder) in audio.items()},
            "compare": cfg.compare,
            "method": cfg.method,
            "model": cfg.model,
            "paper_model": cfg.paper_model,
            "listen": cfg.listen,
            "same_grounding": cfg.same_grounding,
            "grounding": cfg.grounding_model,
            "scene": cfg.scene,
            "limit": cfg.limit,
        },
        rep,
        progress,
        cfg.bench_seed,
    )
    rep.write()
    md.append(text)
    return result


def _table3_compare(
    cfg: EvalOfflineConfig,
    ds: Dataset,
    report_dir: Path,
    md: list[str],
    progress: Progress | None,
    scored: dict[tuple[str, str], Any],
    rewrite: Any = None,
) -> dict[str, Any]:
    """Table III for the paper's system and ours, one report section and one table."""
    from avgcli.pipeline.eval_system import (
        Table3Config,
        run_table3_compare,
        table3_compare_markdown,
    )

    result = run_table3_compare(
        Table3Config(
            dataset=cfg.dataset,
            scene=cfg.scene,
            audio_model=cfg.model,  # type: ignore[arg-type]
            grounding_model=cfg.grounding_model,
            limit=cfg.limit,
            paper_model=cfg.paper_model,
            scored=scored or None,
            rewrite=rewrite,
            listen=cfg.listen,
            same_grounding=cfg.same_grounding,
        ),
        progress=progress,
    )
    table = table3_compare_markdown(result)
    title = "Table III: the paper's system and ours (offline, test split, same instructions)"
    rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
    rep.add_section(
        title,
        table + "\n\nTRA: grounding right; ARA: audio decisions right; OTSR: whole task "
        "right (docs/task.md). The paper's system: the paper recipe's model, all four actions, "
        "majority vote; ours: the best recipe's model, active listening (posterior fusion).",
    )
    rep.set("table3_compare", result)
    rep.write()
    md.append(title + "\n\n" + table)
    return result


def _grounding_markdown(g: dict[str, Any]) -> str:
    cis = g.get("tra_ci", {})
    rows = [
        f"| scene {k} | {fmt(v, cis.get(k))} | {g['n'].get(k, 0)} |" for k, v in g["tra"].items()
    ]
    held = fmt(g["tra_heldout_phrasings"], g.get("tra_heldout_phrasings_ci"))
    return "\n".join(
        [
            "Grounding (test split): target recognition accuracy",
            "",
            "| scene type | TRA [95 % CI] | n |",
            "|---|---|---|",
            *rows,
            f"| held-out phrasings | {g['tra_heldout_phrasings']:.1%} | {g.get('n_heldout', '')} |",
            f"| candidate head mAP@0.5 (COCOeval) | {_pct(g.get('map50'))} | |",
            f"| candidate head mAP@[.5:.95] (COCOeval) | {_pct(g.get('map'))} | |",
            f"| held-out phrasings | {held} | {g.get('n_heldout', '')} |",
            f"| candidate head mAP@0.5 | {fmt(g['map50'])} | |",
        ]
    )


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.1%}"


def _phrasings_markdown(p: dict[str, Any]) -> str:
    acc = "-" if p["parse_accuracy"] is None else f"{p['parse_accuracy']:.1%}"
    return (
        f"Phrasings {p['file']}: the test instructions re-worded ({p['n']}); parse accuracy "
        f"{acc}. This run's TRA (and Table III, if evaluated) are on these sentences."
    )


def _check_keys(out: dict[str, Any]) -> None:
    if not any(k in out for k in ("table1", "compare", "grounding", "table3", "table3_compare")):
        raise UsageError("nothing to evaluate; see `avg eval-offline --help`")
