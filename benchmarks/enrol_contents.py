"""Adding a contents from a few takes: enrolment against training on everything.

    .venv/bin/python benchmarks/enrol_contents.py -d DATASET [--pool DATASET/bench-seedS]
        [--contents a,b,...] [--takes 2,5,10,20] [--epochs 30] [--json] [--out F]

For each contents X (default: the first three of the manifest) the start model is
``models/audio-unknown-X`` -- the model ``benchmarks/unknown_sounds.py`` trained without X
(``train-audio --hold-out X``, ``best`` recipe, one network, ``--epochs``). X is then enrolled
as ``train-audio --init-from`` does it (:mod:`avgcli.audio.enrol`: the start's weights,
normalisation and recipe, the enrolment schedule) on the training clips of the other
contents plus the first K training takes of X (K clips per action, repeated to weigh in
like another contents' takes, as ``train-audio --init-from`` does); validation on the other
contents' validation bottles only (the lab recorded K takes of X, no more). The reference is
one network of the same recipe trained from scratch on every training clip
(``models/audio-all``, trained on the first run). Both are scored on the pool (default: the
test split; a bench folder: all its clips): bottle accuracy on X and on the others.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--pool", type=Path, default=None)
    ap.add_argument("--contents", default=None)
    ap.add_argument("--takes", default="2,5,10,20")
    ap.add_argument("--epochs", type=int, default=30, help="of the reference and start models")
    ap.add_argument("--body-lr", type=float, default=None,
                    help="share of the enrolment rate below the output layer (default: avg's)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from avgcli.audio.cache import cached_features
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.audio.decision import decide
    from avgcli.audio.enrol import ENROL, check_start, enrolment_job, start_recipe, start_weights
    from avgcli.audio.table import load_audio
    from avgcli.audio.training import fit_ensemble, prepare_fit
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.eval_audio import clip_probs_for
    from avgcli.pipeline.train_audio import TrainAudioConfig, feature_spec, run_train_audio

    if a.body_lr is not None:
        ENROL["body_lr_factor"] = a.body_lr
    ds = Dataset.open(a.dataset)
    pool_ds = Dataset.open(a.pool) if a.pool else ds
    data, pool = load_audio(ds), load_audio(pool_ds)
    pool_clips = np.arange(len(pool)) if a.pool else np.flatnonzero(pool.splits == "test")
    names = a.contents.split(",") if a.contents else data.classes[:3]
    ref_dir = ds.root / "models" / "audio-all"
    if not (ref_dir / "config.json").is_file():
        run_train_audio(TrainAudioConfig(dataset=ds.root, recipe="best", epochs=a.epochs,
                                         members=1, out=ref_dir.name, activate=False))  # fmt: skip

    def accuracy(clf: AudioClassifier) -> dict[str, float]:
        probs = clip_probs_for(clf, pool_ds, pool, pool_clips)
        g = pool.groups[pool_clips]
        right: dict[str, list[bool]] = {}
        for b in np.unique(g):
            m = g == b
            truth = pool.classes[int(pool.objects[pool_clips][m][0])]
            pred = clf.classes[decide(probs[m], clf.decision)[0]]
            right.setdefault(truth, []).append(pred == truth)
        return {c: float(np.mean(v)) for c, v in right.items()}

    ref = accuracy(AudioClassifier.load(ref_dir))
    rows: dict[str, dict] = {}
    for x in names:
        start_dir = ds.root / "models" / f"audio-unknown-{x}"
        if not (start_dir / "config.json").is_file():  # as benchmarks/unknown_sounds.py trains it
            run_train_audio(TrainAudioConfig(
                dataset=ds.root, recipe="best", epochs=a.epochs, members=1, hold_out=x,
                out=start_dir.name))  # fmt: skip
        start = AudioClassifier.load(start_dir)
        start_acc = accuracy(start)
        recipe = start_recipe(start, None)
        spec = feature_spec(ds, recipe, None)
        check_start(start, spec, data.classes, start_dir)
        units, owner, _ = cached_features(ds.root, data.data_hash, spec, data.waves)
        xi = data.classes.index(x)
        is_x = data.objects == xi
        train_other = np.flatnonzero((data.splits == "train") & ~is_x)
        val_other = np.flatnonzero((data.splits == "val") & ~is_x)
        x_takes = sorted(set(data.groups[(data.splits == "train") & is_x].tolist()))
        row: dict[str, dict] = {}
        for k in [int(t) for t in a.takes.split(",")]:
            chosen = np.flatnonzero(np.isin(data.groups, x_takes[:k]) & is_x)
            t0 = time.perf_counter()
            job = prepare_fit(units, owner, data, recipe, spec, 0,
                              np.concatenate([train_other, chosen]), val_other,
                              norm=start.norm, init=start_weights(start, data.classes))  # fmt: skip
            enrolment_job(job, [xi])  # as train-audio --init-from does
            res = fit_ensemble(job)
            secs = time.perf_counter() - t0
            clf = AudioClassifier(res.model.cpu(), spec, start.norm, data.classes,
                                  recipe.decision)  # fmt: skip
            acc = accuracy(clf)
            others = [c for c in data.classes if c != x]
            row[str(k)] = {
                "takes_of_x": len(x_takes[:k]),
                "enrolled": acc[x],
                "others": float(np.mean([acc[c] for c in others])),
                "seconds": round(secs, 1),
            }
            print(f"{x} K={k}: enrolled {acc[x]:.3f} (full training {ref[x]:.3f}), others "
                  f"{row[str(k)]['others']:.3f} (full {np.mean([ref[c] for c in others]):.3f}, "
                  f"before {np.mean([start_acc[c] for c in others]):.3f}) in {secs:.0f} s",
                  flush=True)  # fmt: skip
        others = [c for c in data.classes if c != x]
        rows[x] = {
            "by_takes": row,
            "full_training": {
                "enrolled": ref[x],
                "others": float(np.mean([ref[c] for c in others])),
            },
            "start_others": float(np.mean([start_acc[c] for c in others])),
        }
    print("| contents | takes per action | enrolled | full training | others, enrolled | "
          "others, full training | others, before | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for x, r in rows.items():
        for k, e in r["by_takes"].items():
            print(f"| {x} | {k} | {100 * e['enrolled']:.1f} | "
                  f"{100 * r['full_training']['enrolled']:.1f} | {100 * e['others']:.1f} | "
                  f"{100 * r['full_training']['others']:.1f} | {100 * r['start_others']:.1f} | "
                  f"{e['seconds']} |")  # fmt: skip
    out = {"pool": str(pool_ds.root), "pool_bottles": len(np.unique(pool.groups[pool_clips])),
           "rows": rows}  # fmt: skip
    if a.out:
        a.out.write_text(json.dumps(out, indent=2))
    if a.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
