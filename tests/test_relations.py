"""Relation reasoning on detected boxes: the generator's rules, checked on pixels."""

from __future__ import annotations

import pytest
import torch

from avgcli.grounding.infer import select
from avgcli.grounding.relations import fits, pick_related
from avgcli.grounding.scores import SceneScores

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
    assert "relation, bowl and height checks" in ours.describe()
    assert "the paper's" in paper.describe()


def test_pick_destination_by_colour_and_by_position() -> None:
    import numpy as np

    from avgcli.grounding.relations import pick_destination

    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[:, :32] = (38, 160, 62)  # a green bowl on the left half
    rgb[:, 32:] = (205, 32, 32)  # a red one on the right
    boxes = {0: (2.0, 2.0, 30.0, 30.0), 1: (34.0, 2.0, 62.0, 30.0)}
    colours = ["green", "red", "blue"]
    # the network prefers bowl 1 (ranked first); the word "green" picks bowl 0
    assert pick_destination([1, 0], boxes, "green", "colour", rgb, colours) == 0
    assert pick_destination([1, 0], boxes, "red", "colour", rgb, colours) == 1
    assert pick_destination([1, 0], boxes, "blue", "colour", rgb, colours) is None  # none fits
    assert pick_destination([1, 0], boxes, "green", "colour", None, colours) is None  # no image
    assert pick_destination([1, 0], boxes, "left", "position", rgb, colours) == 0
    assert pick_destination([0, 1], boxes, "right", "position", rgb, colours) == 1
    assert pick_destination([0, 1], boxes, "middle", "position", rgb, colours) is None
    three = {**boxes, 2: (20.0, 40.0, 40.0, 60.0)}
    assert pick_destination([0, 1, 2], three, "middle", "position", rgb, colours) == 2
    assert pick_destination([0], boxes, "left", "position", rgb, colours) is None  # one bowl


def test_select_with_a_bowl_word_overrules_the_destination_score() -> None:
    classes = ["bottle", "bowl"]
    boxes = torch.tensor([_bottle(128, 60), (20.0, 150, 60, 190), (180.0, 150, 220, 190)])
    scores = SceneScores(boxes=boxes, det_scores=torch.tensor([0.9, 0.9, 0.9]),
                         classes=torch.tensor([0, 1, 1]), probs=[])  # fmt: skip
    probs = torch.tensor([[0.9, 0.0], [0.0, 0.3], [0.0, 0.8]])  # the network: the right bowl
    _, plain = select(scores, probs, classes, True)
    assert plain == 2
    _, checked = select(scores, probs, classes, True, bowl_word=("left", "position", None, []))
    assert checked == 1


def test_the_thresholds_are_chosen_under_the_relation_check() -> None:
    """After training the thresholds are scored under the selection eval-offline applies: a
    relational reference whose network choice is the wrong bottle, but whose geometry picks
    the right one, counts as right at every pair (without the check it would count as wrong
    at every pair, and the choice would be made for a rule that is never run)."""
    import numpy as np

    from avgcli.grounding.model import GroundingConfig
    from avgcli.grounding.parse import ParsedInstruction
    from avgcli.grounding.thresholds import DETECTION_GRID, TARGET_GRID, grid_tra

    classes = ["bottle", "bowl", "box"]
    boxes = torch.tensor([_bottle(170, 112), _bottle(70, 115), BOX])
    scores = SceneScores(boxes=boxes, det_scores=torch.tensor([0.9, 0.9, 0.8]),
                         classes=torch.tensor([0, 0, 2]),
                         probs=[torch.tensor([[0.95, 0.0], [0.6, 0.0], [0.0, 0.0]])])  # fmt: skip
    parsed = ParsedInstruction(text="Find the bottle left of the box.", type="exploratory",
                               relation="left of", landmark="box")  # fmt: skip
    cfg = GroundingConfig(vocab_size=4, classes=classes, anchors=[[16.0, 16.0]])
    rgb = np.zeros((256, 256, 3), np.uint8)
    item = (scores, 0, parsed, rgb, boxes, [1], None)
    grid = grid_tra([item], cfg, [])
    assert set(grid) == {(d, t) for d in DETECTION_GRID for t in TARGET_GRID}
    assert all(v == 1.0 for v in grid.values())
    refused = (scores, 0, None, rgb, boxes, [1], None)  # a sentence the parse refused: a miss
    assert set(grid_tra([item, refused], cfg, []).values()) == {0.5}


def test_the_relation_check_keeps_partly_hidden_bottles_under_a_high_detection_floor() -> None:
    """A bottle on or beside a landmark scores lower (partly hidden); where the model's own
    detection floor is high, the relation check still chooses among bottles down to
    RELATION_FLOOR, and never below it."""
    from avgcli.grounding.infer import RELATION_FLOOR

    classes = ["bottle", "bowl", "box"]
    boxes = torch.tensor([_bottle(170, 112), _bottle(70, 115), BOX])
    probs = torch.tensor([[0.95, 0.0], [0.6, 0.0], [0.0, 0.0]])
    for hidden, picked in [(RELATION_FLOOR + 0.05, [1]), (RELATION_FLOOR - 0.1, [0])]:
        scores = SceneScores(boxes=boxes, det_scores=torch.tensor([0.95, hidden, 0.8]),
                             classes=torch.tensor([0, 0, 2]), probs=[])  # fmt: skip
        cands, _ = select(scores, probs, classes, False, single=True, min_detection=0.85,
                          relation=("left of", "box"))  # fmt: skip
        assert cands == picked
        # without the relation check the floor is the model's own: the left bottle is not seen
        plain, _ = select(scores, probs, classes, False, single=True, min_detection=0.85)
        assert plain == [0]


def test_the_array_hue_is_colorsys_hue_to_the_bit() -> None:
    """The bowl check's hue of a pixel array is the one colorsys gives pixel by pixel."""
    import colorsys

    import numpy as np

    from avgcli.grounding.colour import box_hue, chromatic_hues

    rng = np.random.default_rng(0)
    px = rng.integers(0, 256, (5000, 3)).astype(np.float64) / 255.0
    px = px[px.max(axis=1) > px.min(axis=1)]
    want = np.array([colorsys.rgb_to_hsv(*p)[0] for p in px])
    assert np.array_equal(chromatic_hues(px), want)
    img = np.zeros((40, 40, 3), np.uint8)
    img[10:30, 10:30] = (34, 80, 205)  # the reference blue
    hue = box_hue(img, (10.0, 10.0, 30.0, 30.0))
    blue = 360.0 * colorsys.rgb_to_hsv(34 / 255, 80 / 255, 205 / 255)[0]
    assert hue is not None and abs(hue - blue) < 1e-9
