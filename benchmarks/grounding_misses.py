"""Why grounding misses: each wrong instruction of a split sorted by what went wrong.

    .venv/bin/python benchmarks/grounding_misses.py -d DATASET [--grounding-model DIR]
        [--split test]

Scores the split as ``avg eval-offline --grounding-only`` does (the same TRA rule) and, per
scene type, counts the wrong instructions and the reasons (an instruction can have several):

* ``missed, undetected``: a referred bottle has no detection that is right for it (centre
  inside, IoU >= 0.5) at any score;
* ``missed, weak``: it has one, but scoring under the model's detection floor
  (``min_detection`` in its ``config.json``, chosen on the validation split; for a relational
  instruction the relation check's floor, ``RELATION_FLOOR`` where that is lower);
* ``missed, other class``: it has one, but of another class (a marker, a cup, ...);
* ``missed, low target``: it has a sure bottle detection whose target score is at most the
  model's ``target_threshold``;
* ``missed, outranked``: its target score passes, but a relational reference keeps only the
  best-scoring bottle and that was another;
* ``extra``: a candidate that is right for no referred bottle (a look-alike, a second box, or
  a bottle the reference does not admit); a line after the table says what these lay on;
* ``wrong bowl``: the destination is not the referred bowl.

docs/sim.md ("Vision under a domain shift") quotes its output on the shifted test sets.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

REASONS = ("missed, undetected", "missed, weak", "missed, other class", "missed, low target",
           "missed, outranked", "extra", "wrong bowl")


class _Misses:
    """An ``evaluate_split`` observer that sorts the wrong instructions by reason."""

    def __init__(self, min_detection: float, target_threshold: float) -> None:
        self.min_detection = min_detection
        self.target_threshold = target_threshold
        self.n: Counter[int] = Counter()
        self.wrong: Counter[int] = Counter()
        self.reasons: Counter[tuple[int, str]] = Counter()
        self.taken_for: Counter[int] = Counter()  # the class a missed bottle was taken for
        self.extra_on: Counter[str] = Counter()  # what an extra candidate box lies on
        self._row: dict[int, int] | None = None  # instruction -> its row in its scene's probs

    def _floor(self, instr: Any, i: int) -> float:
        """The detection floor the selection applied to instruction ``i``: a relational one
        (it names a landmark) is checked among the bottles scoring ``RELATION_FLOOR``."""
        from avgcli.grounding.infer import RELATION_FLOOR

        relational = instr.landmark is not None and int(instr.landmark[i]) >= 0
        return min(self.min_detection, RELATION_FLOOR) if relational else self.min_detection

    def on_instruction(self, scenes: Any, s: int, instr: Any, i: int, sc: Any,
                       cands: list[int], dest: int | None, ok: bool) -> None:
        from avgcli.grounding.boxes import box_iou, box_right
        st = scenes.scene_types[s]
        self.n[st] += 1
        if ok:
            return
        self.wrong[st] += 1
        if self._row is None:  # once: instruction k is expression j of its scene
            seen: Counter[int] = Counter()
            self._row = {}
            for k, x in enumerate(instr.scene.tolist()):
                self._row[k] = seen[x]
                seen[x] += 1
        probs = sc.probs[self._row[i]]
        n = len(scenes.ids[s])
        gt = scenes.boxes[s][:n]
        referred = instr.target[i][:n].nonzero().flatten().tolist()
        right = box_right(sc.boxes, gt) if len(sc.boxes) else None  # (P, T) bool
        why: set[str] = set()
        for r in referred:
            if right is not None and any(bool(right[c, r]) for c in cands):
                continue
            hits = [] if right is None else right[:, r].nonzero().flatten().tolist()
            if not hits:
                why.add("missed, undetected")
                continue
            j = max(hits, key=lambda h: float(sc.det_scores[h]))
            if int(sc.classes[j]) != 0:
                why.add("missed, other class")
                self.taken_for[int(sc.classes[j])] += 1
            elif float(sc.det_scores[j]) < self._floor(instr, i):
                why.add("missed, weak")
            elif float(probs[j, 0]) <= self.target_threshold:
                why.add("missed, low target")
            else:
                why.add("missed, outranked")
        for c in cands:
            if right is not None and not any(bool(right[c, r]) for r in referred):
                why.add("extra")
                iou = box_iou(sc.boxes[c : c + 1], gt).flatten() if n else None
                best = int(iou.argmax()) if iou is not None and float(iou.max()) > 0.3 else None
                on = "nothing" if best is None else scenes.ids[s][best].rsplit("_", 1)[0]
                on = "look-alike" if on == "distractor" else on  # the shift's cans, the jars
                self.extra_on["another bottle" if best in referred or on == "bottle" else on] += 1
        t_dest = int(instr.dest[i])
        if t_dest >= 0 and (dest is None or right is None or not bool(right[dest, t_dest])):
            why.add("wrong bowl")
        for w in why:
            self.reasons[(st, w)] += 1


def main(argv: list[str] | None = None) -> int:
    from avgcli.grounding.evaluate import evaluate_split
    from avgcli.grounding.train import load_model
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.models import model_dir

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--grounding-model", type=Path, default=None)
    ap.add_argument("--split", default="test")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    ds = Dataset.open(args.dataset)
    net, vocab = load_model(model_dir(ds, "grounding", args.grounding_model, "--grounding-model"))
    misses = _Misses(net.cfg.min_detection, net.cfg.target_threshold)
    print(f"thresholds: detection {net.cfg.min_detection}, target {net.cfg.target_threshold}")
    evaluate_split(ds, net.eval(), vocab, args.split, observer=misses)
    print("| scene type | instructions | wrong | " + " | ".join(REASONS) + " |")
    print("|---" * (3 + len(REASONS)) + "|")
    for st in sorted(misses.n):
        cells = [str(misses.reasons[(st, w)]) for w in REASONS]
        print(f"| {st} | {misses.n[st]} | {misses.wrong[st]} | " + " | ".join(cells) + " |")
    if misses.taken_for:
        taken = ", ".join(f"{net.cfg.classes[c]} {k}" for c, k in misses.taken_for.most_common())
        print(f"\nmissed bottles taken for another class (per instruction): {taken}")
    if misses.extra_on:
        on = ", ".join(f"{k} {v}" for k, v in misses.extra_on.most_common())
        print(f"\nextra candidates lay on (per instruction): {on}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
