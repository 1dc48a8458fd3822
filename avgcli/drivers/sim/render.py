"""Fast top-down RGB-D rendering of a simulated table scene.

:func:`render` paints the layers of :func:`avgcli.drivers.sim.scene.scene_layers` (painter's
algorithm by height, anti-aliased cv2 polygons) over a procedural table and returns what a
Kinect above the table would deliver: an RGB ``uint8 (H, W, 3)`` image and a ``float32 (H, W)``
depth image in metres along the optical axis (0 = no reading).

Realism, all knobs in :class:`RenderStyle`:

* table: wood (planks, grain), cloth (weave, mottling) or laminate (speckle), random colour,
  crop, orientation;
* light: global brightness, colour temperature, a linear gradient and a soft spotlight; soft
  shadows cast away from a random light direction (length grows with object height), contact
  shadows, a highlight on each bottle;
* sensor: slight blur, Gaussian RGB noise, optional JPEG artefacts; depth noise growing with
  distance (Kinect v1 model, ``sigma = a + b (z - 0.4)^2``), 1 mm quantisation, holes along
  depth edges (plus the projector's shadow on one side) and a few random drop-outs.

Bottles are identical and their contents and fill never reach the renderer: two layouts that
differ only in contents give the same images for the same ``rng`` state. The table and the
light come from ``layout.seed`` when it is set (``RenderStyle.consistent_scene``), so the
captures of one scene before and after the robot moves a bottle share them; the sensor noise
always comes from ``rng``. About 2-4 ms per 256 x 256 scene on one core.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace
from functools import lru_cache

import cv2
import numpy as np

from avgcli.camera import project, table_depth_image
from avgcli.drivers.sim.scene import (
    BOTTLE,
    Layer,
    appearance_key,
    draw_layer,
    scene_geometry,
    to_cv,
)
from avgcli.layout import Layout, SceneObject
from avgcli.manifest.schema import Camera

__all__ = ["TABLES", "RenderStyle", "colour_rgb", "render"]

TABLES = ("wood", "cloth", "laminate")


@dataclass(frozen=True)
class RenderStyle:
    """Rendering knobs. Ranges ``(low, high)`` are drawn uniformly per scene.

    Attributes:
        tables: table kinds to draw from (``"wood"``, ``"cloth"``, ``"laminate"``).
        texture: strength of the table texture (0 = flat colour).
        table_colour: fixed table RGB (0-255) instead of a random one per kind.
        brightness: global gain.
        colour_temperature: up to this relative red/blue shift (warm or cool light).
        gradient: up to this relative brightness change across the image.
        spotlight: up to this extra relative brightness at a soft spot.
        shadows: cast and contact shadows on the table.
        shadow_strength: darkening in the umbra (0-1).
        shadow_softness_px: Gaussian sigma of the penumbra, pixels.
        light_elevation_deg: elevation of the (directional) light; low = long shadows.
        colour_jitter: per-object relative colour variation of landmarks and clutter.
        blur_sigma: optical blur, pixels (0 = none).
        rgb_noise: Gaussian noise sigma, 8-bit levels.
        jpeg_probability: chance of JPEG artefacts per image.
        jpeg_quality: JPEG quality range when applied.
        depth_noise: ``(a, b)`` of ``sigma = a + b (z - 0.4)^2`` metres (Kinect v1).
        depth_quantum: depth step, metres (0 = continuous).
        depth_edge_threshold: a depth jump this large (metres, 3x3) is an edge.
        depth_edge_holes: chance that an edge pixel has no reading.
        depth_speckle: chance that any pixel has no reading.
        consistent_scene: draw the table and light from ``layout.seed`` when it is set.
    """

    tables: tuple[str, ...] = TABLES
    texture: float = 1.0
    table_colour: tuple[float, float, float] | None = None
    brightness: tuple[float, float] = (0.8, 1.12)
    colour_temperature: float = 0.07
    gradient: float = 0.2
    spotlight: float = 0.22
    shadows: bool = True
    shadow_strength: tuple[float, float] = (0.22, 0.45)
    shadow_softness_px: tuple[float, float] = (1.8, 4.0)
    light_elevation_deg: tuple[float, float] = (52.0, 80.0)
    colour_jitter: float = 0.06
    blur_sigma: tuple[float, float] = (0.0, 0.65)
    rgb_noise: tuple[float, float] = (1.0, 4.0)
    jpeg_probability: float = 0.25
    jpeg_quality: tuple[int, int] = (70, 95)
    depth_noise: tuple[float, float] = (0.0012, 0.0019)
    depth_quantum: float = 0.001
    depth_edge_threshold: float = 0.008
    depth_edge_holes: float = 0.45
    depth_speckle: float = 0.002
    consistent_scene: bool = True

    @classmethod
    def clean(cls) -> RenderStyle:
        """No texture, neutral light, no shadows, no noise: exact colours and depths."""
        return cls(
            tables=("laminate",), texture=0.0, table_colour=(200.0, 200.0, 196.0),
            brightness=(1.0, 1.0), colour_temperature=0.0, gradient=0.0, spotlight=0.0,
            shadows=False, colour_jitter=0.0, blur_sigma=(0.0, 0.0), rgb_noise=(0.0, 0.0),
            jpeg_probability=0.0, depth_noise=(0.0, 0.0), depth_quantum=0.0,
            depth_edge_holes=0.0, depth_speckle=0.0,
        )

    def with_(self, **changes: object) -> RenderStyle:
        """A copy with some knobs changed."""
        return replace(self, **changes)  # type: ignore[arg-type]


# --- colours -------------------------------------------------------------------------------
_NAMED: dict[str, tuple[int, int, int]] = {
    # bowl colours: saturated, unmistakable
    "red": (205, 32, 32),
    "green": (38, 160, 62),
    "blue": (34, 80, 205),
    "yellow": (242, 206, 30),
    "purple": (128, 55, 170),
    "orange": (246, 122, 22),
    # others
    "white": (236, 236, 232),
    "black": (38, 38, 42),
    "grey": (128, 130, 134),
    "silver": (182, 186, 192),
    "brown": (184, 138, 88),
    "beige": (212, 190, 148),
    "clear": (222, 224, 214),
    "navy": (30, 42, 100),
    "darkgreen": (30, 92, 50),
    "teal": (24, 128, 130),
    "maroon": (120, 28, 40),
    "pink": (236, 130, 170),
}


def colour_rgb(name: str | None, default: tuple[int, int, int] = (150, 150, 150)) -> np.ndarray:
    """RGB (0-255, float64 ``(3,)``) of a colour name; unknown names via matplotlib."""
    if name is None:
        return np.array(default, dtype=np.float64)
    key = name.lower().replace(" ", "")
    if key in _NAMED:
        return np.array(_NAMED[key], dtype=np.float64)
    try:
        from matplotlib.colors import to_rgb

        return np.array(to_rgb(key), dtype=np.float64) * 255.0
    except (ValueError, ImportError):
        return np.array(default, dtype=np.float64)


# --- table textures ------------------------------------------------------------------------
_TABLE_COLOURS: dict[str, list[tuple[int, int, int]]] = {
    "wood": [(196, 156, 112), (172, 126, 86), (208, 180, 140), (150, 108, 72), (184, 146, 106)],
    "cloth": [(118, 120, 124), (52, 64, 92), (62, 98, 76), (188, 178, 158), (76, 76, 80)],
    "laminate": [(226, 226, 220), (192, 194, 196), (214, 204, 184), (168, 170, 172)],
}
_TABLE_CONTRAST: dict[str, tuple[float, float, float]] = {
    "wood": (1.0, 1.15, 1.45),
    "cloth": (1.0, 1.0, 1.0),
    "laminate": (1.0, 1.0, 1.0),
}
_VARIANTS = 3


def _smooth_noise(rs: np.random.Generator, size: int, cells: tuple[int, int]) -> np.ndarray:
    small = rs.standard_normal(cells).astype(np.float32)
    return cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)


@lru_cache(maxsize=32)
def _pattern(kind: str, variant: int, size: int) -> np.ndarray:
    """A table brightness pattern ``(size, size)`` float32 around 1 (deterministic, cached)."""
    rs = np.random.default_rng(9173 + 101 * variant + 7 * TABLES.index(kind))
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    if kind == "wood":
        plank = float(rs.uniform(44, 70))
        idx = np.floor(xx / plank)
        tone = rs.uniform(-0.07, 0.07, int(size / plank) + 2).astype(np.float32)[idx.astype(int)]
        warp = _smooth_noise(rs, size, (6, 3)) * 4.0 + idx * 13.0
        period = float(rs.uniform(5.0, 9.0))
        grain = np.sin(2 * np.pi * (xx + warp + 0.02 * yy) / period)
        streak = cv2.resize(rs.standard_normal((size // 24, size)).astype(np.float32),
                            (size, size), interpolation=cv2.INTER_LINEAR)
        knots = _smooth_noise(rs, size, (12, 12))
        p = 1.0 + tone + 0.045 * grain + 0.05 * streak + 0.03 * knots
        seam = (xx % plank) < 1.0
        p[seam] *= 0.72
        fine = rs.standard_normal((size, size)).astype(np.float32)
        p += 0.015 * fine
    elif kind == "cloth":
        per = float(rs.uniform(2.6, 3.6))
        weave = np.sin(2 * np.pi * xx / per) * np.sin(2 * np.pi * yy / per)
        mottle = _smooth_noise(rs, size, (10, 10))
        noise = rs.standard_normal((size, size)).astype(np.float32)
        fine = np.asarray(cv2.GaussianBlur(noise, (0, 0), 0.7), dtype=np.float32)
        p = 1.0 + 0.05 * weave + 0.035 * mottle + 0.06 * fine
        if variant == 2:  # a woven check
            check = ((np.floor(xx / 40) + np.floor(yy / 40)) % 2).astype(np.float32)
            p += 0.05 * (check - 0.5)
    else:  # laminate
        mottle = _smooth_noise(rs, size, (5, 5))
        fine = rs.standard_normal((size, size)).astype(np.float32)
        speck = (rs.random((size, size)) < 0.004).astype(np.float32)
        speck = np.asarray(cv2.GaussianBlur(speck, (3, 3), 0.6), dtype=np.float32)
        p = 1.0 + 0.025 * mottle + 0.018 * fine - 0.3 * speck
    out = np.clip(p, 0.4, 1.4).astype(np.float32)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _pattern3(kind: str, variant: int, size: int, transposed: bool, texture: float
              ) -> np.ndarray:
    """``(size, size, 3)`` float32 relative table colour (1 = the base colour), cached."""
    p = _pattern(kind, variant, size)
    if transposed:
        p = p.T
    contrast = np.array(_TABLE_CONTRAST[kind], dtype=np.float32)
    out = np.ascontiguousarray(1.0 + (p[:, :, None] - 1.0) * np.float32(texture) * contrast,
                               dtype=np.float32)
    out.setflags(write=False)
    return out


def _table(kind: str, app: np.random.Generator, h: int, w: int, style: RenderStyle
           ) -> np.ndarray:
    """The table image ``(h, w, 3)`` float32, 0-255."""
    if style.table_colour is not None:
        base = np.array(style.table_colour, dtype=np.float32)
    else:
        cols = _TABLE_COLOURS[kind]
        base = np.array(cols[int(app.integers(len(cols)))], dtype=np.float32)
        base *= np.float32(app.uniform(0.93, 1.07))
    variant = int(app.integers(_VARIANTS))
    size = int(1.5 * max(h, w))
    oy, ox = int(app.integers(size - h + 1)), int(app.integers(size - w + 1))
    transpose, flip = bool(app.random() < 0.5), bool(app.random() < 0.5)
    out = np.empty((h, w, 3), np.float32)
    if style.texture <= 0:
        out[:] = base
        return out
    pat = _pattern3(kind, variant, size, transpose, float(style.texture))
    crop = pat[oy : oy + h, ox : ox + w].reshape(h, w * 3)  # rows are contiguous
    if flip:
        crop = crop[::-1]
    # one long inner loop (a trailing axis of 3 would make numpy crawl)
    np.multiply(crop, np.tile(base, w), out=out.reshape(h, w * 3))
    return out


# --- noise banks (deterministic white noise, sliced at a random offset per image) --------------
_BANK = 1 << 20


@lru_cache(maxsize=2)
def _normal_bank(n: int) -> np.ndarray:
    return np.random.default_rng(4242).standard_normal(n, dtype=np.float32)


@lru_cache(maxsize=2)
def _uniform_bank(n: int) -> np.ndarray:
    return np.random.default_rng(2424).random(n, dtype=np.float32)


def _normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    bank = _normal_bank(_BANK + n)
    k = int(rng.integers(_BANK))
    return bank[k : k + n].reshape(shape)


def _uniform(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    bank = _uniform_bank(_BANK + n)
    k = int(rng.integers(_BANK))
    return bank[k : k + n].reshape(shape)


# --- materials -------------------------------------------------------------------------------
# per (class, part, kind): (colour source, factor, alpha). Colour source: an RGB tuple or
# "obj" (the object's colour). None = depth only (not painted).
_Mat = tuple[tuple[float, float, float] | str, float, float] | None

_BOTTLE_BODY = (226.0, 230.0, 233.0)
_BOTTLE_CAP = (58.0, 70.0, 88.0)
_MATERIALS: dict[tuple[str, str, str], _Mat] = {
    ("bottle", "body", "side"): (_BOTTLE_BODY, 0.8, 0.82),
    ("bottle", "body", "top"): (_BOTTLE_BODY, 0.97, 1.0),
    ("bottle", "shoulder", "side"): ((246.0, 247.0, 248.0), 1.0, 1.0),
    ("bottle", "shoulder", "top"): ((246.0, 247.0, 248.0), 1.0, 1.0),
    ("bottle", "cap", "side"): (_BOTTLE_CAP, 0.7, 1.0),
    ("bottle", "cap", "top"): (_BOTTLE_CAP, 1.0, 1.0),
    ("bowl", "outer", "side"): ("obj", 0.55, 1.0),
    ("bowl", "floor", "top"): ("obj", 0.58, 1.0),
    ("bowl", "wall_lo", "top"): ("obj", 0.7, 1.0),
    ("bowl", "wall_hi", "top"): ("obj", 0.83, 1.0),
    ("bowl", "rim", "top"): ("obj", 1.0, 1.0),
    ("banana", "body", "side"): ((196.0, 156.0, 32.0), 1.0, 1.0),
    ("banana", "body", "top"): ("obj", 0.98, 1.0),
    ("banana", "ridge", "top"): ((250.0, 226.0, 110.0), 1.0, 0.55),
    ("banana", "tip", "top"): ((70.0, 52.0, 28.0), 1.0, 1.0),
    ("banana", "stem", "top"): ((120.0, 118.0, 48.0), 1.0, 1.0),
    ("book", "pages", "side"): ((236.0, 229.0, 208.0), 0.9, 1.0),
    ("book", "pages", "top"): ("obj", 1.0, 1.0),
    ("book", "spine", "top"): ("obj", 0.68, 1.0),
    ("book", "label", "top"): ("label", 1.0, 0.92),
    ("apple", "skin", "side"): ("obj", 0.45, 1.0),
    ("apple", "skin", "top"): ("sphere", 1.0, 1.0),
    ("apple", "skin_mid", "top"): None,
    ("apple", "skin_top", "top"): None,
    ("apple", "stem", "top"): ((92.0, 62.0, 30.0), 1.0, 1.0),
    ("cup", "outer", "side"): ("obj", 0.62, 1.0),
    ("cup", "handle", "side"): ("obj", 0.6, 1.0),
    ("cup", "handle", "top"): ("obj", 0.92, 1.0),
    ("cup", "floor", "top"): ((46.0, 30.0, 20.0), 1.0, 1.0),
    ("cup", "inside", "top"): ("obj", 0.42, 1.0),
    ("cup", "rim", "top"): ("obj", 1.0, 1.0),
    ("box", "carton", "side"): ("obj", 0.72, 1.0),
    ("box", "carton", "top"): ("obj", 1.0, 1.0),
    ("box", "seam", "top"): ("obj", 0.6, 1.0),
    ("box", "tape", "top"): ((222.0, 200.0, 150.0), 1.0, 0.6),
    ("pen", "body", "side"): ("obj", 0.6, 1.0),
    ("pen", "body", "top"): ("obj", 1.0, 1.0),
    ("pen", "tip", "top"): ((150.0, 150.0, 150.0), 1.0, 1.0),
    ("pen", "clip", "top"): ("obj", 0.55, 1.0),
    ("marker", "body", "side"): ((200.0, 200.0, 200.0), 1.0, 1.0),
    ("marker", "body", "top"): ((236.0, 236.0, 234.0), 1.0, 1.0),
    ("marker", "cap", "top"): ("obj", 1.0, 1.0),
    ("marker", "band", "top"): ("obj", 0.9, 1.0),
    ("block", "cube", "side"): ("obj", 0.62, 1.0),
    ("block", "cube", "top"): ("obj", 1.0, 1.0),
    ("tape", "roll", "side"): ("obj", 0.72, 1.0),
    ("tape", "roll", "inner"): ((150.0, 112.0, 70.0), 1.0, 1.0),
    ("tape", "roll", "top"): ("obj", 1.0, 0.85),
    ("tape", "core", "top"): ((178.0, 136.0, 86.0), 1.0, 1.0),
    ("sponge", "foam", "side"): ("obj", 0.78, 1.0),
    ("sponge", "foam", "top"): ("obj", 1.0, 1.0),
    ("sponge", "scrub", "side"): ((36.0, 112.0, 56.0), 0.8, 1.0),
    ("sponge", "scrub", "top"): ((40.0, 128.0, 62.0), 1.0, 1.0),
}
_DEFAULT_COLOUR = {"apple": (185, 28, 32), "banana": (236, 200, 52), "box": (184, 138, 88)}


def _unit(key: int, salt: int) -> float:
    """A stable pseudo-random number in [0, 1) from two integers (cheap, no Generator)."""
    return zlib.crc32(f"{key}:{salt}".encode()) / 2**32


_Colour = tuple[float, float, float]


def _object_colour(obj: SceneObject, app_seed: int, jitter: float) -> _Colour:
    """The object's base RGB (0-255): its colour name, varied a little per object and scene
    (never per contents: bottles are all the same)."""
    if obj.cls == "banana":
        base = _DEFAULT_COLOUR["banana"]
    elif obj.cls == "apple":
        base = (124, 184, 58) if obj.colour == "green" else _DEFAULT_COLOUR["apple"]
    else:
        c = colour_rgb(obj.colour, _DEFAULT_COLOUR.get(obj.cls, (150, 150, 150)))
        base = (int(c[0]), int(c[1]), int(c[2]))
    out = [float(base[0]), float(base[1]), float(base[2])]
    if jitter > 0 and obj.cls != BOTTLE:
        key = appearance_key(obj) ^ (app_seed & 0xFFFFFFFF)
        if obj.cls == "bowl":  # brightness only: the colour name must stay obvious
            g = 1 + jitter / 3 * (2 * _unit(key, 0) - 1)
            out = [v * g for v in out]
        else:
            out = [v * (1 + jitter * (2 * _unit(key, i) - 1)) for i, v in enumerate(out)]
    return (min(out[0], 255.0), min(out[1], 255.0), min(out[2], 255.0))


def _material(obj: SceneObject, layer: Layer, colour: _Colour
              ) -> tuple[_Colour, float, str] | None:
    """Paint colour (RGB 0-255), alpha and style (``"flat"`` / ``"sphere"``) of a layer."""
    m = _MATERIALS.get((obj.cls, layer.part, layer.kind), _MISSING)
    if m is None:
        return None
    if m is _MISSING:
        src, factor, alpha = "obj", (0.62 if layer.kind != "top" else 1.0), 1.0
    else:
        src, factor, alpha = m  # type: ignore[misc,assignment]
    if src == "obj":
        c = colour
    elif src == "sphere":
        return colour, alpha, "sphere"
    elif src == "label":
        lum = 0.3 * colour[0] + 0.59 * colour[1] + 0.11 * colour[2]
        return ((60.0, 60.0, 64.0) if lum > 150 else (228.0, 222.0, 206.0)), alpha, "flat"
    else:
        c = src  # type: ignore[assignment]
    return (min(c[0] * factor, 255.0), min(c[1] * factor, 255.0),
            min(c[2] * factor, 255.0)), alpha, "flat"


_MISSING: _Mat = ((0.0, 0.0, 0.0), 0.0, 0.0)


# --- painting ------------------------------------------------------------------------------
def _roi(layer: Layer, h: int, w: int) -> tuple[int, int, int, int] | None:
    bx0, by0, bx1, by1 = layer.bbox
    x0 = max(math.floor(bx0) - 1, 0)
    y0 = max(math.floor(by0) - 1, 0)
    x1 = min(math.ceil(bx1) + 2, w)
    y1 = min(math.ceil(by1) + 2, h)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _layer_mask(layer: Layer, roi: tuple[int, int, int, int]) -> np.ndarray:
    """Anti-aliased coverage of the layer inside ``roi``: float32 (h, w) in [0, 1]."""
    x0, y0, x1, y1 = roi
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    draw_layer(m, layer, 255, cv2.LINE_AA, offset=(x0, y0))
    return m.astype(np.float32) * np.float32(1 / 255)


def _blend(img: np.ndarray, layer: Layer, colour: _Colour, alpha: float) -> None:
    """Paint a translucent layer: ``alpha`` of its colour over what is below."""
    h, w = img.shape[:2]
    roi = _roi(layer, h, w)
    if roi is None:
        return
    x0, y0, x1, y1 = roi
    sub = img[y0:y1, x0:x1]
    over = sub.copy()
    draw_layer(over, layer, colour, cv2.LINE_AA, offset=(x0, y0))
    cv2.addWeighted(over, alpha, sub, 1.0 - alpha, 0.0, dst=sub)


def _sphere(img: np.ndarray, layer: Layer, colour: tuple[float, float, float],
            light_uv: np.ndarray) -> None:
    """A shaded dome: Lambert-like fall-off to the rim and a specular spot toward the light."""
    h, w = img.shape[:2]
    roi = _roi(layer, h, w)
    if roi is None:
        return
    x0, y0, x1, y1 = roi
    a = _layer_mask(layer, roi)
    cu, cv_ = layer.centre
    r = max(layer.radius, 1.0)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    du, dv = (xx - cu) / r, (yy - cv_) / r
    d2 = np.clip(du * du + dv * dv, 0.0, 1.0)
    lu, lv = float(light_uv[0]), float(light_uv[1])
    lam = 0.55 + 0.45 * np.sqrt(1.0 - d2) + 0.18 * (du * lu + dv * lv)
    hu, hv = du - 0.38 * lu, dv - 0.38 * lv
    spec = np.exp(-(hu * hu + hv * hv) / (2 * 0.16**2))
    col = np.array(colour, dtype=np.float32)
    shade = col * lam[:, :, None] + 150.0 * spec[:, :, None] * 0.7
    sub = img[y0:y1, x0:x1].astype(np.float32)
    sub += (np.clip(shade, 0, 255) - sub) * a[:, :, None]
    img[y0:y1, x0:x1] = sub.astype(np.uint8)


def _bottle_details(img: np.ndarray, layer: Layer, light_uv: np.ndarray, part: str) -> None:
    """Rim line on the body, a glossy ring on the shoulder, a highlight on the cap."""
    cu, cv_ = layer.centre
    r = layer.radius
    if part == "body":
        cv2.polylines(img, [layer.polys[0]], True, (168, 172, 178), 1, cv2.LINE_AA, 3)
    elif part == "cap":
        # cap edge and a soft highlight toward the light
        cv2.polylines(img, [layer.polys[0]], True, (36, 44, 56), 1, cv2.LINE_AA, 3)
        hu = cu + 0.42 * r * float(light_uv[0])
        hv = cv_ + 0.42 * r * float(light_uv[1])
        centre = (round(hu * 8), round(hv * 8))
        axes = (max(round(0.3 * r * 8), 4), max(round(0.18 * r * 8), 3))
        ang = math.degrees(math.atan2(float(light_uv[1]), float(light_uv[0]))) + 90
        roi = _roi(layer, img.shape[0], img.shape[1])
        if roi is None:
            return
        x0, y0, x1, y1 = roi
        sub = img[y0:y1, x0:x1]
        over = sub.copy()
        c = (centre[0] - x0 * 8, centre[1] - y0 * 8)
        cv2.ellipse(over, c, axes, ang, 0, 360, (150, 165, 185), -1, cv2.LINE_AA, 3)
        cv2.addWeighted(over, 0.55, sub, 0.45, 0.0, dst=sub)


# --- shadows and light ------------------------------------------------------------------------
def _shadow_map(pts: list[np.ndarray], camera: Camera, light_xy: np.ndarray, softness: float
                ) -> np.ndarray:
    """Soft shadow coverage on the table: ``(H, W)`` float32 in [0, 1].

    ``pts``: per object, the robot-frame points of its solid outlines ``(N, 3)``.
    """
    h, w = camera.height, camera.width
    # shadows are soft: draw and blur at half resolution, then upsample
    hs, ws = (h + 1) // 2, (w + 1) // 2
    m = np.zeros((hs, ws), np.float32)
    if not pts:
        return np.zeros((h, w), np.float32)
    allp = np.concatenate(pts)
    n_all = len(allp)
    both = np.zeros((2 * n_all, 3))
    both[:n_all, :2] = allp[:, :2] + light_xy[None, :] * allp[:, 2:3]  # cast onto the table
    both[n_all:, :2] = allp[:, :2]  # the footprint: contact shadow
    uv, _ = project(camera, both)
    fixed = to_cv(0.5 * uv - 0.25)  # half-resolution pixel centres
    pos = 0
    for p in pts:
        n = len(p)
        q = np.concatenate([fixed[pos : pos + n], fixed[n_all + pos : n_all + pos + n]])
        cv2.fillConvexPoly(m, cv2.convexHull(q), 1.0, cv2.LINE_8, 3)
        pos += n
    blurred = cv2.GaussianBlur(m, (0, 0), max(0.5 * softness, 0.5))
    return np.asarray(cv2.resize(blurred, (w, h), interpolation=cv2.INTER_LINEAR))


def _light_gain(app: np.random.Generator, h: int, w: int, style: RenderStyle) -> np.ndarray:
    """Per-pixel gain ``(H, W, 3)`` float32: brightness x gradient x spotlight x colour."""
    b = float(app.uniform(*style.brightness))
    t = float(app.uniform(-style.colour_temperature, style.colour_temperature))
    ct = np.array([1 + t, 1 + 0.2 * t, 1 - t], dtype=np.float32) * np.float32(b)
    ga = float(app.uniform(0, 2 * np.pi))
    g = float(app.uniform(0, style.gradient))
    s = float(app.uniform(0, style.spotlight))
    su, sv = float(app.uniform(0.15, 0.85)) * w, float(app.uniform(0.15, 0.85)) * h
    sig = float(app.uniform(0.25, 0.5)) * max(w, h)
    uu, vv = np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)
    gu = np.exp(-((uu - su) ** 2) / (2 * sig * sig))
    gv = np.exp(-((vv - sv) ** 2) / (2 * sig * sig))
    # (1 + linear ramp) * (1 - s/2 + s * spot): rank-2, built from 1-D pieces
    ru = 1.0 + (uu / w - 0.5) * np.float32(g * math.cos(ga))
    rv = (vv / h - 0.5) * np.float32(g * math.sin(ga))
    gain = np.add.outer(rv, ru)
    gain *= np.float32(s) * np.outer(gv, gu) + np.float32(1.0 - 0.5 * s)
    return cv2.merge([gain * ct[0], gain * ct[1], gain * ct[2]])


def _light_gain_fast(app: np.random.Generator, h: int, w: int, style: RenderStyle
                     ) -> np.ndarray:
    """:func:`_light_gain` computed on a coarse grid and upsampled (it is smooth)."""
    hs, ws = max(h // 8, 2), max(w // 8, 2)
    g = _light_gain(app, hs, ws, style)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_LINEAR)


# --- depth sensor -------------------------------------------------------------------------------
def _depth_sensor(depth: np.ndarray, ids: np.ndarray, camera: Camera,
                  rng: np.random.Generator, style: RenderStyle) -> np.ndarray:
    """Kinect-like read-out of an ideal depth image ``(H, W)`` float32 (modified in place).

    ``ids`` ``(H, W)`` uint8: which object each pixel shows (0 = table); holes open where
    the depth jumps between different objects (or an object and the table).
    """
    edge = None
    if style.depth_edge_holes > 0:
        # holes follow the true geometry's depth jumps (mixed pixels, occluded IR pattern)
        grad = cv2.morphologyEx(depth, cv2.MORPH_GRADIENT, _KERNEL3)
        idj = cv2.morphologyEx(ids, cv2.MORPH_GRADIENT, _KERNEL3)
        edge = (grad > style.depth_edge_threshold) & (idj > 0)
        # the IR projector sits beside the camera: its shadow widens edges on one side
        edge[:, 2:] |= edge[:, :-2].copy()
    a, b = style.depth_noise
    if a > 0 or b > 0:
        sigma = depth - np.float32(0.4)
        sigma *= sigma
        sigma *= np.float32(b)
        sigma += np.float32(a)
        sigma *= _normal(rng, depth.shape)
        depth += sigma
    if style.depth_quantum > 0:
        np.rint(depth * np.float32(1.0 / style.depth_quantum), out=depth)
        depth *= np.float32(style.depth_quantum)
    lo, hi = camera.depth_range
    holes = (depth < lo) | (depth > hi)
    if style.depth_edge_holes > 0 or style.depth_speckle > 0:
        u = _uniform(rng, depth.shape)
        if edge is not None:
            holes |= edge & (u < style.depth_edge_holes)
        if style.depth_speckle > 0:
            holes |= u > 1.0 - style.depth_speckle
    depth[holes] = 0.0
    return depth


_KERNEL3 = np.ones((3, 3), np.uint8)


# --- the renderer -----------------------------------------------------------------------------
def render(
    layout: Layout,
    camera: Camera,
    rng: np.random.Generator,
    *,
    style: RenderStyle | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render the scene as the top-down RGB-D camera sees it.

    Args:
        layout: the scene (poses, sizes, colours; contents and fill are never looked at).
        camera: intrinsics, pose and depth range.
        rng: source of the sensor noise (and of the table and light when ``layout.seed`` is
            ``None`` or ``style.consistent_scene`` is off).
        style: the knobs; default :class:`RenderStyle()`, ``RenderStyle.clean()`` for exact
            colours and depths.

    Returns:
        ``rgb``: ``(H, W, 3)`` uint8; ``depth``: ``(H, W)`` float32 metres along the optical
        axis, 0 where the sensor has no reading.
    """
    st = style or RenderStyle()
    h, w = camera.height, camera.width
    if st.consistent_scene and layout.seed is not None:
        app_seed = int(layout.seed)
        app = np.random.default_rng([app_seed, 0x5CE7E])
    else:
        app_seed = int(rng.integers(1 << 31))
        app = np.random.default_rng([app_seed, 0x5CE7E])

    # table, light direction, shadows
    kind = st.tables[int(app.integers(len(st.tables)))]
    table = _table(kind, app, h, w, st)
    az = float(app.uniform(0, 2 * np.pi))
    el = math.radians(float(app.uniform(*st.light_elevation_deg)))
    light_xy = -np.array([math.cos(az), math.sin(az)]) / math.tan(el)  # shadow shift per metre
    gain = _light_gain_fast(app, h, w, st)
    shadow_strength = float(app.uniform(*st.shadow_strength))
    softness = float(app.uniform(*st.shadow_softness_px))
    # direction of the light in the image (for highlights): opposite to the shadows
    c0 = np.array([[0.6, 0.0, 0.0], [0.6 - light_xy[0], -light_xy[1], 0.0]])
    luv, _ = project(camera, c0)
    dl = luv[1] - luv[0]
    light_uv = dl / max(float(np.linalg.norm(dl)), 1e-9)
    layers, solids = scene_geometry(layout, camera)
    if st.shadows and layout.objects:
        sm = _shadow_map(solids, camera, light_xy, softness)
        shade = 1.0 - np.float32(shadow_strength) * sm
        table *= cv2.merge([shade, shade, shade])
    rgb = cv2.convertScaleAbs(table)

    colours = [_object_colour(o, app_seed, st.colour_jitter) for o in layout.objects]
    # one buffer of layer numbers gives the ideal depth and the object ids
    lbuf = np.zeros((h, w), np.uint16)
    for j, layer in enumerate(layers):
        obj = layout.objects[layer.index]
        draw_layer(lbuf, layer, j + 1)
        mat = _material(obj, layer, colours[layer.index])
        if mat is None:
            continue
        colour, alpha, mstyle = mat
        if mstyle == "sphere":
            _sphere(rgb, layer, colour, light_uv)
        elif alpha < 1.0:
            _blend(rgb, layer, colour, alpha)
        else:
            draw_layer(rgb, layer, colour, cv2.LINE_AA)
        if obj.cls == BOTTLE and layer.kind == "top" and layer.part in ("body", "cap"):
            _bottle_details(rgb, layer, light_uv, layer.part)

    depth_lut = np.array([0.0, *(la.depth for la in layers)], dtype=np.float32)
    id_lut = np.array([0, *(la.index % 255 + 1 for la in layers)], dtype=np.uint8)
    depth = np.take(depth_lut, lbuf)
    table_px = lbuf == 0
    depth[table_px] = table_depth_image(camera)[table_px]
    ids = np.take(id_lut, lbuf)

    # light, optics, sensor
    img: np.ndarray = rgb.astype(np.float32)
    img *= gain
    bs = float(rng.uniform(*st.blur_sigma))
    if bs > 0.05:
        k = 3 if bs < 0.8 else 2 * math.ceil(3 * bs) + 1
        img = cv2.GaussianBlur(img, (k, k), bs)
    ns = float(rng.uniform(*st.rgb_noise))
    if ns > 0:
        img = cv2.scaleAdd(_normal(rng, img.shape), ns, img)
    out = cv2.convertScaleAbs(cv2.max(img, 0.0))
    if st.jpeg_probability > 0 and rng.random() < st.jpeg_probability:
        q = int(rng.integers(st.jpeg_quality[0], st.jpeg_quality[1] + 1))
        bgr = cv2.cvtColor(out, cv2.COLOR_RGB2BGR)
        ok, enc = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            dec = cv2.imdecode(enc, cv2.IMREAD_COLOR)
            if dec is not None:
                out = cv2.cvtColor(dec, cv2.COLOR_BGR2RGB)
    return out, _depth_sensor(depth, ids, camera, rng, st)
