"""Simulated table scenes: object shapes, the layout sampler and the world updates.

The world is a table (the plane ``z = 0`` of the robot frame) seen from above by the
:class:`~avgcli.manifest.schema.Camera`. Every object is a small stack of extruded *parts*
(a footprint polygon swept from ``z0`` to ``z1`` above the object's base, possibly tapering),
defined in the object's own frame (x along ``yaw``, metres) by :func:`object_parts`; real-world
sizes:

==========  ==========================================================================
bottle      cylinder Ø 6 cm, 11 cm tall, shoulder and a Ø 3.3 cm cap; all identical
bowl        Ø 14 cm at the rim, 6 cm tall, Ø 8.4 cm floor 1 cm above the table
banana      18 × 4 cm curved, 3.5 cm tall          book   20 × 14 × 3 cm (± 6 %)
apple       Ø 8 cm, 7.5 cm tall, stem              cup    Ø 8 cm, 9 cm tall, handle
box         12 × 9 × 6 cm cardboard, tape strip
clutter     pen 14 × 1 cm, marker 13 × 1.8 cm, block 3-4.5 cm cube, tape roll Ø 9.6 cm,
            sponge 10 × 7 × 3 cm
==========  ==========================================================================

:func:`scene_layers` projects the parts into the image as painter's-algorithm *layers*
(sorted by height: side walls at their base height, tops at their top height), which both the
renderer (:mod:`avgcli.drivers.sim.render`) and :func:`update_boxes` (boxes and visible
fractions from an object-id buffer) draw, so boxes always match the rendered pixels.

:func:`sample_layout` draws a scene that follows a scene type's
:class:`~avgcli.manifest.schema.LayoutRules`; :func:`remove_object`, :func:`place_in_bowl` and
:func:`restore` change the world as the simulated robot picks, places and puts back bottles.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import Literal

import cv2
import numpy as np

from avgcli.camera import visible_table_region
from avgcli.layout import BOTTLE, BOWL, Layout, SceneObject
from avgcli.manifest.schema import Camera, SceneType

__all__ = [
    "BOTTLE_HEIGHT",
    "BOTTLE_RADIUS",
    "BOWL_FLOOR_Z",
    "BOWL_HEIGHT",
    "BOWL_RADIUS",
    "CLUTTER_CLASSES",
    "SUPPORT_CLASSES",
    "Layer",
    "Part",
    "footprint",
    "object_layers",
    "object_parts",
    "outline_points",
    "place_in_bowl",
    "remove_object",
    "restore",
    "sample_layout",
    "scene_geometry",
    "scene_layers",
    "update_boxes",
]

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
_FLAT_CLUTTER = ("pen", "marker", "block")  # may lie on a book or a box

# nominal (length, width, height) before jitter; landmarks and clutter vary by +-6 %
_SIZES: dict[str, tuple[float, float, float]] = {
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
    "_generic": (0.10, 0.08, 0.050),
}

_COLOURS: dict[str, tuple[str, ...]] = {
    "banana": ("yellow",),
    "book": ("red", "navy", "darkgreen", "black", "white", "teal", "maroon", "grey"),
    "apple": ("red", "red", "green"),
    "cup": ("white", "red", "blue", "black", "teal", "yellow"),
    "box": ("brown",),
    "pen": ("blue", "black", "red", "white", "green"),
    "marker": ("black", "red", "blue", "green"),
    "block": ("red", "green", "blue", "yellow", "orange", "purple"),
    "tape": ("beige", "clear", "silver"),
    "sponge": ("yellow",),
}

_CLEARANCE = (0.006, 0.03)  # gap between neighbours on the table, metres (min, typical max)
_GRID_RES = 0.0025  # occupancy grid cell, metres
_IMAGE_MARGIN_PX = 2.0
_MIN_VISIBLE = {"bottle": 0.85, "bowl": 0.75, "landmark": 0.6, "support": 0.35, "clutter": 0.2}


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


def _banana_outline(length: float, width: float) -> tuple[np.ndarray, np.ndarray]:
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
        outline, centre = _banana_outline(lx, 0.04 * lx / 0.18)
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


def _to_world(obj: SceneObject, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    out = np.empty((len(pts), 2))
    out[:, 0] = obj.position[0] + c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = obj.position[1] + s * pts[:, 0] + c * pts[:, 1]
    return out


def _base_z(obj: SceneObject) -> float:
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


def _shape(obj: SceneObject) -> _Shape:
    lx, wy, h = (float(s) for s in obj.size)
    return _shape_cached(obj.cls, round(lx, 6), round(wy, 6), round(h, 6))


def _world_points(obj: SceneObject, shape: _Shape) -> np.ndarray:
    """``(N, 3)`` robot-frame points of all outlines (then the part axes) of ``obj``."""
    out = np.empty((len(shape.local), 3))
    out[:, :2] = _to_world(obj, shape.local)
    out[:, 2] = _base_z(obj) + shape.zrel
    return out


def footprint(obj: SceneObject) -> list[np.ndarray]:
    """Robot-frame footprint of ``obj``: polygons ``(K, 2)`` in metres whose union covers the
    object's extent seen from straight above (what may not overlap another object): the convex
    hull of its convex parts (a cup's handle included) plus its non-convex parts (a banana)."""
    return [_to_world(obj, p) for p in _shape(obj).footprint]


def outline_points(obj: SceneObject) -> np.ndarray:
    """Outlines of the solid parts of ``obj`` at their heights: ``(N, 3)`` robot-frame
    points, metres (what the camera can see of it, what casts its shadow)."""
    shape = _shape(obj)
    return _world_points(obj, shape)[shape.side_bottom]


class _Projector:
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


# --- projection into layers ------------------------------------------------------------
_SHIFT = 3
_SCALE = float(1 << _SHIFT)


def to_cv(poly: np.ndarray) -> np.ndarray:
    """Pixel polygon ``(K, 2)`` float -> int32 fixed point for cv2 drawing with ``shift=3``."""
    return np.round(poly * _SCALE).astype(np.int32)


@dataclass(frozen=True)
class Layer:
    """One painter's-algorithm drawing step: part of one object, projected into the image.

    Attributes:
        index: index of the object in ``layout.objects``.
        part: the part's material name.
        kind: ``"side"`` (walls, drawn piece by piece, each a simple polygon), ``"top"`` (one
            face; its contours are filled together, even-odd, so holes stay open) or
            ``"inner"`` (the walls of a hole).
        key: sorting height, metres (walls sort at their base, faces at their height).
        depth: depth written for the layer, metres along the optical axis.
        polys: pixel polygons, each ``(K, 2)`` int32 in cv2 fixed point (``shift=3``: pixel
            coordinates times 8); :func:`draw_layer` fills them.
        convex: ``polys`` is a single convex polygon.
        centre: pixel ``(u, v)`` of the face's centre (object axis at the face height).
        radius: about the face's radius in pixels (for shading).
    """

    index: int
    part: str
    kind: Literal["side", "top", "inner"]
    key: float
    depth: float
    polys: tuple[np.ndarray, ...]
    convex: bool
    centre: tuple[float, float]
    radius: float

    @cached_property
    def bbox(self) -> tuple[float, float, float, float]:
        """Pixel ``(u0, v0, u1, v1)`` bounds of ``polys``."""
        pts = self.polys[0] if len(self.polys) == 1 else np.concatenate(self.polys)
        lo, hi = pts.min(axis=0) / _SCALE, pts.max(axis=0) / _SCALE
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _quads(bot: np.ndarray, top: np.ndarray) -> list[np.ndarray]:
    nb, nt = np.roll(bot, -1, axis=0), np.roll(top, -1, axis=0)
    q = np.stack([bot, nb, nt, top], axis=1)
    return list(q)


def _object_layers(obj: SceneObject, index: int, proj: _Projector,
                   projected: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                   ) -> list[Layer]:
    """Layers of one object; ``projected`` = its points' ``(uv, depth, fixed-point uv)``."""
    shape = _shape(obj)
    if projected is None:
        uv, depth = proj(_world_points(obj, shape))
        fixed = np.round(uv * _SCALE).astype(np.int32)
    else:
        uv, depth, fixed = projected
    n, n_parts = shape.n_outline, len(shape.parts)
    zb = _base_z(obj)
    layers: list[Layer] = []
    for k, p in enumerate(shape.parts):
        (b0, b1), (t0, t1), holes, hole_b = shape.spans[k]
        bot, top = fixed[b0:b1], fixed[t0:t1]
        cu, cv_ = uv[n + k]
        centre = (float(cu), float(cv_))
        radius = shape.radius[k] * proj.f_mean / float(depth[n + k])
        if p.side:
            key = zb + p.z0 + 5e-4
            dmid = float(depth[n + n_parts + k])
            if p.convex and not p.holes:
                hull = cv2.convexHull(np.concatenate([bot, top])).reshape(-1, 2)
                layers.append(Layer(index, p.name, "side", key, dmid, (hull,), True, centre,
                                    radius))
            else:
                pieces = _quads(bot, top) if p.holes else [bot, *_quads(bot, top)]
                layers.append(Layer(index, p.name, "side", key, dmid, tuple(pieces), False,
                                    centre, radius))
                for (h0, h1), (g0, g1) in zip(holes, hole_b, strict=True):
                    inner = tuple(_quads(fixed[g0:g1], fixed[h0:h1]))
                    layers.append(Layer(index, p.name, "inner", key + 1e-5, dmid, inner, False,
                                        centre, radius))
        if p.show_top:
            contours = (top, *(fixed[h0:h1] for h0, h1 in holes))
            layers.append(Layer(index, p.name, "top", zb + p.z1, float(depth[n + k]), contours,
                                p.convex and not p.holes, centre, radius))
    return layers


def _sort(layers: list[Layer]) -> list[Layer]:
    order = sorted(range(len(layers)), key=lambda j: (round(layers[j].key, 6), layers[j].index, j))
    return [layers[j] for j in order]


def object_layers(obj: SceneObject, index: int, camera: Camera) -> list[Layer]:
    """Project the parts of one object into painter's layers (unsorted)."""
    return _object_layers(obj, index, _Projector(camera))


def scene_geometry(layout: Layout, camera: Camera
                   ) -> tuple[list[Layer], list[np.ndarray]]:
    """Sorted layers of the whole scene and, per object, the robot-frame points of its solid
    outlines ``(N, 3)`` (for shadows)."""
    proj = _Projector(camera)
    layers: list[Layer] = []
    solids: list[np.ndarray] = []
    if not layout.objects:
        return layers, solids
    shapes = [_shape(o) for o in layout.objects]
    worlds = [_world_points(o, sh) for o, sh in zip(layout.objects, shapes, strict=True)]
    uv, depth = proj(np.concatenate(worlds))  # one projection for the whole scene
    fixed = np.round(uv * _SCALE).astype(np.int32)
    pos = 0
    for i, (obj, sh, world) in enumerate(zip(layout.objects, shapes, worlds, strict=True)):
        n = len(world)
        sl = slice(pos, pos + n)
        layers.extend(_object_layers(obj, i, proj, (uv[sl], depth[sl], fixed[sl])))
        solids.append(world[sh.side_bottom])
        pos += n
    return _sort(layers), solids


def scene_layers(layout: Layout, camera: Camera) -> list[Layer]:
    """All layers of all objects, in drawing order (lowest first; stable within an object)."""
    return scene_geometry(layout, camera)[0]


def draw_layer(img: np.ndarray, layer: Layer, value: float | tuple[float, ...],
               line_type: int = cv2.LINE_8, offset: tuple[int, int] = (0, 0)) -> None:
    """Fill a layer's pixels in ``img`` (any dtype cv2 draws on) with ``value``.

    ``offset`` (pixels) is subtracted from the layer's coordinates (drawing into a crop).
    """
    polys = layer.polys
    if offset != (0, 0):
        o = np.array(offset, dtype=np.int32) * int(_SCALE)
        polys = tuple(p - o for p in polys)
    if layer.kind == "top":
        cv2.fillPoly(img, list(polys), value, line_type, _SHIFT)
    elif layer.convex:
        cv2.fillConvexPoly(img, polys[0], value, line_type, _SHIFT)
    else:
        for p in polys:
            cv2.fillPoly(img, [p], value, line_type, _SHIFT)


# --- boxes -------------------------------------------------------------------------------
def id_buffer(layout: Layout, camera: Camera, layers: list[Layer] | None = None) -> np.ndarray:
    """Which object each pixel shows: ``(H, W)`` int32, object index or -1 for the table."""
    if layers is None:
        layers = scene_layers(layout, camera)
    buf = np.zeros((camera.height, camera.width), np.uint16)
    for layer in layers:
        draw_layer(buf, layer, layer.index + 1)
    return buf.astype(np.int32) - 1


def update_boxes(layout: Layout, camera: Camera) -> None:
    """Recompute every object's ``box``, ``centre`` and ``visible_fraction`` in place.

    ``box`` is the visible extent ``(x0, y0, x1, y1)`` in pixel indices (columns x0..x1-1,
    rows y0..y1-1 show the object), clipped to the image; when nothing of an object is
    visible it is the extent of the hidden silhouette and ``visible_fraction`` is 0.
    ``centre`` is the projection of ``position`` (the top centre). ``visible_fraction`` is the
    share of the object's silhouette (all its own pixels if it were alone) that the painter's
    algorithm leaves visible.
    """
    layers = scene_layers(layout, camera)
    ids = id_buffer(layout, camera, layers)
    h, w = camera.height, camera.width
    by_obj: dict[int, list[Layer]] = {}
    for layer in layers:
        by_obj.setdefault(layer.index, []).append(layer)
    proj = _Projector(camera)
    for i, obj in enumerate(layout.objects):
        mine = by_obj.get(i, [])
        uv, _ = proj(np.array([obj.position], dtype=np.float64))
        obj.centre = (float(uv[0, 0]), float(uv[0, 1]))
        obj.visible_fraction, obj.box = 0.0, (0.0, 0.0, 0.0, 0.0)
        if not mine:
            continue
        x0 = max(math.floor(min(m.bbox[0] for m in mine)) - 1, 0)
        y0 = max(math.floor(min(m.bbox[1] for m in mine)) - 1, 0)
        x1 = min(math.ceil(max(m.bbox[2] for m in mine)) + 2, w)
        y1 = min(math.ceil(max(m.bbox[3] for m in mine)) + 2, h)
        if x1 <= x0 or y1 <= y0:
            continue
        alone = np.zeros((y1 - y0, x1 - x0), np.uint8)
        for layer in mine:
            draw_layer(alone, layer, 1, offset=(x0, y0))
        full = int(np.count_nonzero(alone))
        seen = ids[y0:y1, x0:x1] == i
        vis = int(np.count_nonzero(seen))
        mask = seen if vis > 0 else alone.astype(bool)
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        if len(rows):
            obj.box = (float(x0 + cols[0]), float(y0 + rows[0]),
                       float(x0 + cols[-1] + 1), float(y0 + rows[-1] + 1))
        obj.visible_fraction = float(vis / full) if full > 0 else 0.0
    layout.image_size = (w, h)
    setattr(layout, _CAMERA, camera)  # remove_object() without a camera reuses it


_CAMERA = "_avg_camera"


# --- occupancy ---------------------------------------------------------------------------
class _Occupancy:
    """Top-down occupancy grid of the table (cells hold object index + 1, 0 = free)."""

    def __init__(self, region: tuple[float, float, float, float]) -> None:
        x0, x1, y0, y1 = region
        self.x0, self.y0 = x0 - 0.1, y0 - 0.1
        self.nx = math.ceil((x1 - x0 + 0.2) / _GRID_RES)
        self.ny = math.ceil((y1 - y0 + 0.2) / _GRID_RES)
        self.grid = np.zeros((self.nx, self.ny), np.uint16)

    def _cells(self, poly: np.ndarray) -> np.ndarray:
        # cv2 points are (col, row) = (y, x)
        q = np.stack([(poly[:, 1] - self.y0) / _GRID_RES, (poly[:, 0] - self.x0) / _GRID_RES], 1)
        return np.round(q * _SCALE).astype(np.int32)

    def _mask(self, polys: list[np.ndarray], clearance: float
              ) -> tuple[slice, slice, np.ndarray] | None:
        allp = np.concatenate(polys)
        pad = clearance + 2 * _GRID_RES
        r0 = int((allp[:, 0].min() - pad - self.x0) / _GRID_RES)
        r1 = int((allp[:, 0].max() + pad - self.x0) / _GRID_RES) + 2
        c0 = int((allp[:, 1].min() - pad - self.y0) / _GRID_RES)
        c1 = int((allp[:, 1].max() + pad - self.y0) / _GRID_RES) + 2
        if r0 < 0 or c0 < 0 or r1 > self.nx or c1 > self.ny:
            return None
        m = np.zeros((r1 - r0, c1 - c0), np.uint8)
        off = np.array([c0, r0]) * int(_SCALE)
        thick = round(2 * clearance / _GRID_RES)
        for p in polys:
            cp = self._cells(p) - off
            cv2.fillPoly(m, [cp], 1, cv2.LINE_8, _SHIFT)
            if thick > 0:
                cv2.polylines(m, [cp], True, 1, thick, cv2.LINE_8, _SHIFT)
        return slice(r0, r1), slice(c0, c1), m.astype(bool)

    def free(self, polys: list[np.ndarray], clearance: float, allowed: int = 0) -> bool:
        got = self._mask(polys, clearance)
        if got is None:
            return False
        rs, cs, m = got
        vals = self.grid[rs, cs][m]
        return bool(np.all((vals == 0) | (vals == allowed)))

    def add(self, polys: list[np.ndarray], index: int) -> None:
        got = self._mask(polys, 0.0)
        if got is not None:
            rs, cs, m = got
            self.grid[rs, cs][m] = index + 1


# --- sampling ----------------------------------------------------------------------------
class LayoutError(RuntimeError):
    """The rules could not be met (after many tries) or contradict each other."""


@dataclass
class _Builder:
    camera: Camera
    rng: np.random.Generator
    region: tuple[float, float, float, float]
    objects: list[SceneObject] = field(default_factory=list)
    occ: _Occupancy = field(init=False)
    proj: _Projector = field(init=False)
    circles: list[tuple[float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.occ = _Occupancy(self.region)
        self.proj = _Projector(self.camera)

    def in_image(self, obj: SceneObject) -> bool:
        uv, d = self.proj(outline_points(obj))
        m = _IMAGE_MARGIN_PX
        return bool(
            np.all(d > 0)
            and uv[:, 0].min() >= m
            and uv[:, 1].min() >= m
            and uv[:, 0].max() <= self.camera.width - 1 - m
            and uv[:, 1].max() <= self.camera.height - 1 - m
        )

    def clearance(self) -> float:
        lo, hi = _CLEARANCE
        return float(lo + (hi - lo) * self.rng.random() ** 2)

    def try_add(self, obj: SceneObject, support: int | None = None,
                clearance: float | None = None) -> bool:
        if not self.in_image(obj):
            return False
        polys = footprint(obj)
        c = self.clearance() if clearance is None else clearance
        allowed = 0 if support is None else support + 1
        x, y = obj.position[0], obj.position[1]
        allp = np.concatenate(polys)
        r = float(np.max(np.hypot(allp[:, 0] - x, allp[:, 1] - y)))
        # rasterise only when a bounding circle comes close
        near = any(math.hypot(x - cx, y - cy) < r + cr + c + 0.01 for cx, cy, cr in self.circles)
        if near and not self.occ.free(polys, c, allowed):
            return False
        self.objects.append(obj)
        self.occ.add(polys, len(self.objects) - 1)
        self.circles.append((x, y, r))
        return True

    def uniform_xy(self, margin: float = 0.03) -> tuple[float, float]:
        x0, x1, y0, y1 = self.region
        return (
            float(self.rng.uniform(x0 + margin, x1 - margin)),
            float(self.rng.uniform(y0 + margin, y1 - margin)),
        )


def _new(cls: str, obj_id: str, rng: np.random.Generator, *, colour: str | None = None,
         referable: bool = True, jitter: bool = True) -> SceneObject:
    base = _SIZES.get(cls, _SIZES["_generic"])
    if jitter:
        s = float(rng.uniform(0.94, 1.06))
        size = (base[0] * s, base[1] * s, base[2] * float(rng.uniform(0.94, 1.06)))
        if cls == "block":
            side = float(rng.uniform(0.03, 0.045))
            size = (side, side, side)
    else:
        size = base
    size = (round(size[0], 4), round(size[1], 4), round(size[2], 4))
    if colour is None and cls in _COLOURS:
        palette = _COLOURS[cls]
        colour = palette[int(rng.integers(len(palette)))]
    return SceneObject(
        id=obj_id, cls=cls, box=(0.0, 0.0, 0.0, 0.0), centre=(0.0, 0.0),
        position=(0.0, 0.0, size[2]), size=size, yaw=0.0, colour=colour, referable=referable,
    )


def _pose(obj: SceneObject, x: float, y: float, base_z: float, yaw: float) -> None:
    obj.position = (round(x, 5), round(y, 5), round(base_z + obj.size[2], 5))
    obj.yaw = round(float(yaw) % (2 * math.pi), 5)


def _place_uniform(b: _Builder, obj: SceneObject, tries: int = 60,
                   ok: Callable[[SceneObject], bool] | None = None) -> bool:
    for _ in range(tries):
        x, y = b.uniform_xy()
        yaw = 0.0 if obj.cls in (BOTTLE, BOWL) else float(b.rng.uniform(0, 2 * math.pi))
        _pose(obj, x, y, 0.0, yaw)
        if ok is not None and not ok(obj):
            continue
        if b.try_add(obj):
            return True
    return False


def _place_near(b: _Builder, obj: SceneObject, anchor: SceneObject, tries: int = 25) -> bool:
    """Place ``obj`` on the table just beside ``anchor`` (a small gap: partial occlusion)."""
    ra = 0.5 * math.hypot(anchor.size[0], anchor.size[1])
    ro = 0.5 * min(obj.size[0], obj.size[1])
    for _ in range(tries):
        a = float(b.rng.uniform(0, 2 * math.pi))
        d = float(b.rng.uniform(0.6, 1.0)) * ra + ro + float(b.rng.uniform(0.0, 0.02))
        x = anchor.position[0] + d * math.cos(a)
        y = anchor.position[1] + d * math.sin(a)
        _pose(obj, x, y, 0.0, float(b.rng.uniform(0, 2 * math.pi)))
        if b.try_add(obj, clearance=_CLEARANCE[0]):
            return True
    return False


def _top_rect(support: SceneObject) -> np.ndarray:
    """Local-frame top rectangle half sizes of a flat support (book, box)."""
    return np.array([support.size[0] / 2, support.size[1] / 2])


def _place_on(b: _Builder, obj: SceneObject, support: SceneObject, s_index: int,
              tries: int = 40) -> bool:
    """Rest ``obj`` on top of ``support`` (a book, a box or a banana)."""
    zb = support.position[2]
    for _ in range(tries):
        if support.cls == "banana":
            _, centre = _banana_outline(support.size[0], 0.04 * support.size[0] / 0.18)
            n = len(centre)
            # away from the middle so that most of the fruit stays in view
            t = float(b.rng.choice([-1.0, 1.0]) * b.rng.uniform(0.45, 0.78))
            f = (t + 1) / 2 * (n - 1)
            i0 = min(int(f), n - 2)
            local = centre[i0] + (f - i0) * (centre[i0 + 1] - centre[i0])
            local = local + b.rng.normal(0.0, 0.002, 2)
            yaw = 0.0
        else:
            half = _top_rect(support)
            if obj.cls == BOTTLE:
                inset = np.minimum(half * 0.8, np.array([0.012, 0.012]))
                yaw = 0.0
                lim = np.maximum(half - inset, 1e-3)
            else:
                yaw = float(b.rng.uniform(0, 2 * math.pi))
                lim = half * 0.5
            local = b.rng.uniform(-lim, lim)
        w = _to_world(support, local[None, :])[0]
        _pose(obj, float(w[0]), float(w[1]), zb, yaw)
        if obj.cls != BOTTLE:
            # lying things must lie fully on the top
            pts = np.concatenate(footprint(obj))
            c, s = math.cos(-support.yaw), math.sin(-support.yaw)
            d = pts - np.array(support.position[:2])
            lx = c * d[:, 0] - s * d[:, 1]
            ly = s * d[:, 0] + c * d[:, 1]
            half = _top_rect(support)
            if np.any(np.abs(lx) > half[0] - 0.004) or np.any(np.abs(ly) > half[1] - 0.004):
                continue
        if b.try_add(obj, support=s_index, clearance=_CLEARANCE[0]):
            obj.on = support.id
            return True
    return False


def _bowl_spread_ok(b: _Builder, min_dy: float = 0.12) -> Callable[[SceneObject], bool]:
    """Bowls keep ``min_dy`` apart in y, so that left / middle / right stay unambiguous."""

    def ok(obj: SceneObject) -> bool:
        return all(abs(o.position[1] - obj.position[1]) >= min_dy
                   for o in b.objects if o.cls == BOWL)

    return ok


def _draw_count(rng: np.random.Generator, r: tuple[int, int]) -> int:
    return int(rng.integers(r[0], r[1] + 1))


def _row(b: _Builder, bottles: list[SceneObject], bowls: list[SceneObject]) -> bool:
    """Bottles in a line across the table, bowls along the far or the near edge."""
    x0, x1, _, _ = b.region
    rng = b.rng
    far_bowls = rng.random() < 0.6
    span = x1 - x0
    x_bottles = x0 + span * (rng.uniform(0.28, 0.42) if far_bowls else rng.uniform(0.56, 0.68))
    x_bowls = x0 + span * (rng.uniform(0.74, 0.8) if far_bowls else rng.uniform(0.2, 0.26))
    n = len(bottles)
    spacing = float(rng.uniform(0.085, 0.125))
    if n > 4:
        spacing = min(spacing, 0.105)
    tilt = float(rng.uniform(-0.12, 0.12))
    yc = float(rng.uniform(-0.04, 0.04))
    for i, bot in enumerate(bottles):
        s = (i - (n - 1) / 2) * spacing
        x = x_bottles + s * math.sin(tilt) + float(rng.normal(0, 0.003))
        y = yc - s * math.cos(tilt) + float(rng.normal(0, 0.003))  # bottle_0 on the left
        _pose(bot, x, y, 0.0, 0.0)
        if not b.try_add(bot, clearance=0.004):
            return False
    m = len(bowls)
    gap = float(rng.uniform(0.18, 0.25)) if m <= 2 else float(rng.uniform(0.17, 0.2))
    ycb = float(rng.uniform(-0.04, 0.04))
    for i, bowl in enumerate(bowls):
        s = (i - (m - 1) / 2) * gap
        _pose(bowl, x_bowls + float(rng.normal(0, 0.01)), ycb - s + float(rng.normal(0, 0.005)),
              0.0, 0.0)
        if not b.try_add(bowl):
            return False
    return True


def _contents(rng: np.random.Generator, contents: list[str], n: int, duplicate: bool
              ) -> list[str]:
    if not contents:
        raise LayoutError("no contents to draw from")
    if not duplicate:
        if len(contents) < n:
            raise LayoutError(f"{n} bottles need {n} distinct contents, got {len(contents)}")
        return [contents[i] for i in rng.permutation(len(contents))[:n]]
    if n < 2 or len(contents) == 1:
        return [contents[int(rng.integers(len(contents)))] for _ in range(n)]
    # some contents repeat: fewer distinct contents than bottles
    k = int(rng.integers(max(1, math.ceil(n / 3)), min(n - 1, len(contents)) + 1))
    chosen = [contents[i] for i in rng.permutation(len(contents))[:k]]
    out = chosen + [chosen[int(rng.integers(k))] for _ in range(n - k)]
    return [out[i] for i in rng.permutation(n)]


def _choose_landmarks(rng: np.random.Generator, classes: list[str], count: tuple[int, int],
                      need_support: bool) -> list[str]:
    pool = list(dict.fromkeys(classes))
    n = min(_draw_count(rng, count), len(pool))
    if need_support:
        supports = [c for c in pool if c in SUPPORT_CLASSES]
        if not supports:
            raise LayoutError(
                f"bottle_on_landmark needs one of {SUPPORT_CLASSES} among the landmarks {pool}"
            )
        n = max(n, 1)
        first = supports[int(rng.integers(len(supports)))]
        rest = [c for c in pool if c != first]
        picked = [first] + [rest[i] for i in rng.permutation(len(rest))[: n - 1]]
        return picked
    return [pool[i] for i in rng.permutation(len(pool))[:n]]


def _visibility_ok(layout: Layout, support_id: str | None) -> bool:
    for o in layout.objects:
        if o.cls == BOTTLE:
            need = _MIN_VISIBLE["bottle"]
        elif o.cls == BOWL:
            need = _MIN_VISIBLE["bowl"]
        elif not o.referable:
            need = _MIN_VISIBLE["clutter"]
        elif o.id == support_id:
            need = _MIN_VISIBLE["support"]
        else:
            need = _MIN_VISIBLE["landmark"]
        if o.visible_fraction < need:
            return False
    return True


def sample_layout(
    scene_type: SceneType,
    camera: Camera,
    contents: list[str],
    rng: np.random.Generator,
    fill_range: tuple[float, float] = (0.2, 0.8),
) -> Layout:
    """Draw one scene of ``scene_type`` on the table seen by ``camera``.

    Args:
        scene_type: its ``layout`` rules say how many bottles, bowls (distinct colours from
            ``bowl_colours``), landmarks (distinct classes from ``landmarks``) and clutter
            items appear, whether bottles stand in a row (bowls along the far or near edge) or
            are scattered, whether one bottle rests on a landmark (a book, a box or a banana,
            which stays at least 35 % visible) and whether contents may repeat.
        camera: the camera; every object is placed fully inside its image.
        contents: content names to draw the bottles' hidden contents from.
        rng: the only source of randomness (same state -> same layout).
        fill_range: bottles' fill fractions are uniform in this range.

    Returns:
        The :class:`Layout` (``seed`` left ``None`` for the caller to set): bottles
        ``bottle_0..`` (left to right in a row), bowls ``bowl_0..``, landmarks ``<cls>_0`` and
        clutter ``clutter_<k>`` (``referable=False``), with boxes, centres and visible
        fractions filled in. Bowls are at least 12 cm apart in y so that "left / middle /
        right bowl" is unambiguous.

    Raises:
        LayoutError: the rules cannot be met (too few contents, no landmark a bottle can rest
            on, or no arrangement found after many tries).
    """
    rules = scene_type.layout
    region = visible_table_region(camera)
    need_support = rules.bottle_on_landmark
    if need_support and rules.bottles[1] < 1:
        raise LayoutError("bottle_on_landmark needs at least one bottle")
    colours_pool = list(dict.fromkeys(rules.bowl_colours))
    for _attempt in range(80):
        n_bottles = _draw_count(rng, rules.bottles)
        if need_support:
            n_bottles = max(n_bottles, 1)
        n_bowls = min(_draw_count(rng, rules.bowls), len(colours_pool))
        bowl_colours = [colours_pool[i] for i in rng.permutation(len(colours_pool))[:n_bowls]]
        lm_classes = _choose_landmarks(rng, rules.landmarks, rules.landmark_count, need_support)
        n_clutter = _draw_count(rng, rules.clutter)
        b = _Builder(camera, rng, region)
        bottles = [_new(BOTTLE, f"bottle_{i}", rng, jitter=False) for i in range(n_bottles)]
        bowls = [_new(BOWL, f"bowl_{i}", rng, colour=c, jitter=False)
                 for i, c in enumerate(bowl_colours)]
        marks = [_new(c, f"{c}_0", rng) for c in lm_classes]
        clutter = [
            _new(CLUTTER_CLASSES[int(rng.integers(len(CLUTTER_CLASSES)))], f"clutter_{k}", rng,
                 referable=False)
            for k in range(n_clutter)
        ]
        ok = True
        support_id: str | None = None
        if rules.arrangement == "row":
            free_bottles = bottles[1:] if need_support else bottles
            ok = _row(b, free_bottles, bowls)
        else:
            for bowl in bowls:
                ok = ok and _place_uniform(b, bowl, ok=_bowl_spread_ok(b))
        for mark in marks:
            ok = ok and _place_uniform(b, mark)
        if ok and need_support:
            sup = marks[0]
            ok = _place_on(b, bottles[0], sup, b.objects.index(sup))
            support_id = sup.id
        if ok and rules.arrangement != "row":
            for bot in bottles[1:] if need_support else bottles:
                ok = ok and _place_uniform(b, bot)
        for item in clutter:
            if not ok:
                break
            flat_tops = [o for o in b.objects if o.cls in ("book", "box")]
            r = rng.random()
            if item.cls in _FLAT_CLUTTER and flat_tops and r < 0.3:
                sup = flat_tops[int(rng.integers(len(flat_tops)))]
                if _place_on(b, item, sup, b.objects.index(sup), tries=15):
                    continue
            if r < 0.65 and b.objects:
                anchors = [o for o in b.objects if o.cls in (BOWL, *SUPPORT_CLASSES, "cup")]
                if anchors and _place_near(b, item, anchors[int(rng.integers(len(anchors)))]):
                    continue
            ok = _place_uniform(b, item)
        if not ok:
            continue
        for bot, c in zip(bottles, _contents(rng, contents, n_bottles,
                                             rules.duplicate_contents), strict=True):
            bot.contents = c
            bot.fill = round(float(rng.uniform(fill_range[0], fill_range[1])), 4)
        layout = Layout(
            scene_type=scene_type.id,
            objects=[*bottles, *bowls, *marks, *clutter],
            image_size=(camera.width, camera.height),
        )
        update_boxes(layout, camera)
        if _visibility_ok(layout, support_id):
            return layout
    raise LayoutError(f"could not arrange scene type {scene_type.id} ({scene_type.name})")


# --- world updates -----------------------------------------------------------------------
_HOME = "_avg_home"


def _id_number(o: SceneObject) -> int:
    try:
        return int(o.id.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        return 0


def _insert_bottle(layout: Layout, bottle: SceneObject) -> None:
    if any(o is bottle for o in layout.objects):
        return
    idx = 0
    for i, o in enumerate(layout.objects):
        if o.cls == BOTTLE and _id_number(o) < _id_number(bottle):
            idx = i + 1
    if bottle.cls != BOTTLE:
        idx = len(layout.objects)
    layout.objects.insert(idx, bottle)


def remove_object(layout: Layout, obj_id: str, camera: Camera | None = None) -> SceneObject:
    """Take an object out of the scene (a bottle lifted into the hand) and return it.

    Its pose is remembered so that :func:`restore` can put it back. The other objects' boxes
    and visible fractions are updated (what it hid is now visible), with ``camera`` or else
    the camera this layout's boxes were last computed with (if any).
    """
    obj = layout.get(obj_id)
    layout.objects = [o for o in layout.objects if o is not obj]
    setattr(obj, _HOME, (obj.position, obj.yaw, obj.on, obj.in_bowl))
    cam = camera if camera is not None else getattr(layout, _CAMERA, None)
    if cam is not None:
        update_boxes(layout, cam)
    return obj


def place_in_bowl(layout: Layout, bottle: SceneObject, bowl_id: str, camera: Camera,
                  rng: np.random.Generator) -> None:
    """Stand ``bottle`` upright inside bowl ``bowl_id`` (on its floor), beside any bottles
    already there, put it (back) into ``layout`` and update every box.

    Several bottles share a bowl as well as they fit (centres up to 4 cm off the bowl's axis,
    at least 6.2 cm apart where possible); their lean on the bowl's wall is not modelled.
    """
    bowl = layout.get(bowl_id)
    if bowl.cls != BOWL:
        raise ValueError(f"{bowl_id} is a {bowl.cls}, not a bowl")
    others = [o for o in layout.objects
              if o.cls == BOTTLE and o.in_bowl == bowl_id and o is not bottle]
    r_bowl = 0.5 * bowl.size[0]
    reach = max(0.0, min(0.04, r_bowl - 0.03)) * r_bowl / BOWL_RADIUS
    rel = [(o.position[0] - bowl.position[0], o.position[1] - bowl.position[1]) for o in others]
    best, best_d = (0.0, 0.0), -1.0
    for k in range(48):
        a = float(rng.uniform(0, 2 * math.pi))
        # a lone bottle leans somewhere off the centre; the next ones go along the wall
        rr = reach * float(rng.uniform(0.6, 1.0) if not others else rng.uniform(0.85, 1.0))
        cand = (rr * math.cos(a), rr * math.sin(a))
        if not others:
            best = cand
            break
        d = min(math.hypot(cand[0] - x, cand[1] - y) for x, y in rel)
        if d > best_d:
            best, best_d = cand, d
        if d >= 0.062 and k >= 8:
            break
    floor = _base_z(bowl) + BOWL_FLOOR_Z
    bottle.position = (
        round(bowl.position[0] + best[0], 5),
        round(bowl.position[1] + best[1], 5),
        round(floor + bottle.size[2], 5),
    )
    bottle.on = None
    bottle.in_bowl = bowl_id
    _insert_bottle(layout, bottle)
    update_boxes(layout, camera)


def restore(layout: Layout, bottle: SceneObject, camera: Camera) -> None:
    """Put ``bottle`` back where :func:`remove_object` took it from and update every box."""
    home = getattr(bottle, _HOME, None)
    if home is not None:
        bottle.position, bottle.yaw, bottle.on, bottle.in_bowl = home
    layout.objects = [o for o in layout.objects if o is not bottle]
    _insert_bottle(layout, bottle)
    update_boxes(layout, camera)


def appearance_key(obj: SceneObject) -> int:
    """A stable 32-bit number per object (id, class, colour) for per-object looks that must
    not change between captures of the same scene (never depends on the contents)."""
    return zlib.crc32(f"{obj.id}|{obj.cls}|{obj.colour}".encode())
