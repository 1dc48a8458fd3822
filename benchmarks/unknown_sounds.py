"""Does the audio model say "I don't know" to a contents it never heard? All 12 hold-outs.

    .venv/bin/python benchmarks/unknown_sounds.py -d DATASET [--pool DATASET/bench-seedS]
        [--contents a,b,...] [--recipe best] [--epochs 30] [--members 1] [--rate 0.05]
        [--json] [--out F]

For every contents (or those of ``--contents``) it trains a model without it
(``avg train-audio --hold-out NAME``, into ``models/audio-unknown-NAME``, or
``audio-unknown-RECIPE-NAME`` for another ``--recipe``; a finished one is
reused, so the run resumes), then scores bottles of the pool (default: the data set's test
split; a bench folder: all its clips) with the rule stored with the model: the share of the
held-out contents' bottles called unknown, the share of the other contents' bottles called
unknown, and the AUROC between the two. The stored score (nearness to the training clips)
and the alternative (the clips' agreement with the decided class) are compared on the data
set's *validation* split, where the default was chosen; the pool is only measured. A model
trained before the bank existed gets the rule ``train-audio`` would have fitted. Averages are
over the hold-outs, as the target asks.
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
    ap.add_argument("--pool", type=Path, default=None, help="a bench folder (all its clips)")
    ap.add_argument("--contents", default=None, help="comma-separated (default: all)")
    ap.add_argument("--recipe", default="best", help="train-audio recipe of the hold-out models")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--members", type=int, default=1)
    ap.add_argument("--rate", type=float, default=0.05)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    a = ap.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from avgcli.audio.cache import cached_features
    from avgcli.audio.classifier import AudioClassifier, unit_embeddings
    from avgcli.audio.table import load_audio
    from avgcli.audio.unknown import Bank, agreement, auroc, bottle_means, fit_rule
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.eval_audio import clip_nearness_for, clip_probs_for
    from avgcli.pipeline.eval_unknown import unknown_block
    from avgcli.pipeline.train_audio import TrainAudioConfig, run_train_audio

    ds = Dataset.open(a.dataset)
    pool_ds = Dataset.open(a.pool) if a.pool else ds
    data = load_audio(ds)
    pool = load_audio(pool_ds)
    if pool.classes != data.classes:
        sys.exit(f"the pool's contents {pool.classes} are not the data set's {data.classes}")
    names = a.contents.split(",") if a.contents else list(data.classes)
    pool_clips = np.arange(len(pool)) if a.pool else np.flatnonzero(pool.splits == "test")
    val_clips = np.flatnonzero(data.splits == "val")
    rows: dict[str, dict] = {}
    for name in names:
        tag = "" if a.recipe == "best" else f"{a.recipe}-"
        folder = ds.root / "models" / f"audio-unknown-{tag}{name}"
        t0 = time.perf_counter()
        if not (folder / "config.json").is_file():
            run_train_audio(
                TrainAudioConfig(
                    dataset=ds.root, recipe=a.recipe, epochs=a.epochs, members=a.members,
                    hold_out=name, out=folder.name, unknown_rate=a.rate,
                )
            )  # fmt: skip
        train_s = time.perf_counter() - t0
        clf = AudioClassifier.load(folder)
        assert clf.info.get("held_out") == name
        held = data.classes.index(name)
        units, owner, _ = cached_features(ds.root, data.data_hash, clf.spec, data.waves)
        if clf.unknown_rule is None or clf.unknown_rule.rate != a.rate:
            # a model from before the bank: the same rule as train-audio fits, from its splits
            tr = np.flatnonzero((data.splits[owner] == "train") & (data.objects[owner] != held))
            clf.bank = Bank(unit_embeddings(clf.model, [units[i] for i in tr], clf.norm),
                            data.actions[owner[tr]])  # fmt: skip
            clf.info["unknown"] = {"threshold": 0.0, "actions": list(data.action_names)}
            known_val = val_clips[data.objects[val_clips] != held]
            near = clip_nearness_for(clf, ds, data, known_val)
            rule = fit_rule(list(bottle_means(near, data.groups[known_val]).values()), a.rate,
                            tuple(data.action_names))  # fmt: skip
            clf.info["unknown"] = rule.to_json()
        rule = clf.unknown_rule
        assert rule is not None
        # Design: the nearness score against the clips' agreement, on the validation split.
        vg = data.groups[val_clips]
        v_near = bottle_means(clip_nearness_for(clf, ds, data, val_clips), vg)
        vp = clip_probs_for(clf, ds, data, val_clips)
        v_agree = {int(g): agreement(vp[vg == g], clf.decision) for g in np.unique(vg)}
        is_held = {int(g): int(data.objects[val_clips][vg == g][0]) == held for g in np.unique(vg)}
        design = {
            k: auroc([v for g, v in s.items() if not is_held[g]],
                     [v for g, v in s.items() if is_held[g]])
            for k, s in (("nearest", v_near), ("agreement", v_agree))
        }  # fmt: skip
        # Measurement on the pool with the rule.
        pp = clip_probs_for(clf, pool_ds, pool, pool_clips)
        pn = clip_nearness_for(clf, pool_ds, pool, pool_clips)
        block = unknown_block(clf, rule, pp, pn, pool_clips, pool, name)
        from avgcli.audio.decision import decide

        known_right = []
        for g in np.unique(pool.groups[pool_clips]):
            m = pool.groups[pool_clips] == g
            c = int(pool.objects[pool_clips][m][0])
            if c != held:
                pred = clf.classes[decide(pp[m], clf.decision)[0]]
                known_right.append(pred == pool.classes[c])
        block["known_accuracy"] = float(np.mean(known_right))
        block["val_design_auroc"] = design
        block["train_seconds"] = round(train_s, 1)
        rows[name] = block
        print(
            f"{name:>14}: held-out called unknown {block['held_out_called_unknown']:.3f}, "
            f"known {block['known_called_unknown']:.3f}, AUROC {block['auroc']:.3f}, "
            f"known acc {block['known_accuracy']:.3f}; val AUROC nearest "
            f"{design['nearest']:.3f}, agreement {design['agreement']:.3f}",
            flush=True,
        )

    def mean(key: str) -> float:
        return float(np.mean([r[key] for r in rows.values()]))

    summary = {
        "held_out_called_unknown": mean("held_out_called_unknown"),
        "known_called_unknown": mean("known_called_unknown"),
        "auroc": mean("auroc"),
        "known_accuracy": mean("known_accuracy"),
        "val_design_auroc": {
            k: float(np.mean([r["val_design_auroc"][k] for r in rows.values()]))
            for k in ("nearest", "agreement")
        },
        "hold_outs": len(rows),
        "pool": str(pool_ds.root),
        "pool_bottles": len(np.unique(pool.groups[pool_clips])),
        "recipe": {"name": a.recipe, "epochs": a.epochs, "members": a.members},
        "rate": a.rate,
    }
    out = {"summary": summary, "hold_outs": rows}
    print("| held out | held-out bottles called unknown | known called unknown | AUROC | "
          "val AUROC nearest | val AUROC agreement |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {100 * r['held_out_called_unknown']:.1f} | "
              f"{100 * r['known_called_unknown']:.1f} | {r['auroc']:.3f} | "
              f"{r['val_design_auroc']['nearest']:.3f} | "
              f"{r['val_design_auroc']['agreement']:.3f} |")
    print(f"| **mean of {len(rows)}** | {100 * summary['held_out_called_unknown']:.1f} | "
          f"{100 * summary['known_called_unknown']:.1f} | {summary['auroc']:.3f} | "
          f"{summary['val_design_auroc']['nearest']:.3f} | "
          f"{summary['val_design_auroc']['agreement']:.3f} |")  # fmt: skip
    if a.out:
        a.out.write_text(json.dumps(out, indent=2))
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(
            f"\nmean over {len(rows)} hold-outs: held-out called unknown "
            f"{summary['held_out_called_unknown']:.3f}, known called unknown "
            f"{summary['known_called_unknown']:.3f}, AUROC {summary['auroc']:.3f}; "
            f"val AUROC by score: "
            + ", ".join(f"{k} {v:.3f}" for k, v in summary["val_design_auroc"].items())
        )


if __name__ == "__main__":
    main()
