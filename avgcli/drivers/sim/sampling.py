"""Sampling a table layout that follows a scene type's rules (counts, relations, visibility).

:func:`sample_layout` places bottles, bowls, landmarks and clutter on a top-down occupancy
grid of the visible table region, retrying until the
:class:`~avgcli.manifest.schema.LayoutRules` and the visibility thresholds hold.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from avgcli.camera import visible_table_region
from avgcli.drivers.sim.layers import FIXED_POINT_SCALE, FIXED_POINT_SHIFT, update_boxes
from avgcli.drivers.sim.shapes import (
    CLUTTER_CLASSES,
    SIZES,
    SUPPORT_CLASSES,
    Projector,
    banana_outline,
    footprint,
    outline_points,
    to_world,
)
from avgcli.layout import BOTTLE, BOWL, Layout, SceneObject
from avgcli.manifest.schema import Camera, SceneType

_FLAT_CLUTTER = ("pen", "marker", "block")  # may lie on a book or a box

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
#: Colours of the bottle look-alikes (``sample_layout(distractors=...)``), by kind.
DISTRACTOR_COLOURS: dict[str, tuple[str, ...]] = {
    "can": ("silver", "red", "white"),
    "jar": ("white", "clear", "brown", "beige"),
}
_CLEARANCE = (0.006, 0.03)  # gap between neighbours on the table, metres (min, typical max)
_GRID_RES = 0.0025  # occupancy grid cell, metres
_IMAGE_MARGIN_PX = 2.0
_MIN_VISIBLE = {"bottle": 0.85, "bowl": 0.75, "landmark": 0.6, "support": 0.35, "clutter": 0.2}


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
        return np.round(q * FIXED_POINT_SCALE).astype(np.int32)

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
        off = np.array([c0, r0]) * int(FIXED_POINT_SCALE)
        thick = round(2 * clearance / _GRID_RES)
        for p in polys:
            cp = self._cells(p) - off
            cv2.fillPoly(m, [cp], 1, cv2.LINE_8, FIXED_POINT_SHIFT)
            if thick > 0:
                cv2.polylines(m, [cp], True, 1, thick, cv2.LINE_8, FIXED_POINT_SHIFT)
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
    proj: Projector = field(init=False)
    circles: list[tuple[float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.occ = _Occupancy(self.region)
        self.proj = Projector(self.camera)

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
    base = SIZES.get(cls, SIZES["_generic"])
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
            _, centre = banana_outline(support.size[0], 0.04 * support.size[0] / 0.18)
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
        w = to_world(support, local[None, :])[0]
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


def _visibility_ok(
    layout: Layout, support_id: str | None, min_bottle: float | None = None
) -> bool:
    for o in layout.objects:
        if o.cls == BOTTLE:
            need = _MIN_VISIBLE["bottle"] if min_bottle is None else min_bottle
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
    *,
    distractors: int = 0,
    min_bottle_visible: float | None = None,
    distractor_kind: str = "can",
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
        distractors: bottle look-alikes (``distractor_<k>``, not referable) placed just
            beside random bottles; 0 draws nothing, so the default scenes stay as they were.
        distractor_kind: ``"can"`` (drinks cans, the shifted test style) or ``"jar"``
            (lidded jars, the randomised training style).
        min_bottle_visible: the least visible fraction a bottle may keep (default 0.85);
            lower lets neighbours hide more of it.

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
        cans = []
        for k in range(distractors if ok else 0):
            colours = DISTRACTOR_COLOURS[distractor_kind]
            can = _new(distractor_kind, f"distractor_{k}", rng, referable=False,
                       colour=colours[int(rng.integers(len(colours)))])
            near = bottles[int(rng.integers(len(bottles)))] if bottles else None
            placed = near is not None and near in b.objects and _place_near(b, can, near)
            if placed or _place_uniform(b, can):
                cans.append(can)
        if not ok:
            continue
        for bot, c in zip(bottles, _contents(rng, contents, n_bottles,
                                             rules.duplicate_contents), strict=True):
            bot.contents = c
            bot.fill = round(float(rng.uniform(fill_range[0], fill_range[1])), 4)
        layout = Layout(
            scene_type=scene_type.id,
            objects=[*bottles, *bowls, *marks, *clutter, *cans],
            image_size=(camera.width, camera.height),
        )
        update_boxes(layout, camera)
        if _visibility_ok(layout, support_id, min_bottle_visible):
            return layout
    raise LayoutError(f"could not arrange scene type {scene_type.id} ({scene_type.name})")


