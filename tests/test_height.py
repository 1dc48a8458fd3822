"""The height check: objects measured above the fitted table plane, flat clutter dropped."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avgcli.grounding.height import FLOOR_FRACTION, height_floor, object_heights, table_plane
from avgcli.grounding.infer import select
from avgcli.grounding.scores import SceneScores

CLASSES = ["bottle", "bowl", "sponge"]
BOTTLE = (40.0, 40.0, 60.0, 60.0)  # a bottle's box, pixels
SPONGE = (150.0, 150.0, 190.0, 180.0)  # flat clutter taken for a bottle
BARE = (100.0, 200.0, 120.0, 220.0)  # a box on bare table


def _scene(tilt: float = 0.0, holes: bool = False) -> np.ndarray:
    """A 256 x 256 depth image: a table 1 m away (tilted by ``tilt`` m per 256 px across),
    a 0.11 m bottle and a 0.03 m sponge; ``holes``: every fifth pixel reads 0."""
    uu = np.mgrid[0:256, 0:256][1].astype(np.float32)
    depth = 1.0 + tilt * uu / 256
    x0, y0, x1, y1 = (int(c) for c in BOTTLE)
    depth[y0:y1, x0:x1] -= 0.11
    x0, y0, x1, y1 = (int(c) for c in SPONGE)
    depth[y0:y1, x0:x1] -= 0.03
    if holes:
        depth.ravel()[::5] = 0.0
    return depth.astype(np.float32)


@pytest.mark.parametrize(("tilt", "holes"), [(0.0, False), (0.05, False), (0.0, True)])
def test_heights_are_measured_above_the_fitted_table(tilt: float, holes: bool) -> None:
    depth = _scene(tilt, holes)
    h = object_heights(depth, np.array([BOTTLE, SPONGE, BARE]))
    assert h == pytest.approx([0.11, 0.03, 0.0], abs=0.004)


def test_a_plane_of_inverse_depth_fits_a_tilted_table_exactly() -> None:
    vv, uu = np.mgrid[0:256, 0:256].astype(np.float64)
    inv = 1.0 + 0.0002 * uu - 0.0001 * vv  # what a pinhole camera sees of any plane
    coef = table_plane((1.0 / inv).astype(np.float32))
    assert coef is not None
    assert coef == pytest.approx([1.0, 0.0002, -0.0001], rel=1e-3, abs=1e-6)


def test_no_depth_measures_nothing() -> None:
    empty = np.zeros((256, 256), np.float32)
    assert table_plane(empty) is None
    assert np.isnan(object_heights(empty, np.array([BOTTLE]))).all()
    depth = _scene()
    depth[40:60, 40:60] = 0.0  # the box's centre has no reading
    assert np.isnan(object_heights(depth, np.array([BOTTLE]))[0])


def test_the_floor_is_a_fraction_of_the_true_bottles_median() -> None:
    assert height_floor(np.array([0.10, 0.11, 0.12, np.nan])) == pytest.approx(
        FLOOR_FRACTION * 0.11
    )
    assert height_floor(np.array([np.nan])) is None
    assert height_floor(np.zeros(0)) is None


def _scores(heights: list[float] | None) -> tuple[SceneScores, torch.Tensor]:
    boxes = torch.tensor([BOTTLE, SPONGE, BARE, (200.0, 20.0, 240.0, 60.0)])
    scores = SceneScores(
        boxes=boxes,
        det_scores=torch.tensor([0.9, 0.9, 0.8, 0.9]),
        classes=torch.tensor([0, 0, 0, 1]),
        probs=[],
        heights=None if heights is None else torch.tensor(heights),
    )
    probs = torch.tensor([[0.8, 0.0], [0.95, 0.0], [0.7, 0.0], [0.0, 0.9]])
    return scores, probs


def test_select_drops_flat_candidates_and_keeps_unmeasured_ones() -> None:
    scores, probs = _scores([0.11, 0.03, float("nan"), 0.06])
    plain, dest = select(scores, probs, CLASSES, True)
    assert plain == [1, 0, 2] and dest == 3  # the sponge scores best without the check
    checked, dest = select(scores, probs, CLASSES, True, min_height=0.07)
    assert checked == [0, 2] and dest == 3  # the sponge is dropped, the unmeasured box stays
    # without heights (no depth) the check does nothing
    scores, probs = _scores(None)
    assert select(scores, probs, CLASSES, True, min_height=0.07)[0] == [1, 0, 2]


def test_select_keeps_every_bottle_when_none_is_tall_enough() -> None:
    scores, probs = _scores([0.01, 0.02, 0.0, 0.06])  # a depth fault, not a flat table
    assert select(scores, probs, CLASSES, False, min_height=0.07)[0] == [1, 0, 2]


def test_the_relation_check_chooses_among_the_tall_bottles_only() -> None:
    classes = ["bottle", "bowl", "box"]
    lm = (100.0, 100.0, 140.0, 130.0)
    # two bottles left of the box: the better scored one is flat clutter
    boxes = torch.tensor([(62.0, 107.0, 78.0, 123.0), (52.0, 100.0, 68.0, 116.0), lm])
    scores = SceneScores(
        boxes=boxes,
        det_scores=torch.tensor([0.9, 0.9, 0.8]),
        classes=torch.tensor([0, 0, 2]),
        probs=[],
        heights=torch.tensor([0.02, 0.11, 0.06]),
    )
    probs = torch.tensor([[0.9, 0.0], [0.6, 0.0], [0.0, 0.0]])
    rel = ("left of", "box")
    assert select(scores, probs, classes, False, single=True, relation=rel)[0] == [0]
    kept = select(scores, probs, classes, False, single=True, relation=rel, min_height=0.07)
    assert kept[0] == [1]


def test_each_system_selects_with_the_thresholds_chosen_for_its_rule() -> None:
    """Ours (the checks on) selects with ``min_detection`` / ``target_threshold`` and the height
    floor; the network alone (the paper's system) with its own pair, where the model has one."""
    from avgcli.grounding.infer import select_parsed
    from avgcli.grounding.model import GroundingConfig
    from avgcli.grounding.parse import ParsedInstruction

    scores, probs = _scores([0.11, 0.03, float("nan"), 0.06])
    scores.probs = [probs]
    parsed = ParsedInstruction(text="Put the bottles with pills in the left bowl.",
                               type="classification", content="pill")  # fmt: skip
    cfg = GroundingConfig(vocab_size=4, classes=CLASSES, anchors=[[16.0, 16.0]],
                          min_detection=0.5, target_threshold=0.5, min_height=0.07,
                          network_min_detection=0.85, network_target_threshold=0.75)  # fmt: skip
    ours, _ = select_parsed(scores, 0, parsed, cfg, None, [], relations=True)
    assert ours == [0, 2]  # the sponge under the floor
    alone, _ = select_parsed(scores, 0, parsed, cfg, None, [], relations=False)
    assert alone == [1, 0]  # its own pair: the box scoring 0.8 falls under 0.85, no height
    old = GroundingConfig(vocab_size=4, classes=CLASSES, anchors=[[16.0, 16.0]])
    assert select_parsed(scores, 0, parsed, old, None, [], relations=False)[0] == [1, 0, 2]


def test_the_thresholds_are_chosen_with_the_height_check_on() -> None:
    """The grid scores a scene whose best-scored 'bottle' is flat clutter as right at every pair
    once the height floor is in the config, and the network alone's grid as wrong."""
    from avgcli.grounding.model import GroundingConfig
    from avgcli.grounding.parse import ParsedInstruction
    from avgcli.grounding.thresholds import grid_tra

    scores, probs = _scores([0.11, 0.03, 0.11, 0.06])
    scores.probs = [probs]
    parsed = ParsedInstruction(text="Put the bottles with pills in the left bowl.",
                               type="classification", content="pill")  # fmt: skip
    cfg = GroundingConfig(vocab_size=4, classes=CLASSES, anchors=[[16.0, 16.0]],
                          min_height=0.07)  # fmt: skip
    item = (scores, 0, parsed, np.zeros((256, 256, 3), np.uint8), scores.boxes[[0, 2]], [0, 1],
            None)  # fmt: skip
    assert set(grid_tra([item], cfg, []).values()) <= {1.0, 0.0}
    assert grid_tra([item], cfg, [])[(0.5, 0.5)] == 1.0
    assert grid_tra([item], cfg, [], relations=False)[(0.5, 0.5)] == 0.0


def test_a_bottle_on_a_landmark_is_told_by_its_height() -> None:
    """``on`` wants a raised bottle; a direction never means the bottle standing on the
    landmark; without the landmark's box only ``on`` is judged; NaN and empty results stay."""
    from avgcli.grounding.height import RAISED, on_or_beside

    lm = (100.0, 100.0, 140.0, 130.0)
    boxes = [(110.0, 105.0, 126.0, 121.0), (60.0, 105.0, 76.0, 121.0), (150.0, 105.0, 166.0, 121.0)]
    hs = np.array([0.11 + 0.06, 0.11, float("nan")])  # on the box, on the table, unmeasured
    assert on_or_beside([1, 0, 2], boxes, hs, lm, "on", 0.11) == [0, 2]
    assert on_or_beside([0, 1, 2], boxes, hs, lm, "left of", 0.11) == [1, 2]
    assert on_or_beside([0, 1], boxes, hs, None, "on", 0.11) == [0]
    assert on_or_beside([0, 1], boxes, hs, None, "left of", 0.11) == [0, 1]
    flat = np.array([0.11, 0.11 + RAISED / 2, 0.11])
    assert on_or_beside([1, 0], boxes, flat, lm, "on", 0.11) == [1, 0]  # none raised: unchanged


def test_select_finds_the_bottle_on_a_hidden_landmark_by_height() -> None:
    """'the bottle on the box' with the box not detected (the bottle on it hides it): the
    best-scored raised bottle, where the network preferred one on the table."""
    classes = ["bottle", "bowl", "box"]
    boxes = torch.tensor([(110.0, 105.0, 126.0, 121.0), (60.0, 105.0, 76.0, 121.0)])
    scores = SceneScores(boxes=boxes, det_scores=torch.tensor([0.9, 0.9]),
                         classes=torch.tensor([0, 0]), probs=[],
                         heights=torch.tensor([0.17, 0.11]))  # fmt: skip
    probs = torch.tensor([[0.2, 0.0], [0.6, 0.0]])
    rel = ("on", "box")
    assert select(scores, probs, classes, False, single=True, relation=rel)[0] == [1]
    picked = select(scores, probs, classes, False, single=True, relation=rel, bottle_height=0.11)
    assert picked[0] == [0]
