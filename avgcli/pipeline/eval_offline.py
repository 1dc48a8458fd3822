"""``avg eval-offline``: the paper's offline experiments in one report.

* ``--audio-only``: Table I (:mod:`avgcli.pipeline.eval_audio`);
* ``--grounding-only``: TRA per scene type and instruction type, held-out phrasings, mAP@0.5
  (:func:`avgcli.grounding.evaluate.evaluate_grounding`);
* no flag: Table I, the grounding metrics and Table III (:mod:`avgcli.pipeline.eval_system`),
  all into one report folder; ``--scene N`` restricts Table III to scene type N.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.pipeline.models import model_dir
from avgcli.report import Report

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
    phrasings: Path | None = None  # re-word the test instructions with this file's phrasings


def run_eval_offline(cfg: EvalOfflineConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Run the parts ``cfg`` asks for; returns the JSON result plus ``markdown`` to print."""
    from avgcli.pipeline.eval_audio import EvalAudioConfig, run_eval_audio

    if cfg.audio_only and cfg.grounding_only:
        raise UsageError("--audio-only and --grounding-only exclude each other; pick one")
    if cfg.audio_only and cfg.scene is not None:
        raise UsageError("--scene restricts Table III; it does not go with --audio-only")
    ds = Dataset.open(cfg.dataset)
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
            ),
            progress=progress,
        )
        md.append(audio.pop("markdown"))
        out.update({k: v for k, v in audio.items() if k != "report_dir"})
    if want_grounding or (want_table3 and cfg.scene is None):
        from avgcli.grounding.evaluate import evaluate_grounding

        g_dir = model_dir(ds, "grounding", cfg.grounding_model, "--grounding-model")
        rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
        grounding = evaluate_grounding(ds, g_dir, rep, rewrite=rewrite)
        rep.write()
        out["grounding"] = grounding
        md.append(_grounding_markdown(grounding))
    if want_table3:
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
                rewrite=rewrite,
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
    if rewrite is not None:
        out["phrasings"] = rewrite.summary()
        md.append(_phrasings_markdown(out["phrasings"]))
    out["report_dir"] = str(report_dir)
    out["markdown"] = "\n\n".join(md)
    _check_keys(out)
    return out


def _grounding_markdown(g: dict[str, Any]) -> str:
    rows = [f"| scene {k} | {v:.1%} | {g['n'].get(k, 0)} |" for k, v in g["tra"].items()]
    return "\n".join(
        [
            "Grounding (test split): target recognition accuracy",
            "",
            "| scene type | TRA | n |",
            "|---|---|---|",
            *rows,
            f"| held-out phrasings | {g['tra_heldout_phrasings']:.1%} | {g.get('n_heldout', '')} |",
            f"| candidate head mAP@0.5 | {g['map50']:.1%} | |",
        ]
    )


def _phrasings_markdown(p: dict[str, Any]) -> str:
    acc = "-" if p["parse_accuracy"] is None else f"{p['parse_accuracy']:.1%}"
    return (
        f"Phrasings {p['file']}: the test instructions re-worded ({p['n']}); parse accuracy "
        f"{acc}. TRA and Table III above are on these sentences."
    )


def _check_keys(out: dict[str, Any]) -> None:
    if not any(k in out for k in ("table1", "compare", "grounding", "table3")):
        raise UsageError("nothing to evaluate; see `avg eval-offline --help`")
