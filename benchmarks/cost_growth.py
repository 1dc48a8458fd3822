"""How the cost of training and evaluation grows with the work, on this machine, in one run.

    .venv/bin/python benchmarks/cost_growth.py --work /tmp/growth [--scales 1 2 4] [--tiny]

* ``train-grounding``: seconds per epoch on data sets of 1x, 2x and 4x the demo's training
  scenes (every scene type's train count multiplied; val and test as the demo's), one epoch
  each, default look, the demo's camera (256 px; a one-epoch schedule has no coarse epoch,
  so this is a full-size epoch, the dearer half of the default schedule's);
* ``eval-offline --grounding-only``: seconds against the instructions scored (the test split of
  each data set, then its ``--bench`` sets of 2x and 4x the test split);
* ``torchrun --nproc-per-node 2``: the speed-up of both training commands over one process on
  the 1x data set (``train-grounding`` one epoch; ``train-audio --recipe best --members 1``).

Every command runs as a user's would, in this process (one torch thread) or under ``torchrun``
(one thread per process); the seconds are the commands' own ``train_seconds`` where they
report one, else wall time without Python's start-up. Prints a Markdown table; ``--json``
one JSON object. ``--tiny``: a few 64-px scenes of two types and a few takes, to check that
the script runs (the tests do this); its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "datasets" / "paper"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def avg(*args: str, procs: int = 1) -> tuple[dict[str, Any], float]:
    """Run ``avg ARGS --json``: in this process, or under torchrun with ``procs > 1``; its
    JSON and wall seconds (in this process: without the start-up of Python and torch)."""
    t0 = time.perf_counter()
    if procs == 1:
        from typer.testing import CliRunner

        from avgcli.cli.main import app

        res = CliRunner().invoke(app, [*args, "--json"])
        code, out, err = res.exit_code, res.stdout, res.output
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
               f"--nproc-per-node={procs}", "-m", "avgcli", *args, "--json"]  # fmt: skip
        r = subprocess.run(cmd, env=ENV, capture_output=True, text=True)
        code, out, err = r.returncode, r.stdout, r.stderr
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"avg {' '.join(args)} failed:\n{out[-2000:]}\n{err[-2000:]}")
    return json.loads(out[out.index("{") : out.rindex("}") + 1]), wall


def make_dataset(root: Path, scale: int, tiny: bool) -> Path:
    """A data set whose training scenes are ``scale`` times the demo's, recorded and built."""
    from avgcli.manifest.io import Dataset

    if (root / "tables").is_dir():
        return root  # resumable: a finished data set is reused
    width = ["--image-width", "64"] if tiny else []
    avg("init", str(root), "--from", str(PAPER), *width)
    ds = Dataset.open(root)
    for st in ds.manifest.scene_types:
        if tiny:
            st.scenes.train, st.scenes.val, st.scenes.test = 4 * scale, 2, 2
        else:
            st.scenes.train *= scale
    ds.save()
    for t in ds.manifest.scene_types[:2] if tiny else ds.manifest.scene_types:
        avg("record", "-d", str(root), "--scene", str(t.id))
    avg("build-dataset", "-d", str(root))
    return root


def grounding_epoch(root: Path, procs: int = 1) -> dict[str, Any]:
    out, wall = avg("train-grounding", "-d", str(root), "--epochs", "1", "--retries", "0",
                    "--min-val-tra", "0", "--out", f"growth-{procs}p", procs=procs)  # fmt: skip
    return {"seconds": out.get("train_seconds", wall), "steps": out.get("steps"), "wall": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, required=True, help="folder for the data sets")
    ap.add_argument("--scales", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--tiny", action="store_true")
    a = ap.parse_args()
    from avgcli.compute import cpu_math

    cpu_math(1)  # what the avg commands run with
    a.work.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    evals: list[dict[str, Any]] = []
    sets: dict[int, Path] = {}
    for scale in a.scales:
        root = make_dataset(a.work / f"x{scale}", scale, a.tiny)
        sets[scale] = root
        e = grounding_epoch(root)
        rows.append({"scale": scale, "train_scenes": _scenes(root, "train"), **e})
    base = sets[a.scales[0]]
    for bench in (None, 2, 4):
        extra = [] if bench is None else ["--bench", "--bench-scale", str(bench),
                                          "--bench-seed", str(9000 + bench)]  # fmt: skip
        model = str(base / "models" / "growth-1p")
        out, wall = avg("eval-offline", "-d", str(base), "--grounding-only",
                        "--grounding-model", model, *extra)  # fmt: skip
        g = out["bench"]["grounding"] if bench else out["grounding"]
        evals.append({"set": "test" if bench is None else f"bench x{bench}",
                      "instructions": sum(g["n"].values()), "wall": wall})  # fmt: skip
    ddp = grounding_epoch(base, procs=2)
    avg("record", "-d", str(base), "--all", *(["--takes", "2"] if a.tiny else []))
    avg("build-dataset", "-d", str(base))
    audio_args = ("train-audio", "-d", str(base), "--recipe", "best", "--members", "1",
                  "--epochs", "2" if a.tiny else "10")  # fmt: skip
    one, w1 = avg(*audio_args, "--out", "growth-audio-1p")
    two, w2 = avg(*audio_args, "--out", "growth-audio-2p", procs=2)
    torchrun = [
        {"command": "train-grounding, one epoch", "one": rows[0]["seconds"],
         "two": ddp["seconds"]},
        {"command": "train-audio best, one member", "one": one.get("train_seconds", w1),
         "two": two.get("train_seconds", w2)},
    ]  # fmt: skip
    out = {"grounding_epochs": rows, "eval": evals, "torchrun": torchrun}
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print("| train-grounding | training scenes | steps | s / epoch | s / step |")
    print("|---|---|---|---|---|")
    for r in rows:
        per = r["seconds"] / r["steps"] if r["steps"] else float("nan")
        print(f"| {r['scale']}x | {r['train_scenes']} | {r['steps']} | {r['seconds']:.0f} "
              f"| {per:.2f} |")  # fmt: skip
    print("\n| eval-offline --grounding-only | instructions | s (wall) | ms / instruction |")
    print("|---|---|---|---|")
    for e in evals:
        print(f"| {e['set']} | {e['instructions']} | {e['wall']:.0f} "
              f"| {1000 * e['wall'] / max(e['instructions'], 1):.0f} |")  # fmt: skip
    print("\n| torchrun --nproc-per-node 2 | 1 process, s | 2 processes, s | speed-up |")
    print("|---|---|---|---|")
    for t in torchrun:
        print(f"| {t['command']} | {t['one']:.0f} | {t['two']:.0f} | {t['one'] / t['two']:.2f}x |")


def _scenes(root: Path, split: str) -> int:
    import pyarrow.parquet as pq

    from avgcli.manifest.io import Dataset

    ds = Dataset.open(root)
    t = pq.read_table(ds.path(ds.manifest.tables["scenes"].path), columns=["split"])
    return sum(1 for s in t.column("split").to_pylist() if s == split)


if __name__ == "__main__":
    main()
