"""How many labelled pictures of its own table does a lab need? The label-efficiency curve.

    .venv/bin/python benchmarks/label_efficiency.py -d DATASET --work DIR
        [--ns 0,5,10,25,50,100] [--test-seed 63] [--test-scale 2] [--no-scratch | --scratch-ns N,..]
        [--freeze none|backbone] [--lr X] [--steps S] [--select K] [--json] [--out F]

The lab's situation played on the simulator. The start model is DATASET's active grounding
model (trained on the default look); the lab's table is the shifted look (``render=shift``:
other tables and light, blur, camera pose, look-alike cans; docs/sim.md). For every N:

1. a lab data set ``DIR/lab-N`` of N shifted scenes per scene type is recorded (a seed of its
   own per N), exported with ``avg export`` (the simulator's true layouts are the labeller's
   boxes), and imported into a fresh data set ``DIR/labelled-N`` with ``avg build-dataset
   --import-annotations`` -- the path a lab's labels take;
2. ``train-grounding --init-from START`` fine-tunes on it (the few-example schedule) and, with
   ``--scratch`` (default), a network is trained from random weights with the same number of
   steps at the default learning rate;
3. both are scored on one fresh shifted test set (``DATASET/shift-seed<test-seed>``, the test
   split times ``--test-scale``), TRA per scene type with 95 % intervals.

N = 0 is the start model as it is. ``--select K`` adds, at N = K, the rows of labelling the
6K scenes that ``avg export --prelabel --select 6K`` picks out of a pool of 4K per type,
beside 6K taken at random from the same pool. Prints one table and, with ``--json``/``--out``,
the JSON. Minutes per fine-tune are this machine's (one torch thread).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TYPES = (1, 2, 3, 4, 5, 6)


def record_lab(parent: Path, folder: Path, per_type: int, seed: int) -> None:
    """``folder``: a data set with the parent's settings and ``per_type`` shifted scenes of
    every type (no audio)."""
    from avgcli.pipeline.init import run_init
    from avgcli.pipeline.record import RecordConfig, run_record

    if (folder / "manifest.json").is_file():
        return
    shutil.rmtree(folder, ignore_errors=True)
    run_init(folder, parent, seed=seed)
    for t in TYPES:
        r = run_record(
            RecordConfig(
                dataset=folder, scene=t, count=per_type, driver_options={"render": "shift"}
            )
        )
        if r.failed or r.interrupted:
            sys.exit(f"recording {folder} failed: {r.failed}")


def label(lab: Path, out: Path, select: int | None = None, model: Path | None = None) -> Path:
    """Export ``lab`` (true layouts: the labeller's answer; ``select``: only the K scenes per
    type the model is least sure of) and import it into the fresh data set ``out``."""
    from avgcli.pipeline.build_dataset import BuildDatasetConfig, run_build_dataset
    from avgcli.pipeline.export import ExportConfig, run_export
    from avgcli.pipeline.init import run_init

    if (out / "manifest.json").is_file() and (out / "tables").is_dir():
        return out
    shutil.rmtree(out, ignore_errors=True)
    exp = out.parent / f"{out.name}-export"
    shutil.rmtree(exp, ignore_errors=True)
    cfg = ExportConfig(dataset=lab, out=exp)
    if select is not None:  # simulated scenes export their true layouts: the labeller's answer
        cfg.prelabel, cfg.select, cfg.model = True, select, model
    run_export(cfg)
    run_init(out, lab)
    run_build_dataset(
        BuildDatasetConfig(
            dataset=out, import_annotations=exp / "annotations.json", images=exp / "images"
        ),
        note=lambda s: None,
    )
    return out


def random_subset(lab: Path, out_lab: Path, per_type: int, seed: int) -> Path:
    """A copy of the lab data set keeping ``per_type`` x 6 of its scenes, drawn at random."""
    import numpy as np

    from avgcli.manifest.io import Dataset

    if (out_lab / "manifest.json").is_file():
        return out_lab
    shutil.copytree(lab, out_lab)
    ds = Dataset.open(out_lab)
    rng = np.random.default_rng(seed)
    with ds.transaction() as m:
        recs = [r for r in m.recordings if r.kind == "scene"]
        pick = set(rng.choice(len(recs), per_type * len(TYPES), replace=False).tolist())
        keep = [r for i, r in enumerate(recs) if i in pick]
        m.recordings = [r for r in m.recordings if r.kind != "scene"] + keep
    return out_lab


def train(ds: Path, name: str, start: Path | None, a: argparse.Namespace) -> tuple[Path, float]:
    from avgcli.grounding.finetune import FINETUNE
    from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

    folder = ds / "models" / name
    t0 = time.perf_counter()
    if not (folder / "weights.pt").is_file():
        cfg = TrainGroundingConfig(
            dataset=ds, out=name, retries=0, min_val_tra=0.0,
            init_from=start, freeze=a.freeze if start else None,
            lr=a.lr if start else None,  # from random weights: the default rate
            steps=a.steps or FINETUNE["steps"],  # the same number of steps for both
        )  # fmt: skip
        run_train_grounding(cfg)
    return folder, time.perf_counter() - t0


def score(test: Any, folder: Path) -> dict[str, Any]:
    from avgcli.grounding.evaluate import evaluate_grounding

    g = evaluate_grounding(test, folder, None)
    return {"tra": g["tra"], "tra_ci": g.get("tra_ci"), "tra_all": g["tra_all"]}


def markdown(rows: dict[str, Any]) -> str:
    """The curve as a table: TRA per scene type (%), the mean, minutes of training."""
    lines = ["| labelled scenes per type | start | " + " | ".join(f"type {t}" for t in TYPES)
             + " | mean | minutes |", "|---|---|" + "---|" * (len(TYPES) + 2)]  # fmt: skip
    for n, row in rows.items():
        for how, r in row.items():
            tra = [r["tra"].get(str(t)) for t in TYPES]
            cells = ["–" if v is None else f"{100 * v:.1f}" for v in tra]
            vals = [v for v in tra if v is not None]
            mean = f"{100 * sum(vals) / len(vals):.1f}" if vals else "–"
            lines.append(f"| {n} | {how} | " + " | ".join(cells)
                         + f" | {mean} | {r.get('minutes', '–')} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--ns", default="0,5,10,25,50,100")
    ap.add_argument("--test-seed", type=int, default=63)
    ap.add_argument("--test-scale", type=int, default=2)
    ap.add_argument("--no-scratch", action="store_true")
    ap.add_argument("--scratch-ns", default=None, help="train from scratch at these N only")
    ap.add_argument("--freeze", default=None)
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--select", type=int, default=None)
    ap.add_argument("--seed", type=int, default=11, help="seed of the lab recordings")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.bench import prepare_bench
    from avgcli.pipeline.models import model_dir
    from avgcli.seeding import stable_seed

    parent = Dataset.open(a.dataset)
    start = model_dir(parent, "grounding", None, "--grounding-model")
    test = prepare_bench(parent, a.test_scale, seed=a.test_seed, look="shift")
    a.work.mkdir(parents=True, exist_ok=True)
    rows: dict[str, Any] = {"0": {"finetune": score(test, start)}}
    print(f"N=0: TRA {rows['0']['finetune']['tra']}", flush=True)
    for n in [int(x) for x in a.ns.split(",") if int(x) > 0]:
        lab = a.work / f"lab-{n}"
        record_lab(a.dataset, lab, n, stable_seed(a.seed, "lab", n))
        ds = label(lab, a.work / f"labelled-{n}")
        row: dict[str, Any] = {}
        folder, secs = train(ds, "ft", start, a)
        row["finetune"] = score(test, folder) | {"minutes": round(secs / 60, 2)}
        if not a.no_scratch and (a.scratch_ns is None or str(n) in a.scratch_ns.split(",")):
            folder, secs = train(ds, "scratch", None, a)
            row["scratch"] = score(test, folder) | {"minutes": round(secs / 60, 2)}
        rows[str(n)] = row
        print(f"N={n}: " + json.dumps({k: v["tra"] for k, v in row.items()}), flush=True)
    if a.select:
        k = a.select
        pool = a.work / f"pool-{k}"
        record_lab(a.dataset, pool, 4 * k, stable_seed(a.seed, "pool", k))
        chosen = label(pool, a.work / f"selected-{k}", select=k * len(TYPES), model=start)
        folder, secs = train(chosen, "ft", start, a)
        rnd = label(random_subset(pool, a.work / f"pool-{k}-random", k, a.seed),
                    a.work / f"random-{k}")  # fmt: skip
        folder_r, secs_r = train(rnd, "ft", start, a)
        rows[f"select-{k}"] = {
            "selected": score(test, folder) | {"minutes": round(secs / 60, 2)},
            "random": score(test, folder_r) | {"minutes": round(secs_r / 60, 2)},
        }
        print(f"select {k}: " + json.dumps({q: v["tra"] for q, v in rows[f"select-{k}"].items()}))
    out = {"start_model": str(start), "test_set": str(test.root), "rows": rows}
    print(markdown(rows))
    if a.out:
        a.out.write_text(json.dumps(out, indent=2))
    if a.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
