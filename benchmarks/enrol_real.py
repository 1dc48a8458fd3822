"""Enrolling a contents on real recordings: hold one class out, then learn it from its takes.

    .venv/bin/python benchmarks/enrol_real.py -d DATASET [--folds 4] [--window 0.5]
        [--members 1] [--epochs 60] [--contents a,b,...] [--json] [--out F]

The counterpart of ``enrol_contents.py`` for a small imported data set such as
``../shared/data/ramp-granular`` (20 recordings, 5 classes; import it with ``avg build-dataset
-d DATASET --import-audio ../shared/data/ramp-granular --pattern '{object}_{take}.wav'``), where
one split would test a single recording per class. It therefore runs the folds of ``avg
train-audio --folds K --window S`` (grouped by recording: fold f tests, fold f+1 validates, the
rest train; the same fold assignment) and, in every fold, for each held-out contents X:

1. a start model of the ``best`` recipe trained without X (as ``train-audio --hold-out X``);
2. X enrolled from its training recordings of the fold as ``train-audio --init-from`` does it
   (:mod:`avgcli.audio.enrol`: the start's weights and normalisation, the enrolment schedule,
   X's windows repeated to weigh in like another class's, the last epoch kept; validation on
   the other classes' validation recordings only);
3. the reference: the same recipe trained from scratch on all classes of the fold.

Each is scored on the fold's test recordings (a recording decided by fusing its windows).
Printed per contents: accuracy on X's recordings, enrolled against the reference, and on the
other classes', enrolled, before (the start model) and in the reference, pooled over the folds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--window", type=float, default=0.5)
    ap.add_argument("--members", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=None, help="of the start and reference models")
    ap.add_argument("--contents", default=None, help="held-out contents (default: every one)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--body-lr", type=float, default=None,
                    help="share of the enrolment rate below the output layer (default: avg's)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from avgcli.audio.cache import cached_features
    from avgcli.audio.classifier import AudioClassifier, clip_probabilities, unit_probabilities
    from avgcli.audio.decision import decide
    from avgcli.audio.enrol import ENROL, enrolment_job, start_recipe, start_weights
    from avgcli.audio.recipes import get_recipe
    from avgcli.audio.splits import assign_folds
    from avgcli.audio.table import load_audio
    from avgcli.audio.training import fit_ensemble, prepare_fit, select_units
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.train_audio import feature_spec, hold_out
    from avgcli.seeding import stable_seed

    if a.body_lr is not None:
        ENROL["body_lr_factor"] = a.body_lr
    ds = Dataset.open(a.dataset)
    data = load_audio(ds)
    recipe = get_recipe("best", a.epochs, a.members)
    spec = feature_spec(ds, recipe, a.window)
    units, owner, _ = cached_features(None, data.data_hash, spec, data.waves)
    names = a.contents.split(",") if a.contents else list(data.classes)
    truth_of = {int(g): int(o) for g, o in zip(data.groups, data.objects, strict=True)}
    k = a.folds
    folds = assign_folds(data.groups.tolist(), [int(o) for o in data.objects], k, seed=a.seed)
    cpu = torch.device("cpu")

    def predictions(model: Any, norm: Any, d: Any, u: list, o: np.ndarray,
                    clips: np.ndarray) -> dict[int, int]:  # fmt: skip
        """Take (group) -> predicted class index of ``d``: the windows of each clip and the
        clips of each take fused by the recipe's decision."""
        te = select_units(u, o, d, clips)
        probs_u = unit_probabilities(model, te.feats, norm, cpu)
        local = {c: i for i, c in enumerate(clips.tolist())}
        owner_local = np.array([local[x] for x in te.owner.tolist()], dtype=np.int64)
        probs_c = clip_probabilities(probs_u, owner_local, len(clips), recipe.decision)
        groups = d.groups[clips]
        return {int(g): int(decide(probs_c[groups == g], recipe.decision)[0])
                for g in np.unique(groups)}  # fmt: skip

    # right[x][kind] = list of (is X's recording, right) over the folds
    right: dict[str, dict[str, list[tuple[bool, bool]]]] = {
        x: {"enrolled": [], "before": [], "reference": []} for x in names}  # fmt: skip
    seconds: dict[str, float] = {x: 0.0 for x in names}
    t_all = time.perf_counter()
    for f in range(k):
        test = np.flatnonzero(folds == f)
        val = np.flatnonzero(folds == (f + 1) % k)
        train = np.flatnonzero((folds != f) & (folds != (f + 1) % k))
        fseed = stable_seed(a.seed, "fold", f)
        ref_job = prepare_fit(units, owner, data, recipe, spec, fseed, train, val)
        ref = fit_ensemble(ref_job)
        ref_pred = predictions(ref.model, ref_job.norm, data, units, owner, test)
        for x in names:
            xi = data.classes.index(x)
            t0 = time.perf_counter()
            _, keep = data.without(x)  # the kept clips, as hold_out renumbers them
            k_data, k_units, k_owner = hold_out(data, units, owner, x)
            local = np.full(len(data), -1, dtype=np.int64)
            local[keep] = np.arange(len(keep))
            k_train, k_val = local[train][local[train] >= 0], local[val][local[val] >= 0]
            s_job = prepare_fit(k_units, k_owner, k_data, recipe, spec, fseed, k_train, k_val)
            start = AudioClassifier(fit_ensemble(s_job).model, spec, s_job.norm, k_data.classes,
                                    recipe.decision, info={"recipe": recipe.to_json()})  # fmt: skip
            before = predictions(start.model, start.norm, k_data, k_units, k_owner,
                                 local[test][local[test] >= 0])  # fmt: skip
            others_val = val[data.objects[val] != xi]
            # train-audio --init-from's schedule and start, from the start model as it would load
            e_job = prepare_fit(units, owner, data, start_recipe(start, None), spec, fseed, train,
                                others_val, norm=start.norm,
                                init=start_weights(start, data.classes))  # fmt: skip
            enrolment_job(e_job, [xi])
            enrolled = fit_ensemble(e_job)
            seconds[x] += time.perf_counter() - t0
            e_pred = predictions(enrolled.model, e_job.norm, data, units, owner, test)
            for g, pred in e_pred.items():
                truth = truth_of[g]
                is_x = truth == xi
                right[x]["enrolled"].append((is_x, pred == truth))
                right[x]["reference"].append((is_x, ref_pred[g] == truth))
                if not is_x:  # the start model cannot name X
                    same = k_data.classes[before[g]] == data.classes[truth]
                    right[x]["before"].append((False, same))
            xs = [e_pred[g] == xi for g in e_pred if truth_of[g] == xi]
            os_ = [e_pred[g] == truth_of[g] for g in e_pred if truth_of[g] != xi]
            print(f"fold {f + 1}/{k} {x}: enrolled, its {sum(xs)}/{len(xs)} right, the others "
                  f"{sum(os_)}/{len(os_)}", flush=True)

    def share(pairs: list[tuple[bool, bool]], want_x: bool) -> float | None:
        v = [ok for is_x, ok in pairs if is_x == want_x]
        return float(np.mean(v)) if v else None

    rows: dict[str, dict[str, Any]] = {}
    for x in names:
        r = right[x]
        rows[x] = {
            "enrolled": share(r["enrolled"], True),
            "reference": share(r["reference"], True),
            "others_enrolled": share(r["enrolled"], False),
            "others_before": share(r["before"], False),
            "others_reference": share(r["reference"], False),
            "recordings_of_x": sum(1 for is_x, _ in r["enrolled"] if is_x),
            "seconds": round(seconds[x], 1),
        }
    pct = lambda v: "—" if v is None else f"{100 * v:.1f}"  # noqa: E731
    print(f"| held out | its recordings, enrolled | its recordings, full training | the others, "
          f"enrolled | the others, before | the others, full training | seconds ({k} folds) |")
    print("|---|---|---|---|---|---|---|")
    for x, r in rows.items():
        print(f"| {x} | {pct(r['enrolled'])} | {pct(r['reference'])} | "
              f"{pct(r['others_enrolled'])} | {pct(r['others_before'])} | "
              f"{pct(r['others_reference'])} | {r['seconds']} |")  # fmt: skip
    mean = {key: float(np.mean([r[key] for r in rows.values()]))
            for key in ("enrolled", "reference", "others_enrolled", "others_before",
                        "others_reference")}  # fmt: skip
    print(f"| **mean** | {pct(mean['enrolled'])} | {pct(mean['reference'])} | "
          f"{pct(mean['others_enrolled'])} | {pct(mean['others_before'])} | "
          f"{pct(mean['others_reference'])} | {round(time.perf_counter() - t_all)} in all |")
    out = {"dataset": str(ds.root), "folds": k, "window_s": a.window, "members": a.members,
           "rows": rows, "mean": mean}  # fmt: skip
    if a.out:
        a.out.write_text(json.dumps(out, indent=2))
    if a.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
