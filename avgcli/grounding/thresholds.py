"""The selection's two thresholds, set on the validation split after training.

:func:`avgcli.grounding.infer.select` keeps the boxes whose detection score (objectness x class
probability) reaches ``min_detection`` and, of the bottles among them, those whose target
probability passes ``target_threshold``. The TRA rule asks for *every* referred bottle ("find
the bottle with the pills" admits all of them), so one true bottle scoring 0.45 where the
threshold is 0.5 fails the whole instruction, while the candidate head's mAP, which ranks
boxes, does not notice. How confident a trained head is differs from run to run (seed,
augmentation, the CPU's arithmetic): a fixed 0.5 turned a run whose boxes were right into one
that missed a third of the targets. So after training the two thresholds are chosen on the
validation split: the pair of :data:`DETECTION_GRID` x :data:`TARGET_GRID` with the highest
validation TRA, ties broken towards 0.5 (the prior default), under the same selection that
``eval-offline`` and the closed loop then run (:func:`avgcli.grounding.infer.select_parsed`: a
relational reference checked on the boxes, the bowl word by hue or position, and a candidate
bottle's height above the table). First the height check's floor is set from the same split's
true bottles (:func:`avgcli.grounding.height.height_floor` of their measured heights), so that
the thresholds are chosen with it on. The network alone (the paper's system, without our
checks) gets its own pair by the same rule (``network_min_detection`` /
``network_target_threshold``), so neither system runs on thresholds chosen for the other. All
are stored in the model's ``config.json``; the test split plays no part.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from avgcli.grounding.data import load_instructions, load_scenes, scene_depths
from avgcli.grounding.height import height_floor, object_heights
from avgcli.grounding.infer import select_parsed
from avgcli.grounding.model import GroundingConfig, GroundingNet
from avgcli.grounding.parse import (
    InstructionRefused,
    ParsedInstruction,
    bowl_colours,
    parse_instruction,
)
from avgcli.grounding.scores import SceneScores, score_scenes
from avgcli.grounding.tra import reference_right
from avgcli.grounding.vocab import Vocab
from avgcli.manifest.io import Dataset

#: From 0.15 (a weakly trained head) to 0.9: on the look it was trained for, a trained head
#: scores most true bottles above 0.9 and the clutter it takes for a bottle between 0.6 and
#: 0.9, so a grid that stopped at 0.6 held the demo model's choice at its edge
#: (docs/grounding.md).
DETECTION_GRID = tuple(round(0.15 + 0.05 * k, 2) for k in range(16))
TARGET_GRID = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


#: One validation instruction, scored: ``(scores, expression index, parse or None when
#: refused, the scene's (H, W, 3) image, true boxes (T, 4), referred true indices, true
#: destination index or None)``.
Item = tuple[SceneScores, int, ParsedInstruction | None, np.ndarray, torch.Tensor, list[int],
             int | None]  # fmt: skip


def grid_tra(
    items: list[Item], cfg: GroundingConfig, colours: list[str], relations: bool = True
) -> dict[tuple[float, float], float]:
    """TRA (a fraction; a refused sentence counts as a miss) of every pair of
    :data:`DETECTION_GRID` x :data:`TARGET_GRID` on ``items``, under the selection that is
    applied later (:func:`~avgcli.grounding.infer.select_parsed`; ``relations``: with our
    checks, else the network alone)."""

    # The selection depends on the detection floor only through which boxes pass it (the
    # relation check's own floor included, RELATION_FLOOR): neighbouring floors that pass the
    # same boxes give the same answer, so each (item, boxes passing, target) is judged once.
    judged: dict[tuple[int, bytes, float], bool] = {}

    def tra(det: float, tgt: float) -> float:
        ok = 0
        for k, (sc, j, p, rgb, gt, referred, gd) in enumerate(items):
            if p is None:
                continue
            key = (k, (sc.det_scores >= det).numpy().tobytes(), tgt)
            if key not in judged:
                cands, dest = select_parsed(sc, j, p, cfg, rgb, colours, relations,
                                            threshold=tgt, min_detection=det)  # fmt: skip
                judged[key] = reference_right(sc.boxes, cands, dest, gt, referred, gd)
            ok += judged[key]
        return ok / len(items)

    return {(d, t): tra(d, t) for d in DETECTION_GRID for t in TARGET_GRID}


def calibrate_thresholds(
    ds: Dataset, net: GroundingNet, vocab: Vocab, split: str = "val", batch: int = 16
) -> dict[str, Any]:
    """Choose ``(min_detection, target_threshold)`` on ``split``; see the module docstring.

    Returns ``{"min_detection", "target_threshold", "min_height", "bottle_height", "tra",
    "tra_at_default", "instructions", "network": {"min_detection", "target_threshold",
    "tra"}}`` (TRAs as fractions, heights in metres, the two heights None without depth;
    ``network``: the pair for the network alone), or the defaults with ``"instructions": 0``
    and no ``network`` when the split is empty.
    """
    classes = net.cfg.classes
    scenes = load_scenes(ds, (split,), classes, depth=True)
    instr = load_instructions(ds, scenes)
    per_scene: dict[int, list[int]] = defaultdict(list)
    for i, s in enumerate(instr.scene.tolist()):
        per_scene[s].append(i)
    colours = bowl_colours(ds.manifest)
    items: list[Item] = []
    bottle_heights: list[np.ndarray] = []  # of the true bottles' boxes
    S = len(scenes.scene_ids)
    for k in range(0, S, batch):
        idx = list(range(k, min(S, k + batch)))
        texts = [[instr.texts[i] for i in per_scene[s]] for s in idx]
        depths = scene_depths(ds, scenes, idx)
        out = score_scenes(net, vocab, scenes.images[idx], texts, depths=depths)
        for s, sc, dep in zip(idx, out, depths, strict=True):
            n = len(scenes.ids[s])
            if dep is not None and "bottle" in classes:
                is_b = scenes.classes[s][:n] == classes.index("bottle")
                bottle_heights.append(object_heights(dep, scenes.boxes[s][:n][is_b].numpy()))
            for j, i in enumerate(per_scene[s]):
                try:
                    p = parse_instruction(instr.texts[i], ds.manifest)
                except InstructionRefused:
                    p = None
                gd = int(instr.dest[i])
                referred = instr.target[i][:n].nonzero().flatten().tolist()
                rgb = scenes.images[s].permute(1, 2, 0).numpy()
                items.append((sc, j, p, rgb, scenes.boxes[s][:n], referred,
                              gd if gd >= 0 else None))  # fmt: skip
    if not items:
        return {"min_detection": 0.5, "target_threshold": 0.5, "min_height": None,
                "bottle_height": None, "tra": None, "tra_at_default": None,
                "instructions": 0}  # fmt: skip
    heights = np.concatenate(bottle_heights) if bottle_heights else np.zeros(0)
    floor = height_floor(heights)
    measured = heights[np.isfinite(heights)]
    bottle_height = round(float(np.median(measured)), 4) if len(measured) else None
    cfg = replace(net.cfg, min_height=floor, bottle_height=bottle_height,
                  network_min_detection=None)  # fmt: skip
    grid = grid_tra(items, cfg, colours)
    (d, t), best = _best(grid)
    (nd, nt), nbest = _best(grid_tra(items, cfg, colours, relations=False))
    return {"min_detection": d, "target_threshold": t, "min_height": floor,
            "bottle_height": bottle_height, "tra": best,
            "tra_at_default": grid.get((0.5, 0.5)), "instructions": len(items),
            "network": {"min_detection": nd, "target_threshold": nt, "tra": nbest}}  # fmt: skip


def _best(grid: dict[tuple[float, float], float]) -> tuple[tuple[float, float], float]:
    """The pair of the best TRA; among equals the one nearest the prior default (0.5, 0.5)."""
    best = max(grid.values())
    pair = min((k for k, v in grid.items() if np.isclose(v, best)),
               key=lambda k: (abs(k[0] - 0.5) + abs(k[1] - 0.5), k))  # fmt: skip
    return pair, best
