"""Simulated objects' shapes: real-world sizes, colours, and the extruded parts of each class.

Every object is a small stack of extruded *parts* (a footprint polygon swept from ``z0`` to
``z1`` above the object's base, possibly tapering), defined in the object's own frame (x along
``yaw``, metres) by :func:`object_parts`. Sizes are listed in :mod:`avgcli.drivers.sim.scene`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from avgcli.layout import BOTTLE, BOWL, SceneObject
from avgcli.manifest.schema import Camera

# --- sizes (metres) ----------------------------------------------------------------------
BOTTLE_RADIUS = 0.030
BOTTLE_HEIGHT = 0.110
BOWL_RADIUS = 0.070
BOWL_HEIGHT = 0.060
BOWL_FLOOR_Z = 0.010
"""Height of a bowl's inner floor above its base: a bottle placed in a bowl stands there."""

SUPPORT_CLASSES = ("book", "box", "banana")
"""Landmarks a bottle can rest on (``bottle_on_landmark``)."""
CLUTTER_CLASSES = ("pen", "marker", "block", "tape", "sponge")
# nominal (length, width, height) before jitter; landmarks and clutter vary by +-6 %
SIZES: dict[str, tuple[float, float, float]] = {
    "bottle": (2 * BOTTLE_RADIUS, 2 * BOTTLE_RADIUS, BOTTLE_HEIGHT),
    "bowl": (2 * BOWL_RADIUS, 2 * BOWL_RADIUS, BOWL_HEIGHT),
    "banana": (0.18, 0.075, 0.035),  # footprint bounding box of the curved fruit
    "book": (0.20, 0.14, 0.030),
    "apple": (0.08, 0.08, 0.075),
    "cup": (0.113, 0.08, 0.090),  # body Ø 8 cm plus the handle
    "box": (0.12, 0.09, 0.060),
    "pen": (0.14, 0.010, 0.010),
    "marker": (0.13, 0.018, 0.018),
    "block": (0.04, 0.04, 0.040),
    "tape": (0.096, 0.096, 0.025),
    "sponge": (0.10, 0.07, 0.030),
    "can": (0.066, 0.066, 0.122),  # a drinks can: the shifted style's bottle look-alike
    "jar": (0.075, 0.075, 0.085),  # a squat lidded jar: the randomised training look-alike
    "_generic": (0.10, 0.08, 0.050),
}


# --- shapes -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One extruded piece of an object, in the object's frame (metres, x along yaw).

    Attributes:
        name: material name for the renderer (``"body"``, ``"cap"``, ``"rim"``, ...).
        bottom: ``(K, 2)`` outline at height ``z0`` above the object's base.
        top: ``(K, 2)`` outline at ``z1`` (same K as ``bottom``; a smaller one tapers).
        z0, z1: bottom and top height above the object's base, metres.
        convex: whether the outlines are convex (cheaper, anti-aliased side walls).
        side: draw the side walls (False for decals and the rings inside a bowl).
        show_top: draw the top face (False for a bowl's outer wall, which is open).
        holes: inner contours of the top face (a tape roll's hole); their walls are drawn too.
    """

    name: str
    bottom: np.ndarray
    top: np.ndarray
    z0: float
    z1: float
    convex: bool = True
    side: bool = True
    show_top: bool = True
    holes: tuple[np.ndarray, ...] = ()


def _circle(r: float, n: int = 24, cx: float = 0.0, cy: float = 0.0) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


def _rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def _capsule(length: float, d: float, n_end: int = 5) -> np.ndarray:
    r, h = d / 2, length / 2 - d / 2
    a1 = np.linspace(-np.pi / 2, np.pi / 2, n_end)
    a2 = np.linspace(np.pi / 2, 3 * np.pi / 2, n_end)
    right = np.stack([h + r * np.cos(a1), r * np.sin(a1)], axis=1)
    left = np.stack([-h + r * np.cos(a2), r * np.sin(a2)], axis=1)
    return np.concatenate([right, left])


def _prism(name: str, outline: np.ndarray, z0: float, z1: float, **kw: object) -> Part:
    return Part(name, outline, outline, z0, z1, **kw)  # type: ignore[arg-type]


def _flat(name: str, outline: np.ndarray, z: float, holes: tuple[np.ndarray, ...] = ()) -> Part:
    return Part(name, outline, outline, z, z, side=False, holes=holes)


def banana_outline(length: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Outline ``(2n, 2)`` and centre line ``(n, 2)`` of a curved banana, bbox-centred."""
    n = 12
    radius = 0.13 * length / 0.18
    span = length / radius  # arc angle
    t = np.linspace(-1.0, 1.0, n)
    th = t * span / 2
    centre = np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], axis=1)
    normal = np.stack([-np.sin(th), np.cos(th)], axis=1)
    half = (width / 2) * np.sqrt(np.clip(1 - np.abs(t) ** 2.6, 0.0, 1.0)) + 0.003
    side = normal * half[:, None]
    outline = np.concatenate([centre + side, (centre - side)[::-1]])
    mid = 0.5 * (outline.min(axis=0) + outline.max(axis=0))
    return outline - mid, centre - mid


@lru_cache(maxsize=512)
def _parts_cached(cls: str, length: float, width: float, height: float) -> tuple[Part, ...]:
    lx, wy, h = length, width, height
    if cls == BOTTLE:
        r = lx / 2
        return (
            _prism("body", _circle(r), 0.0, 0.080),
            Part("shoulder", _circle(r), _circle(0.62 * r), 0.080, 0.094),
            _prism("cap", _circle(0.55 * r, 20), 0.094, h),
        )
    if cls == BOWL:
        r = lx / 2
        return (
            Part("outer", _circle(0.64 * r, 28), _circle(r, 28), 0.0, h, show_top=False),
            _flat("floor", _circle(0.60 * r, 28), BOWL_FLOOR_Z),
            _flat("wall_lo", _circle(0.76 * r, 28), 0.40 * h, holes=(_circle(0.60 * r, 28),)),
            _flat("wall_hi", _circle(0.915 * r, 28), 0.75 * h, holes=(_circle(0.76 * r, 28),)),
            _flat("rim", _circle(r, 28), h, holes=(_circle(0.915 * r, 28),)),
        )
    if cls == "banana":
        outline, centre = banana_outline(lx, 0.04 * lx / 0.18)
        n = len(centre)
        up, down = np.array([0.0, 0.004]), np.array([0.0, 0.002])
        ridge = np.concatenate([centre[2:-2] + up, (centre[2:-2] - down)[::-1]])
        tip = np.concatenate([outline[:2], outline[-2:]])
        stem = np.concatenate([outline[n - 2 : n], outline[n : n + 2]])
        return (
            _prism("body", outline, 0.0, h, convex=False),
            _flat("ridge", ridge, h + 2e-4),
            _flat("tip", tip, h + 3e-4),
            _flat("stem", stem, h + 3e-4),
        )
    if cls == "book":
        return (
            _prism("pages", _rect(-lx / 2, lx / 2, -wy / 2, wy / 2), 0.0, h),
            _flat("spine", _rect(-lx / 2, lx / 2, wy / 2 - 0.018, wy / 2), h + 1e-4),
            _flat("label", _rect(-0.06 * lx / 0.2, 0.06 * lx / 0.2, -0.02, 0.025), h + 1e-4),
        )
    if cls == "apple":
        r = lx / 2
        return (
            Part("skin", _circle(0.6 * r), _circle(r), 0.0, 0.55 * h),
            _flat("skin_mid", _circle(0.75 * r), 0.85 * h),
            _flat("skin_top", _circle(0.45 * r), 0.97 * h),
            _flat("stem", _rect(-0.001, 0.012, -0.0015, 0.0015), h + 5e-4),
        )
    if cls == "cup":
        r = wy / 2
        return (
            Part("outer", _circle(r), _circle(r), 0.0, h, show_top=False),
            _prism("handle", _rect(r - 0.002, lx - r, -0.006, 0.006), 0.02, 0.83 * h),
            _flat("floor", _circle(0.78 * r), 0.2 * h),
            _flat("inside", _circle(0.92 * r), 0.75 * h, holes=(_circle(0.78 * r),)),
            _flat("rim", _circle(r), h, holes=(_circle(0.92 * r),)),
        )
    if cls == "can":
        r = wy / 2
        return (
            _prism("body", _circle(r), 0.0, 0.93 * h),
            Part("neck", _circle(r), _circle(0.82 * r), 0.93 * h, h),
            _flat("lid", _circle(0.8 * r), h, holes=(_circle(0.12 * r, cx=0.45 * r),)),
        )
    if cls == "jar":
        r = wy / 2
        return (
            _prism("body", _circle(r), 0.0, 0.82 * h),
            _prism("lid", _circle(1.03 * r), 0.82 * h, h),
        )
    if cls == "box":
        return (
            _prism("carton", _rect(-lx / 2, lx / 2, -wy / 2, wy / 2), 0.0, h),
            _flat("seam", _rect(-lx / 2, lx / 2, -0.001, 0.001), h + 1e-4),
            _flat("tape", _rect(-lx / 2, lx / 2, -0.022, 0.022), h + 2e-4),
        )
    if cls == "pen":
        return (
            _prism("body", _capsule(lx, wy), 0.0, h),
            _flat("tip", _rect(-lx / 2, -lx / 2 + 0.018, -wy / 3, wy / 3), h + 1e-4),
            _flat("clip", _rect(lx / 2 - 0.045, lx / 2 - 0.006, -0.0012, 0.0012), h + 2e-4),
        )
    if cls == "marker":
        return (
            _prism("body", _capsule(lx, wy), 0.0, h),
            _flat("cap", _rect(lx / 2 - 0.3 * lx, lx / 2 - 0.002, -wy / 2, wy / 2), h + 1e-4),
            _flat("band", _rect(-lx / 4, -lx / 4 + 0.012, -wy / 2, wy / 2), h + 1e-4),
        )
    if cls == "block":
        return (_prism("cube", _rect(-lx / 2, lx / 2, -wy / 2, wy / 2), 0.0, h),)
    if cls == "tape":
        r = lx / 2
        hole = _circle(0.70 * r, 24)
        return (
            _prism("roll", _circle(r, 24), 0.0, h, convex=False, holes=(_circle(0.79 * r, 24),)),
            _flat("core", _circle(0.79 * r, 24), h + 1e-4, holes=(hole,)),
        )
    if cls == "sponge":
        return (
            _prism("foam", _rect(-lx / 2, lx / 2, -wy / 2, wy / 2), 0.0, 0.68 * h),
            _prism("scrub", _rect(-lx / 2, lx / 2, -wy / 2, wy / 2), 0.68 * h, h),
        )
    # any other landmark class: a rounded block in the object's colour
    c = _capsule(lx, wy, 7)
    return (_prism("body", c, 0.0, h),)


def object_parts(obj: SceneObject) -> tuple[Part, ...]:
    """The parts of ``obj`` in its own frame (metres), from its class and size."""
    lx, wy, h = (float(s) for s in obj.size)
    return _parts_cached(obj.cls, round(lx, 6), round(wy, 6), round(h, 6))


def to_world(obj: SceneObject, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    out = np.empty((len(pts), 2))
    out[:, 0] = obj.position[0] + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = obj.position[1] + s * pts[:, 0] + c * pts[:, 1]
    return out


def base_z(obj: SceneObject) -> float:
    return float(obj.position[2] - obj.size[2])


@dataclass(frozen=True)
class _Shape:
    """All outline points of an object's parts in one array (projected in one go).

    ``spans[k]`` = ``(bottom, top, holes, hole_bottoms)`` index ranges into ``local``/``zrel``
    for part k; the last ``2 P`` points are the part axes at the top and at mid height.
    """

    parts: tuple[Part, ...]
    local: np.ndarray
    zrel: np.ndarray
    spans: tuple[tuple[tuple[int, int], tuple[int, int], tuple[tuple[int, int], ...],
                       tuple[tuple[int, int], ...]], ...]
    n_outline: int
    side_bottom: np.ndarray  # indices of the side parts' outline points (footprint, shadows)
    radius: tuple[float, ...]  # per part: largest distance of its top outline from the axis, m
    footprint: tuple[np.ndarray, ...]  # local-frame footprint polygons (see :func:`footprint`)


@lru_cache(maxsize=512)
def _shape_cached(cls: str, length: float, width: float, height: float) -> _Shape:
    parts = _parts_cached(cls, length, width, height)
    chunks: list[np.ndarray] = []
    zs: list[np.ndarray] = []
    spans = []
    pos = 0

    def add(pts: np.ndarray, z: float) -> tuple[int, int]:
        nonlocal pos
        chunks.append(pts)
        zs.append(np.full(len(pts), z))
        pos += len(pts)
        return pos - len(pts), pos

    solid: list[np.ndarray] = []
    for p in parts:
        b = add(p.bottom, p.z0)
        t = add(p.top, p.z1)
        holes = tuple(add(hh, p.z1) for hh in p.holes)
        hole_b = tuple(add(hh, p.z0) for hh in p.holes)
        spans.append((b, t, holes, hole_b))
        if p.side:
            solid.append(np.arange(b[0], t[1]))
    n_outline = pos
    for p in parts:
        add(np.zeros((1, 2)), p.z1)
    for p in parts:
        add(np.zeros((1, 2)), 0.5 * (p.z0 + p.z1))
    side = np.concatenate(solid) if solid else np.arange(n_outline)
    radius = tuple(float(np.max(np.hypot(p.top[:, 0], p.top[:, 1]))) for p in parts)
    convex_pts = [q for p in parts if p.side and p.convex for q in (p.bottom, p.top)]
    foot = [p.bottom for p in parts if p.side and not p.convex]
    if convex_pts:
        hull = cv2.convexHull(np.concatenate(convex_pts).astype(np.float32)).reshape(-1, 2)
        foot.insert(0, hull.astype(np.float64))
    return _Shape(parts, np.concatenate(chunks), np.concatenate(zs), tuple(spans), n_outline,
                  side, radius, tuple(foot))


def shape_of(obj: SceneObject) -> _Shape:
    lx, wy, h = (float(s) for s in obj.size)
    return _shape_cached(obj.cls, round(lx, 6), round(wy, 6), round(h, 6))


def world_points(obj: SceneObject, shape: _Shape) -> np.ndarray:
    """``(N, 3)`` robot-frame points of all outlines (then the part axes) of ``obj``."""
    out = np.empty((len(shape.local), 3))
    out[:, :2] = to_world(obj, shape.local)
    out[:, 2] = base_z(obj) + shape.zrel
    return out


def footprint(obj: SceneObject) -> list[np.ndarray]:
    """Robot-frame footprint of ``obj``: polygons ``(K, 2)`` in metres whose union covers the
    object's extent seen from straight above (what may not overlap another object): the convex
    hull of its convex parts (a cup's handle included) plus its non-convex parts (a banana)."""
    return [to_world(obj, p) for p in shape_of(obj).footprint]


def outline_points(obj: SceneObject) -> np.ndarray:
    """Outlines of the solid parts of ``obj`` at their heights: ``(N, 3)`` robot-frame
    points, metres (what the camera can see of it, what casts its shadow)."""
    shape = shape_of(obj)
    return world_points(obj, shape)[shape.side_bottom]


class Projector:
    """``project`` for many small point sets: the camera's matrices computed once."""

    def __init__(self, camera: Camera) -> None:
        m = np.linalg.inv(np.asarray(camera.camera_to_robot, dtype=np.float64))
        self.r, self.t = m[:3, :3].T.copy(), m[:3, 3].copy()
        self.f = np.array([camera.fx, camera.fy])
        self.c = np.array([camera.cx, camera.cy])
        self.f_mean = math.sqrt(camera.fx * camera.fy)

    def __call__(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pc = pts @ self.r + self.t
        z = pc[:, 2]
        return pc[:, :2] / z[:, None] * self.f + self.c, z


