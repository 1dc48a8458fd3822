"""Relation reasoning on detected boxes: the generator's rules, checked on pixels."""

from __future__ import annotations

import pytest
import torch

from avgcli.grounding.infer import SceneScores, select
from avgcli.grounding.relations import fits, pick_related

W = 256.0
BOX = (100.0, 100.0, 140.0, 130.0)  # the landmark


def _bottle(u: float, v: float) -> tuple[float, float, float, float]:
    return (u - 8, v - 8, u + 8, v + 8)


@pytest.mark.parametrize(
    ("rel", "u", "v", "expect"),
    [
        ("on", 120, 115, True),  # centre inside the landmark's box
        ("on", 160, 115, False),
        ("left of", 70, 115, True),
        ("left of", 160, 115, False),
        ("right of", 170, 112, True),
        ("behind", 120, 70, True),  # higher in the image
        ("in front of", 120, 160, True),  # lower in the image
        ("in front of", 120, 70, False),
        ("left of", 120, 115, False),  # a bottle on the landmark is not beside it
        ("left of", 10, 115, False),  # beyond the reach (1.2 x a quarter of the width)
        ("left of", 90, 175, False),  # outside the cone: more in front than left
        ("under", 70, 115, False),  # not a relation the rules know
    ],
)
def test_fits_follows_the_generators_rules(rel: str, u: float, v: float, expect: bool) -> None:
    assert fits(rel, _bottle(u, v), BOX, W) is expect


def test_pick_related_takes_the_best_scored_bottle_that_fits() -> None:
    boxes = [_bottle(170, 112), _bottle(70, 115), _bottle(60, 100)]
    # ranked by network score: 0 first, but 0 is right of the box; 1 is the best that fits
    assert pick_related([0, 1, 2], boxes, BOX, "left of", W) == 1
    assert pick_related([0, 2, 1], boxes, BOX, "left of", W) == 2
    assert pick_related([0], boxes, BOX, "left of", W) is None  # none fits: keep the network's
    assert pick_related([0, 1], boxes, None, "left of", W) is None  # no landmark found


def test_select_with_a_relation_overrules_a_confident_wrong_bottle() -> None:
    classes = ["bottle", "bowl", "box"]
    boxes = torch.tensor([_bottle(170, 112), _bottle(70, 115), BOX, (200.0, 200, 240, 240)])
    scores = SceneScores(
        boxes=boxes,
        det_scores=torch.tensor([0.9, 0.9, 0.8, 0.9]),
        classes=torch.tensor([0, 0, 2, 1]),
        probs=[],
    )
    probs = torch.tensor([[0.95, 0.0], [0.6, 0.0], [0.0, 0.0], [0.0, 0.9]])
    plain, _ = select(scores, probs, classes, False, single=True)
    assert plain == [0]  # the network's confident choice
    checked, _ = select(scores, probs, classes, False, single=True, relation=("left of", "box"))
    assert checked == [1]
    # a landmark class the head does not know: the network's choice stands
    same, _ = select(scores, probs, classes, False, single=True, relation=("left of", "apple"))
    assert same == [0]


def test_the_paper_system_grounds_without_the_relation_check() -> None:
    from pathlib import Path

    from avgcli.pipeline.systems import RELATIONS, System

    paper = System("paper", "audio-visual", "vote", "m", Path("m"), "test")
    ours = System("ours", "active", "fusion", "m", Path("m"), "test")
    assert not paper.relations and ours.relations and not RELATIONS["no-audio"]
    assert "relation check" in ours.describe() and "the paper's" in paper.describe()
