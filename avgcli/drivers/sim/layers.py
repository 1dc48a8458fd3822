"""Projecting objects into the camera image as painter's-algorithm layers, and the boxes.

:func:`scene_layers` sorts the projected parts by height (side walls at their base height,
tops at their top height); the renderer (:mod:`avgcli.drivers.sim.render`) and
:func:`update_boxes` (boxes and visible fractions from an object-id buffer) draw the same
layers, so boxes always match the rendered pixels. Coordinates: pixels, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import cv2
import numpy as np

from avgcli.drivers.sim.shapes import Projector, base_z, shape_of, world_points
from avgcli.layout import Layout, SceneObject
from avgcli.manifest.schema import Camera

# --- projection into layers ------------------------------------------------------------
FIXED_POINT_SHIFT = 3
FIXED_POINT_SCALE = float(1 << FIXED_POINT_SHIFT)


def to_cv(poly: np.ndarray) -> np.ndarray:
    """Pixel polygon ``(K, 2)`` float -> int32 fixed point for cv2 drawing with ``shift=3``."""
    return np.round(poly * FIXED_POINT_SCALE).astype(np.int32)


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
        lo, hi = pts.min(axis=0) / FIXED_POINT_SCALE, pts.max(axis=0) / FIXED_POINT_SCALE
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _quads(bot: np.ndarray, top: np.ndarray) -> list[np.ndarray]:
    nb, nt = np.roll(bot, -1, axis=0), np.roll(top, -1, axis=0)
    q = np.stack([bot, nb, nt, top], axis=1)
    return list(q)


def _object_layers(obj: SceneObject, index: int, proj: Projector,
                   projected: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                   ) -> list[Layer]:
    """Layers of one object; ``projected`` = its points' ``(uv, depth, fixed-point uv)``."""
    shape = shape_of(obj)
    if projected is None:
        uv, depth = proj(world_points(obj, shape))
        fixed = np.round(uv * FIXED_POINT_SCALE).astype(np.int32)
    else:
        uv, depth, fixed = projected
    n, n_parts = shape.n_outline, len(shape.parts)
    zb = base_z(obj)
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
    return _object_layers(obj, index, Projector(camera))


def scene_geometry(layout: Layout, camera: Camera
                   ) -> tuple[list[Layer], list[np.ndarray]]:
    """Sorted layers of the whole scene and, per object, the robot-frame points of its solid
    outlines ``(N, 3)`` (for shadows)."""
    proj = Projector(camera)
    layers: list[Layer] = []
    solids: list[np.ndarray] = []
    if not layout.objects:
        return layers, solids
    shapes = [shape_of(o) for o in layout.objects]
    worlds = [world_points(o, sh) for o, sh in zip(layout.objects, shapes, strict=True)]
    uv, depth = proj(np.concatenate(worlds))  # one projection for the whole scene
    fixed = np.round(uv * FIXED_POINT_SCALE).astype(np.int32)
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
        o = np.array(offset, dtype=np.int32) * int(FIXED_POINT_SCALE)
        polys = tuple(p - o for p in polys)
    if layer.kind == "top":
        cv2.fillPoly(img, list(polys), value, line_type, FIXED_POINT_SHIFT)
    elif layer.convex:
        cv2.fillConvexPoly(img, polys[0], value, line_type, FIXED_POINT_SHIFT)
    else:
        for p in polys:
            cv2.fillPoly(img, [p], value, line_type, FIXED_POINT_SHIFT)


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
    proj = Projector(camera)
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
    setattr(layout, CAMERA_ATTR, camera)  # remove_object() without a camera reuses it


CAMERA_ATTR = "_avg_camera"

