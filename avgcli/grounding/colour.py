"""Which colour word fits a detected object: hue of its saturated pixels, nearest named hue.

Used before the arm moves to answer "put it in the purple bowl" on a table without a purple
bowl ("I see no purple bowl"). The grounding network picks *a* bowl for any colour word; this
check asks whether any detected bowl looks like the word at all. It is liberal (it refuses only
when no bowl is near the named hue), so that a valid instruction is not refused for a shadow.
"""

from __future__ import annotations

import colorsys

import numpy as np

#: sRGB (0-255) of the chromatic colour words a bowl may be named by. Achromatic words
#: (white, black, grey) have no hue: a bowl named so is never refused by this check.
REFERENCE_RGB: dict[str, tuple[int, int, int]] = {
    "red": (205, 32, 32),
    "orange": (246, 122, 22),
    "yellow": (242, 206, 30),
    "green": (38, 160, 62),
    "teal": (24, 128, 130),
    "blue": (34, 80, 205),
    "purple": (128, 55, 170),
    "pink": (236, 130, 170),
    "brown": (150, 90, 40),
}
MIN_SATURATION = 0.3  # HSV saturation of a pixel that counts as coloured
MIN_VALUE = 0.15  # HSV value (brightness) of a pixel that counts
MIN_COLOURED = 0.1  # of the box's central pixels; fewer: the object has no clear hue
MARGIN_DEG = 12.0  # a word fits when its hue is this close to the best word's


def reference_hue(name: str) -> float | None:
    """Hue in degrees [0, 360) of colour word ``name``, or ``None`` (unknown or achromatic)."""
    rgb = REFERENCE_RGB.get(name)
    if rgb is None:
        return None
    h, _, _ = colorsys.rgb_to_hsv(*(v / 255.0 for v in rgb))
    return 360.0 * h


def _hue_gap(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def chromatic_hues(rgb: np.ndarray) -> np.ndarray:
    """HSV hue in [0, 1) of ``(N, 3)`` float RGB pixels in [0, 1], each with max > min: the
    formula of :func:`colorsys.rgb_to_hsv`, the same operations in the same order, over the
    whole array (a per-pixel Python loop made a bowl check milliseconds long)."""
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    maxc, minc = rgb.max(axis=1), rgb.min(axis=1)
    rangec = maxc - minc
    rc, gc, bc = (maxc - r) / rangec, (maxc - g) / rangec, (maxc - b) / rangec
    h = np.where(r == maxc, bc - gc, np.where(g == maxc, 2.0 + rc - bc, 4.0 + gc - rc))
    return np.mod(h / 6.0, 1.0)


def box_hue(rgb: np.ndarray, box: tuple[float, float, float, float]) -> float | None:
    """Circular mean hue (degrees) of the coloured pixels in the central 60 % of ``box``.

    ``rgb`` (H, W, 3) uint8, ``box`` (x0, y0, x1, y1) pixels. ``None`` when fewer than
    :data:`MIN_COLOURED` of the pixels are coloured (a white or grey object)."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = box
    cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, 0.3 * (x1 - x0), 0.3 * (y1 - y0)
    c0, c1 = int(np.clip(cx - hw, 0, w - 1)), int(np.clip(cx + hw + 1, 1, w))
    r0, r1 = int(np.clip(cy - hh, 0, h - 1)), int(np.clip(cy + hh + 1, 1, h))
    patch = rgb[r0:r1, c0:c1].reshape(-1, 3).astype(np.float64) / 255.0
    if len(patch) == 0:
        return None
    mx, mn = patch.max(axis=1), patch.min(axis=1)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1e-9), 0.0)
    ok = (sat >= MIN_SATURATION) & (mx >= MIN_VALUE)
    if ok.mean() < MIN_COLOURED:
        return None
    hues = chromatic_hues(patch[ok]) * 2 * np.pi
    return float(np.degrees(np.arctan2(np.sin(hues).mean(), np.cos(hues).mean())) % 360.0)


def fits(hue: float | None, name: str, names: list[str]) -> bool:
    """Whether an object of ``hue`` may be called ``name`` among the words ``names``."""
    want = reference_hue(name)
    if want is None:
        return True  # achromatic or unknown word: this check cannot tell
    if hue is None:
        return False
    gaps = [_hue_gap(hue, h) for n in names if (h := reference_hue(n)) is not None]
    best = min(gaps) if gaps else 0.0
    return _hue_gap(hue, want) <= best + MARGIN_DEG
