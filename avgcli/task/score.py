"""Was the grounding right? The TRA criterion, per instruction (paper, Sec. VI; issue 4 §4).

An instruction's grounding counts when the candidate set is right — every bottle the reference
admits is found and nothing else is taken for one — and the destination is right. A predicted
box matches a true object when its centre falls inside the true box and IoU >= 0.5.
"""

from __future__ import annotations

from typing import Any

from avgcli.layout import Layout, SceneObject
from avgcli.task.episode import Truth


def iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Intersection over union of two ``(x0, y0, x1, y1)`` pixel boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def matches(pred: Any, true: SceneObject) -> bool:
    u, v = pred.centre
    x0, y0, x1, y1 = true.box
    return x0 <= u < x1 and y0 <= v < y1 and iou(tuple(pred.box), tuple(true.box)) >= 0.5


def match(pred: Any, objects: list[SceneObject]) -> str | None:
    hits = [o for o in objects if matches(pred, o)]
    if not hits:
        return None
    return max(hits, key=lambda o: iou(tuple(pred.box), tuple(o.box))).id


def grounding_correct(grounding: Any, truth: Truth, layout: Layout) -> bool:
    """The TRA criterion for one instruction (see the module docstring)."""
    bottles = layout.bottles
    found = [match(c, bottles) for c in grounding.candidates]
    if None in found or len(set(found)) != len(found) or set(found) != set(truth.referred_ids):
        return False
    if truth.destination_id is None:
        return True
    if grounding.destination is None:
        return False
    return match(grounding.destination, layout.bowls) == truth.destination_id
