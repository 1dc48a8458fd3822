"""The world of the ``ur`` twin, shared with the simulator.

The table is a :class:`avgcli.layout.Layout` drawn and changed by the simulator's own
functions (:mod:`avgcli.drivers.sim.scene`: ``sample_layout``, ``remove_object``,
``place_in_bowl``, ``restore``), so scenes, captures and ground truth are those of the
``sim`` driver. What differs: objects move only when the twin hand closes on them or opens
over a place (:class:`TwinWorld.grasp_at`, :class:`TwinWorld.release_at`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from avgcli.layout import BOTTLE, Layout, SceneObject
from avgcli.manifest.schema import Camera, SceneType
from avgcli.seeding import stable_seed

#: The hand closes on a bottle whose axis passes this close to the TCP (m).
GRASP_RADIUS_M = 0.06


@dataclass
class HeldBottle:
    """A bottle in the hand: its contents (for the twin microphone) and the scene object."""

    contents: str
    fill: float
    seed: int
    obj: SceneObject | None = None
    performed: dict[str, int] = field(default_factory=dict)


@dataclass
class TwinWorld:
    """Layout, camera and what the hand holds. ``version`` counts world changes."""

    camera: Camera | None = None
    contents: list[str] = field(default_factory=list)
    layout: Layout | None = None
    scene_seed: int = 0
    version: int = 0
    held: HeldBottle | None = None
    pending: HeldBottle | None = None  # a bottle handed over, waiting for the hand to close

    def new_scene(self, scene_type: SceneType, seed: int) -> None:
        from avgcli.drivers.sim.scene import sample_layout

        if self.camera is None:
            raise ValueError("the data set has no camera settings; add `camera` to it")
        self.scene_seed = stable_seed(seed, "scene", scene_type.id)
        rng = np.random.default_rng(self.scene_seed)
        self.layout = sample_layout(scene_type, self.camera, self.contents, rng)
        self.layout.seed = seed
        self.held = None
        self.version = 0

    def grasp_at(self, tcp: np.ndarray) -> bool:
        """Close the hand at TCP position ``tcp`` (robot frame, m): take a handed-over bottle
        or the bottle whose top is under the TCP. Returns whether the hand holds one."""
        from avgcli.drivers.sim.scene import remove_object

        if self.held is not None:
            return True
        if self.pending is not None:
            self.held, self.pending = self.pending, None
            return True
        if self.layout is None:
            return False
        best, best_d = None, math.inf
        for o in self.layout.objects:
            if o.cls != BOTTLE or o.in_bowl is not None:
                continue
            d = math.hypot(o.position[0] - tcp[0], o.position[1] - tcp[1])
            top, bottom = o.position[2], o.position[2] - o.size[2]
            if d < min(best_d, GRASP_RADIUS_M) and bottom <= tcp[2] <= top + 0.02:
                best, best_d = o, d
        if best is None:
            return False
        obj = remove_object(self.layout, best.id)
        assert obj.contents is not None and obj.fill is not None
        self.held = HeldBottle(
            obj.contents, float(obj.fill), stable_seed(self.scene_seed, "bottle", obj.id), obj=obj
        )
        self.version += 1
        return True

    def release_at(self, tcp: np.ndarray) -> str:
        """Open the hand at ``tcp``: into the bowl under it, back home if it is near where it
        was picked, else stand it on the table there. Returns where it went."""
        from avgcli.drivers.sim.scene import place_in_bowl, restore, update_boxes

        held, self.held = self.held, None
        if held is None:
            return "nothing"
        if held.obj is None or self.layout is None or self.camera is None:
            return "hand-held bottle released"
        obj = held.obj
        self.version += 1
        for bowl in self.layout.bowls:
            r = 0.5 * bowl.size[0]
            if math.hypot(bowl.position[0] - tcp[0], bowl.position[1] - tcp[1]) <= r:
                rng = np.random.default_rng(stable_seed(self.scene_seed, "place", self.version))
                place_in_bowl(self.layout, obj, bowl.id, self.camera, rng)
                return bowl.id
        restore(self.layout, obj, self.camera)
        if math.hypot(obj.position[0] - tcp[0], obj.position[1] - tcp[1]) > GRASP_RADIUS_M:
            obj.position = (round(float(tcp[0]), 5), round(float(tcp[1]), 5), obj.size[2])
            obj.on = None
            update_boxes(self.layout, self.camera)
            return "table"
        return "home"
