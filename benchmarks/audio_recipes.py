"""Recipe variants side by side: one network per (variant, seed), validation and test accuracy.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/audio_recipes.py --dataset D \
        --variant best --variant best-gru --variant best-gru:noise_mix=0 --seeds 0 1 2

A variant is a recipe name with optional overrides, ``name:field=value,field=value`` (any
:class:`avgcli.audio.recipes.Recipe` field). Every run trains *one* network (``members=1``)
on D's train split, with early stopping on its validation split exactly as ``avg
train-audio`` does, and scores it on the validation and test splits: bottle accuracy (the
recipe's decision over the four clips) and clip accuracy. Only the feature cache is written to D.

Single networks move by several points between seeds on 48-bottle splits, so compare the
means over seeds (and the clip accuracy, which has four times the samples). Prints a
Markdown table; ``--json`` writes the rows too. ``--tiny``: one epoch per network, to check
that the script runs (the test suite does this on a tiny data set); the numbers mean nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def parse_variant(text: str) -> Any:
    """``best-gru:noise_mix=0,epochs=20`` -> that Recipe (members forced to 1)."""
    from avgcli.audio.recipes import get_recipe

    name, _, overrides = text.partition(":")
    recipe = get_recipe(name, members=1)
    fields = {f.name: f for f in dataclasses.fields(recipe)}
    changes: dict[str, Any] = {}
    for item in filter(None, overrides.split(",")):
        key, _, value = item.partition("=")
        if key not in fields:
            raise SystemExit(f"error: {key!r} is not a Recipe field ({', '.join(fields)})")
        old = getattr(recipe, key)
        if isinstance(old, bool):
            changes[key] = value.lower() in ("1", "true", "yes")
        elif isinstance(old, int | float):
            changes[key] = type(old)(value)
        elif old is None:  # an optional number (n_mfcc, n_mels): "none" keeps the manifest's
            changes[key] = None if value.lower() == "none" else int(value)
        else:
            changes[key] = value
    return dataclasses.replace(recipe, **changes)


def run_one(ds_root: Path, recipe: Any, seed: int) -> dict[str, Any]:
    import torch

    from avgcli.audio.cache import cached_features
    from avgcli.audio.frontend import quiet_warnings
    from avgcli.audio.table import load_audio
    from avgcli.audio.training import evaluate, fit, prepare_fit, select_units
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.train_audio import feature_spec

    quiet_warnings()
    ds = Dataset.open(ds_root)
    data = load_audio(ds)
    spec = feature_spec(ds, recipe, None)
    units, owner, _ = cached_features(ds.root, data.data_hash, spec, data.waves)
    idx = {s: np.flatnonzero(data.splits == s) for s in ("train", "val", "test")}
    t0 = time.perf_counter()
    job = prepare_fit(units, owner, data, recipe, spec, seed, idx["train"], idx["val"])
    device = torch.device("cpu")
    res = fit(job)
    row: dict[str, Any] = {"seconds": round(time.perf_counter() - t0, 1)}
    for split in ("val", "test"):
        units_s = select_units(units, owner, data, idx[split])
        bottle, clip, _ = evaluate(
            res.model, units_s, job.norm, data, idx[split], recipe.decision, device
        )
        row[f"{split}_bottle"], row[f"{split}_clip"] = bottle, clip
    row["best_epoch"] = res.best_epoch
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--variant", action="append", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    ap.add_argument("--tiny", action="store_true", help="one epoch per network")
    args = ap.parse_args()
    from avgcli.compute import cpu_math

    cpu_math(args.threads)  # what train-audio runs with
    rows = []
    for text in args.variant:
        recipe = parse_variant(text)
        if args.tiny:
            recipe = dataclasses.replace(recipe, epochs=1)
        for seed in args.seeds:
            row = {"variant": text, "seed": seed, **run_one(args.dataset, recipe, seed)}
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    print("| variant | seed | val bottles | val clips | test bottles | test clips | epoch | s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| `{r['variant']}` | {r['seed']} | {100 * r['val_bottle']:.1f} | "
            f"{100 * r['val_clip']:.1f} | {100 * r['test_bottle']:.1f} | "
            f"{100 * r['test_clip']:.1f} | {r['best_epoch']} | {r['seconds']:.0f} |"
        )
    for text in args.variant:
        mine = [r for r in rows if r["variant"] == text]
        mean = {k: 100 * float(np.mean([r[k] for r in mine])) for k in
                ("val_bottle", "val_clip", "test_bottle", "test_clip")}
        print(
            f"| **`{text}` mean** | {len(mine)} seeds | {mean['val_bottle']:.1f} | "
            f"{mean['val_clip']:.1f} | {mean['test_bottle']:.1f} | {mean['test_clip']:.1f} | | |"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
