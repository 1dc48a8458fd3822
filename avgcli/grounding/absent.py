"""Refusing an instruction the picture cannot satisfy, before the arm moves: what a sentence
names (a bottle, a bowl of a colour or at a position, a landmark) that the detections do not
show, as one line ("I see no purple bowl")."""

from __future__ import annotations

import numpy as np

from avgcli.grounding.parse import ParsedInstruction
from avgcli.grounding.scores import SceneScores


def absent_message(
    rgb: np.ndarray,
    scores: SceneScores,
    classes: list[str],
    parsed: ParsedInstruction,
    colours: list[str],
    min_detection: float = 0.25,
) -> str | None:
    """What ``parsed`` names that the detections in ``scores`` do not show, as one line, or
    ``None``. Checked: a bottle at all; a bowl of the named colour (hue of the detected bowls,
    :mod:`avgcli.grounding.colour`); enough bowls for a position word ("middle" needs three,
    "left"/"right" two); the named landmark, where the candidate head knows its class, judged
    on the faint detections where ``scores`` has them (none of the class at even
    :data:`~avgcli.grounding.scores.FAINT`). Bottles and bowls count from ``min_detection``
    (liberal: refusing a valid instruction costs a task)."""
    from avgcli.grounding.colour import box_hue, fits

    seen = scores.det_scores >= min_detection

    def found(cls: str) -> list[int]:
        if cls not in classes:
            return []
        return ((scores.classes == classes.index(cls)) & seen).nonzero().flatten().tolist()

    if not found("bottle"):
        return "I see no bottle on the table"
    if parsed.destination is not None:
        bowls = found("bowl")
        word = parsed.destination
        if parsed.destination_kind == "colour":
            boxes = [scores.boxes[i].tolist() for i in bowls]
            hues = [box_hue(rgb, (b[0], b[1], b[2], b[3])) for b in boxes]
            if not any(fits(h, word, colours) for h in hues):
                return f"I see no {word} bowl"
        elif parsed.destination_kind == "position":
            need = 3 if word == "middle" else 2
            if len(bowls) < need:
                return f"I see no {word} bowl ({len(bowls)} bowl{'s' * (len(bowls) != 1)} seen)"
    lm = parsed.landmark
    if lm is not None and lm in classes:
        if scores.faint is not None:
            there = bool((scores.faint[2] == classes.index(lm)).any())
        else:
            there = bool(found(lm))
        if not there:
            return f"I see no {lm}"
    return None
