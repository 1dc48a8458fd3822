"""Why listening misses: each wrong per-bottle decision sorted by contents and by how it stopped.

    .venv/bin/python benchmarks/audio_misses.py -d DATASET [--pool DATASET/bench-seedS]
        [--confidence P] [--max-actions N] [--no-calibrate] [--holder-share 0.4]

The audio counterpart of ``grounding_misses.py``. Every bottle of the pool (default: the data
set's test split; a bench folder: all its clips) is asked one question, as a classification
task asks it: with probability ``--holder-share`` about its own contents, else about another
drawn at random; our system's active listening answers from the classification prior of five
bottles (docs/task.md, scene rules), hearing the bottle's own clip first and unheard clips of
its contents after (as Table III does). Printed per true contents: the questions, the false
rejections (a holder turned away), the false acceptances (a bottle of another contents taken),
whether each wrong answer stopped on the confidence or ran out of the budget, the actions per
bottle, and the contents most often mistaken for it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--pool", type=Path, default=None, help="a bench folder (all its clips)")
    ap.add_argument("--confidence", type=float, default=None)
    ap.add_argument("--max-actions", type=int, default=None)
    ap.add_argument("--no-calibrate", action="store_true")
    ap.add_argument("--holder-share", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.audio.table import load_audio
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline import listening as lis
    from avgcli.pipeline.eval_audio import clip_probs_for
    from avgcli.pipeline.systems import ListenSettings, active_listener, pick_systems
    from avgcli.task.listen import classification_prior

    ds = Dataset.open(args.dataset)
    pool = Dataset.open(args.pool) if args.pool else ds
    ours = {s.name: s for s in pick_systems(ds, None, None, "--model", no_audio=False)}["ours"]
    assert ours.model_dir is not None
    clf = AudioClassifier.load(ours.model_dir)
    settings = ListenSettings(args.confidence, args.max_actions, not args.no_calibrate)
    policy = active_listener(clf, ds, ours.model_dir, settings)
    data = load_audio(pool)
    split = "all" if args.pool else "test"
    clips = np.arange(len(data)) if split == "all" else np.flatnonzero(data.splits == "test")
    bottles = lis._bottles(data, clips)
    pools: dict[tuple[int, str], list[int]] = {}
    for local, i in enumerate(clips.tolist()):
        pools.setdefault((int(data.objects[i]), data.action_names[int(data.actions[i])]),
                         []).append(local)  # fmt: skip
    policy.classifier = lis._Lookup(clip_probs_for(clf, pool, data, clips), clf.classes)
    prior = classification_prior([], 5, len(clf.classes))
    rng = np.random.default_rng(args.seed)
    n_q, f_rej, f_acc, by_budget, acts = Counter(), Counter(), Counter(), Counter(), Counter()
    mistaken: Counter[tuple[str, str]] = Counter()
    for b in bottles:
        own = rng.random() < args.holder_share
        others = [c for c in range(len(clf.classes)) if c != b.contents]
        t = b.contents if own else int(rng.choice(others))
        heard = policy.listen(lis._performer(b, pools, args.seed), clf.classes[t], prior)
        name = clf.classes[b.contents]
        n_q[name] += 1
        acts[name] += len(heard.actions)
        if bool(heard.is_target) == own:
            continue
        (f_rej if own else f_acc)[name] += 1
        by_budget[name] += int(len(heard.actions) >= policy.max_actions)
        if heard.decided is not None and heard.decided != name:
            mistaken[(name, heard.decided)] += 1
    rows = []
    for name in clf.classes:
        if not n_q[name]:
            continue
        top = [f"{w} ({k})" for (c, w), k in mistaken.most_common() if c == name][:2]
        rows.append({"contents": name, "questions": n_q[name], "false_reject": f_rej[name],
                     "false_accept": f_acc[name], "out_of_budget": by_budget[name],
                     "actions_per_bottle": round(acts[name] / n_q[name], 2),
                     "taken_for": top})  # fmt: skip
    total = sum(n_q.values())
    wrong = sum(f_rej.values()) + sum(f_acc.values())
    summary = {"pool": str(pool.root), "bottles": total, "wrong": wrong,
               "wrong_rate": round(wrong / max(total, 1), 4),
               "confidence": policy.threshold, "max_actions": policy.max_actions,
               "temperature": policy.temperature, "rows": rows}  # fmt: skip
    if args.json:
        print(json.dumps(summary))
        return
    print(f"{total} bottles of {pool.root} ({split}); confidence {policy.threshold}, at most "
          f"{policy.max_actions} actions, T = {policy.temperature}: {wrong} wrong "
          f"({100 * wrong / max(total, 1):.1f} %)\n")  # fmt: skip
    print("| contents | questions | false rejections | false acceptances | of them out of "
          "budget | actions / bottle | heard as |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['contents']} | {r['questions']} | {r['false_reject']} | "
              f"{r['false_accept']} | {r['out_of_budget']} | {r['actions_per_bottle']:.2f} | "
              f"{', '.join(r['taken_for']) or '-'} |")  # fmt: skip


if __name__ == "__main__":
    main()
