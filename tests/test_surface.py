"""What a depth image shows at a place target: bowls, free table, objects, the table's edge."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from avgcli.drivers.sim import SimDriver
from avgcli.drivers.sim.world import blocked_at
from avgcli.drivers.surface import BOWL, OCCUPIED, OFF_TABLE, TABLE, UNSEEN, classify_place
from avgcli.manifest.paper import paper_manifest

M = paper_manifest()


def _frame(scene: int, seed: int) -> tuple[np.ndarray, object]:
    d = SimDriver({})
    d.connect()
    d.configure(sample_rate=16000, camera=M.camera, contents=M.content_names)
    d.new_scene(M.scene_type(scene), seed)
    f = d.capture()
    return f.depth, f.layout


@pytest.mark.parametrize(("scene", "seed"), [(1, 0), (3, 5), (4, 2)])
def test_bowls_bottles_free_table_and_the_edge(scene: int, seed: int) -> None:
    assert M.camera is not None
    depth, layout = _frame(scene, seed)
    for bowl in layout.bowls:  # type: ignore[attr-defined]
        assert classify_place(depth, M.camera, bowl.position[:2]).kind == BOWL
    for bottle in layout.bottles:  # type: ignore[attr-defined]
        assert classify_place(depth, M.camera, bottle.position[:2]).kind == OCCUPIED
    held = copy.copy(layout.bottles[0])  # type: ignore[attr-defined]  # a bottle in the hand
    rng = np.random.default_rng(seed)
    free = 0
    while free < 5:
        xy = (float(rng.uniform(0.35, 0.85)), float(rng.uniform(-0.25, 0.25)))
        if blocked_at(layout, held, xy, M.camera) is None:  # type: ignore[arg-type]
            assert classify_place(depth, M.camera, xy).kind == TABLE
            free += 1
    assert classify_place(depth, M.camera, (1.5, 0.0)).kind == OFF_TABLE
    assert classify_place(depth, M.camera, (float("nan"), 0.0)).kind == OFF_TABLE
    assert classify_place(np.zeros_like(depth), M.camera, (0.6, 0.0)).kind == UNSEEN


def test_a_bowl_holding_bottles_is_still_a_bowl() -> None:
    """Bottles standing in a bowl hide part of its rim and floor; it still takes one more."""
    from avgcli.drivers.base import Target

    assert M.camera is not None
    d = SimDriver({})
    d.connect()
    d.configure(sample_rate=16000, camera=M.camera, contents=M.content_names)
    d.new_scene(M.scene_type(3), 5)
    layout = d.capture().layout
    assert layout is not None
    bowl = layout.bowls[0]
    for b in layout.bottles[:3]:
        d.pick(Target(pixel=b.centre, position=b.position))
        d.place(Target(pixel=bowl.centre, position=bowl.position, object_id=bowl.id))
        f = d.capture()
        assert classify_place(f.depth, M.camera, bowl.position[:2]).kind == BOWL
