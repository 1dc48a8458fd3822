"""The layout of a table scene: what stands where, in pixels and in the robot frame.

A driver that knows the truth (the simulator) returns a :class:`Layout` with each capture, for
scoring only; models never see it. It is also the JSON sidecar of a recorded scene.

Conventions: pixel boxes are ``(x0, y0, x1, y1)`` in image pixels (x to the right, y down,
x1/y1 exclusive); robot-frame positions are metres in the robot base frame (x forward, y left,
z up), the position of an object's top centre.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

BOTTLE = "bottle"
BOWL = "bowl"


@dataclass
class SceneObject:
    """One object on the table.

    Attributes:
        id: unique within the scene, e.g. ``"bottle_2"``, ``"bowl_0"``, ``"banana_0"``.
        cls: class name: ``"bottle"``, ``"bowl"``, a landmark (``"banana"``, ``"book"``, ...)
            or a clutter class.
        colour: colour word for bowls (``"green"``), else the rendered colour name or ``None``.
        box: pixel box ``(x0, y0, x1, y1)`` of the visible extent.
        centre: pixel ``(u, v)`` of the object's centre.
        position: robot-frame ``(x, y, z)`` of the object's top centre, metres.
        size: footprint ``(length, width)`` in metres and ``height`` in ``size[2]``.
        yaw: rotation about the vertical axis, radians.
        contents: for bottles, the hidden contents name (scoring only).
        fill: for bottles, fill fraction in [0, 1].
        on: id of the object this one rests on, if any.
        in_bowl: id of the bowl a bottle was placed in, if any.
        referable: False for clutter that no instruction names.
        visible_fraction: fraction of the object's footprint not hidden by others.
    """

    id: str
    cls: str
    box: tuple[float, float, float, float]
    centre: tuple[float, float]
    position: tuple[float, float, float]
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    colour: str | None = None
    contents: str | None = None
    fill: float | None = None
    on: str | None = None
    in_bowl: str | None = None
    referable: bool = True
    visible_fraction: float = 1.0

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SceneObject:
        d = dict(d)
        for key in ("box", "centre", "position", "size"):
            if key in d and d[key] is not None:
                d[key] = tuple(d[key])
        return cls(**d)


@dataclass
class Layout:
    """All objects of one scene plus the scene's identity.

    Attributes:
        scene_type: 1..6 as in the manifest's ``scene_types``.
        seed: the seed the simulator drew it from (``None`` for a real scene).
        objects: every object, bottles first.
        image_size: ``(width, height)`` in pixels of the capture the boxes refer to.
    """

    scene_type: int
    objects: list[SceneObject] = field(default_factory=list)
    seed: int | None = None
    image_size: tuple[int, int] = (256, 256)

    def get(self, obj_id: str) -> SceneObject:
        for o in self.objects:
            if o.id == obj_id:
                return o
        raise KeyError(obj_id)

    def of_class(self, cls: str) -> list[SceneObject]:
        return [o for o in self.objects if o.cls == cls]

    @property
    def bottles(self) -> list[SceneObject]:
        return self.of_class(BOTTLE)

    @property
    def bowls(self) -> list[SceneObject]:
        return self.of_class(BOWL)

    def to_json(self) -> dict[str, Any]:
        return {
            "scene_type": self.scene_type,
            "seed": self.seed,
            "image_size": list(self.image_size),
            "objects": [o.to_json() for o in self.objects],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Layout:
        return cls(
            scene_type=int(d["scene_type"]),
            seed=d.get("seed"),
            image_size=tuple(d.get("image_size", (256, 256))),  # type: ignore[arg-type]
            objects=[SceneObject.from_json(o) for o in d["objects"]],
        )
