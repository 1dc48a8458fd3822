"""``avg eval-offline --bench``: a larger test set beside the paper-sized one.

The paper's protocol tests 48 bottles and 18-288 instructions per scene type, so one bottle
moves Table I by 2.1 points. The bench set is ``K`` times (``--bench-scale``, default 10) the
data set's own test split, recorded from fresh seeds into a separate data set folder
``DATASET/bench/`` with the same manifest settings:

* audio: ``K x`` the test takes per content (all four actions each), i.e. ``K x`` the test
  bottles; every bench clip is a test clip;
* scenes: ``K x`` the recorded test scenes of each scene type; instructions: ``K x`` the test
  instructions of each instruction type, drawn on them with every phrasing (held-out ones too);
* seeds: the bench data set's seed is ``stable_seed(parent seed, "bench")``, so no bench
  bottle or scene is one of the data set's own (train, val or test); ``--bench-seed N`` makes
  another bench set from seed N in ``DATASET/bench-seedN/`` (a second seed that played no part
  in the design).

Nothing of the parent data set changes: its models are evaluated on the bench set as they are
(active listening still calibrates on the parent's validation split). The first run records and
builds the set (``bench/bench.json`` notes the scale and seeds); later runs reuse it.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from avgcli.errors import UsageError
from avgcli.fsio import atomic_write_json
from avgcli.manifest.io import MANIFEST_NAME, Dataset, load_manifest, save_manifest
from avgcli.manifest.schema import Manifest, Provenance, SplitCounts
from avgcli.seeding import stable_seed
from avgcli.tables import read_table

Progress = Callable[[int, int, str], None]
BENCH_DIR = "bench"
SHIFT_DIR = "shift"
STAMP = "bench.json"
#: The looks a derived test set can be recorded in: ``None`` the data set's own (the bench
#: set), ``"shift"`` the domain-shifted test style (``--driver-opt render=shift``, docs/sim.md).
LOOKS = (None, "shift")


def bench_folder(parent: Dataset, seed: int | None = None, look: str | None = None) -> Path:
    """``DATASET/bench`` for the default seed, ``DATASET/bench-seed<N>`` for ``--bench-seed N``;
    ``DATASET/shift[-seed<N>]`` for the shifted look."""
    base = BENCH_DIR if look is None else SHIFT_DIR
    return parent.root / (base if seed is None else f"{base}-seed{seed}")


def bench_plan(
    parent: Dataset, scale: int, seed: int | None = None, look: str | None = None
) -> dict[str, Any]:
    """What the bench set holds: ``{"scale", "seed", "takes", "scenes": {type: n},
    "instructions": {itype: n}}``, ``scale`` times the parent's test split, from ``seed``
    (default ``stable_seed(parent seed, "bench")``, or ``"shift"`` for the shifted look, which
    also adds ``"render": "shift"`` and records no audio)."""
    if scale < 1:
        raise UsageError(f"--bench-scale {scale} must be at least 1")
    m = parent.manifest
    if seed is not None and seed == m.provenance.seed:
        raise UsageError(
            f"--bench-seed {seed} is the data set's own seed; its bottles and scenes would be "
            "the data set's own. Pick another seed"
        )
    if "audio" in m.tables:
        t = read_table(parent, "audio", columns=["object", "take", "split"]).to_pydict()
        groups = {(o, k) for o, k, s in zip(t["object"], t["take"], t["split"], strict=True)
                  if s == "test"}
        per_content = max(1, round(len(groups) / max(1, len({o for o, _ in groups}))))
    else:
        per_content = max(1, round(m.protocol.takes * m.splits.test))
    scenes: dict[int, int] = {}
    for st, n in Counter(
        r.scene_type for r in m.recordings if r.kind == "scene" and r.split == "test"
    ).items():
        if st is not None:
            scenes[int(st)] = scale * n
    instructions: dict[str, int] = {}
    if "instructions" in m.tables:
        t = read_table(parent, "instructions", columns=["type", "split"]).to_pydict()
        for kind, n in Counter(
            k for k, s in zip(t["type"], t["split"], strict=True) if s == "test"
        ).items():
            instructions[str(kind)] = scale * n
    plan: dict[str, Any] = {
        "scale": scale,
        "parent_seed": m.provenance.seed,
        "seed": stable_seed(m.provenance.seed, look or "bench") if seed is None else seed,
        "takes": scale * per_content,
        "scenes": {str(k): v for k, v in sorted(scenes.items())},
        "instructions": instructions,
    }
    if look is not None:
        plan["render"] = look
    return plan


def _bench_manifest(m: Manifest, plan: dict[str, Any]) -> Manifest:
    b = m.model_copy(deep=True)
    look = plan.get("render")
    b.name = f"{m.name}-{look or 'bench'}"
    b.description = (
        f"{'Shifted-look' if look else 'Bench'} test set of {m.name}: {plan['scale']}x its "
        f"test split from seed {plan['seed']}"
        + (f", scenes recorded with --driver-opt render={look}." if look else ".")
    )
    b.active_models, b.models, b.recordings, b.tables = {}, {}, [], {}
    b.protocol.takes = plan["takes"]
    for st in b.scene_types:
        st.scenes = SplitCounts(train=0, val=0, test=int(plan["scenes"].get(str(st.id), 0)))
    if b.instructions is not None:
        for kind in list(b.instructions.counts):
            want = int(plan["instructions"].get(kind, 0))
            b.instructions.counts[kind] = SplitCounts(train=0, val=0, test=want)
    b.provenance = Provenance(avg_version=m.provenance.avg_version, seed=plan["seed"])
    return b


def check_bench(
    parent: Dataset, scale: int, seed: int | None = None, look: str | None = None
) -> tuple[dict[str, Any], bool]:
    """``(plan, built)``: the bench plan and whether its folder already holds it, built.

    Raises:
        UsageError: bad ``scale`` or ``seed``, or the folder holds another bench set (made with
            another scale or from other test splits) or something else.
    """
    plan = bench_plan(parent, scale, seed, look)
    folder = bench_folder(parent, seed, look)
    stamp = folder / STAMP
    if stamp.is_file():
        old = json.loads(stamp.read_text())
        if {k: old.get(k) for k in plan} != plan:
            raise UsageError(
                f"{folder} holds a bench set made with --bench-scale {old.get('scale')} from "
                f"other test splits; remove the folder to make a new one"
            )
        return plan, bool(old.get("built"))
    if (folder / MANIFEST_NAME).exists():
        raise UsageError(f"{folder} exists but is no bench set of {parent.root}; move it away")
    return plan, False


def prepare_bench(
    parent: Dataset, scale: int, progress: Progress | None = None, seed: int | None = None,
    look: str | None = None,
) -> Dataset:
    """The bench data set of ``parent`` (recorded and built on the first call).

    Raises:
        UsageError: ``DATASET/bench`` exists with another scale or seed (says to remove it),
            or the parent has no test split to scale.
    """
    from avgcli.pipeline.build_dataset import BuildDatasetConfig, run_build_dataset
    from avgcli.pipeline.record import RecordConfig, run_record

    plan, built = check_bench(parent, scale, seed, look)
    folder = bench_folder(parent, seed, look)
    stamp = folder / STAMP
    if built:
        return Dataset.open(folder)
    if not (folder / MANIFEST_NAME).exists():
        folder.mkdir(parents=True, exist_ok=True)
        save_manifest(folder, _bench_manifest(load_manifest(parent.root), plan))
    atomic_write_json(stamp, {**plan, "built": False})
    results = []
    if "audio" in parent.manifest.tables and look is None:
        results.append(run_record(RecordConfig(dataset=folder, all=True), progress))
    options = {"render": look} if look is not None else {}
    for st in plan["scenes"]:
        results.append(run_record(
            RecordConfig(dataset=folder, scene=int(st), driver_options=dict(options)), progress
        ))
    for r in results:
        if r.interrupted or r.failed:
            raise UsageError(
                f"recording the bench set stopped ({r.failed or 'interrupted'}); run the same "
                "command again to resume"
            )
    run_build_dataset(BuildDatasetConfig(dataset=folder), progress, note=lambda _: None)
    atomic_write_json(stamp, {**plan, "built": True})
    return Dataset.open(folder)


def run_bench(
    parent: Dataset,
    scale: int,
    parts: dict[str, bool],
    models: dict[str, Any],
    report: Any,
    progress: Progress | None = None,
    seed: int | None = None,
) -> tuple[dict[str, Any], str]:
    """Evaluate ``parent``'s models on its bench set: Table I (``parts["table1"]``), the
    grounding TRA (``parts["grounding"]``) and Table III (``parts["table3"]``).

    ``models``: ``{"audio": {label: folder}, "compare": bool, "method": str | None,
    "paper_model": ref, "model": ref, "grounding": ref, "scene": N, "limit": n}``, as
    eval-offline resolved them on the parent. ``report``: an :class:`avgcli.report.Report`
    that gets the bench sections. Returns the ``"bench"`` JSON object and its Markdown.
    """
    from avgcli.audio.table import load_audio
    from avgcli.pipeline.eval_audio import compare_markdown, evaluate_model, table1_markdown

    bench = prepare_bench(parent, scale, progress, seed)
    plan = json.loads((bench.root / STAMP).read_text())
    out: dict[str, Any] = {
        "dataset": str(bench.root),
        "scale": scale,
        "seed": plan["seed"],
        "takes_per_content": plan["takes"],
        "scenes": plan["scenes"],
    }
    md: list[str] = []
    head = f"Bench ({scale}x the test split, seed {plan['seed']})"
    if parts.get("table1") and "audio" in bench.manifest.tables:
        data = load_audio(bench)
        tables = {}
        for label, folder in models["audio"].items():
            _, t = evaluate_model(bench, data, folder, "all", models.get("method"))
            tables[label] = t
        first = next(iter(tables.values()))
        out["bottles"] = first["bottles"]
        if models.get("compare"):
            out["compare"] = {
                k: {"rows": t["rows"], "average": t["average"], "method": t["method"]}
                for k, t in tables.items()
            }
            table = compare_markdown(tables)
        else:
            out["table1"] = {"rows": first["rows"], "average": first["average"]}
            table = table1_markdown(first)
        title = f"{head}: Table I, {first['bottles']} bottles"
        report.add_section(title, table)
        report.set("bench.table1" if not models.get("compare") else "bench.compare",
                   out.get("table1") or out["compare"])
        md.append(f"{title}\n\n{table}")
        if models.get("compare"):
            from avgcli.pipeline.listening import listening_section

            out["listening"], text = listening_section(
                parent, bench, "all", report, models.get("listen"), models.get("paper_model"),
                models.get("model"), f"{head}: listening, decisions against actions",
                prefix="bench_",
            )  # fmt: skip
            md.append(text)
    if parts.get("grounding"):
        from avgcli.grounding.evaluate import evaluate_grounding
        from avgcli.pipeline.models import model_dir

        g_dir = model_dir(parent, "grounding", models.get("grounding"), "--grounding-model")
        g = evaluate_grounding(bench, g_dir, None)
        out["grounding"] = g
        rows = [f"| scene {k} | {_fmt(v, g['tra_ci'].get(k))} | {g['n'].get(k, 0)} |"
                for k, v in g["tra"].items()]
        table = "\n".join(["| scene type | TRA [95 % CI] | n |", "|---|---|---|", *rows])
        report.add_section(f"{head}: grounding", table)
        report.set("bench.grounding", g)
        md.append(f"{head}: grounding\n\n{table}")
    if parts.get("table3"):
        from avgcli.pipeline.eval_system import (
            Table3Config,
            run_table3,
            run_table3_compare,
            table3_compare_markdown,
            table3_markdown,
        )

        cfg = Table3Config(
            dataset=bench.root,
            scene=models.get("scene"),
            audio_model=models.get("model"),
            grounding_model=models.get("grounding"),
            limit=models.get("limit"),
            paper_model=models.get("paper_model"),
            listen=models.get("listen"),
            same_grounding=bool(models.get("same_grounding")),
            clip_split="all",
            model_dataset=parent.root,
        )
        if models.get("compare"):
            result = run_table3_compare(cfg, progress)
            out["table3_compare"] = result
            table = table3_compare_markdown(result)
            n = result["paired"]["instructions"]
        else:
            rows3 = run_table3(cfg, progress)
            out["table3"] = rows3
            table = table3_markdown(rows3)
            n = sum(r["n"] for r in rows3)
        out["instructions"] = n
        report.add_section(f"{head}: Table III, {n} instructions", table)
        report.set("bench.table3_compare" if models.get("compare") else "bench.table3",
                   out.get("table3_compare") or out.get("table3"))
        md.append(f"{head}: Table III, {n} instructions\n\n{table}")
    return out, "\n\n".join(md)


def _fmt(x: float, ci: list[float] | None) -> str:
    from avgcli.stats import fmt

    return fmt(x, ci)
