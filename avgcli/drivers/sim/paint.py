"""Painting objects: materials and colours, shading, bottle details, shadows and light.

Each layer of :func:`avgcli.drivers.sim.layers.scene_layers` is blended into the image with
its object's material; soft shadows fall away from the light, and the light's gain field
(brightness, colour temperature, gradient, spotlight) multiplies the whole image.
"""

from __future__ import annotations

import math
import zlib

import cv2
import numpy as np

from avgcli.camera import project
from avgcli.drivers.sim.layers import Layer, draw_layer, to_cv
from avgcli.drivers.sim.style import RenderStyle, colour_rgb
from avgcli.layout import BOTTLE, SceneObject
from avgcli.manifest.schema import Camera


def appearance_key(obj: SceneObject) -> int:
    """A stable 32-bit number per object (id, class, colour) for per-object looks that must
    not change between captures of the same scene (never depends on the contents)."""
    return zlib.crc32(f"{obj.id}|{obj.cls}|{obj.colour}".encode())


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


def object_colour(obj: SceneObject, app_seed: int, jitter: float) -> _Colour:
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


def material(obj: SceneObject, layer: Layer, colour: _Colour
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


def blend(img: np.ndarray, layer: Layer, colour: _Colour, alpha: float) -> None:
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


def sphere(img: np.ndarray, layer: Layer, colour: tuple[float, float, float],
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


def bottle_details(img: np.ndarray, layer: Layer, light_uv: np.ndarray, part: str) -> None:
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
def shadow_map(pts: list[np.ndarray], camera: Camera, light_xy: np.ndarray, softness: float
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


def light_gain_fast(app: np.random.Generator, h: int, w: int, style: RenderStyle
                     ) -> np.ndarray:
    """:func:`_light_gain` computed on a coarse grid and upsampled (it is smooth)."""
    hs, ws = max(h // 8, 2), max(w // 8, 2)
    g = _light_gain(app, hs, ws, style)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_LINEAR)


