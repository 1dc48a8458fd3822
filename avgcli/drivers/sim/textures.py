"""Procedural table textures (wood, cloth, laminate; tile, slate; painted, cork) and noise banks.

Textures are cached per (kind, variant, size) and cropped, turned and tinted per scene; the
noise banks are white noise sliced at a random offset per image (cheaper than drawing it).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from avgcli.drivers.sim.style import RANDOM_TABLES, SHIFT_TABLES, TABLES, RenderStyle

# --- table textures ------------------------------------------------------------------------
_TABLE_COLOURS: dict[str, list[tuple[int, int, int]]] = {
    "wood": [(196, 156, 112), (172, 126, 86), (208, 180, 140), (150, 108, 72), (184, 146, 106)],
    "cloth": [(118, 120, 124), (52, 64, 92), (62, 98, 76), (188, 178, 158), (76, 76, 80)],
    "laminate": [(226, 226, 220), (192, 194, 196), (214, 204, 184), (168, 170, 172)],
    "tile": [(232, 228, 218), (150, 170, 186), (196, 110, 84), (92, 96, 104)],
    "slate": [(64, 66, 72), (88, 84, 80), (46, 52, 60)],
    "painted": [(176, 58, 52), (66, 110, 160), (92, 140, 88), (216, 188, 80), (120, 96, 150),
                (236, 236, 232)],
    "cork": [(178, 134, 90), (160, 116, 76), (196, 156, 112)],
}
_TABLE_CONTRAST: dict[str, tuple[float, float, float]] = {
    "wood": (1.0, 1.15, 1.45),
    "cloth": (1.0, 1.0, 1.0),
    "laminate": (1.0, 1.0, 1.0),
    "tile": (1.0, 1.0, 1.0),
    "slate": (1.0, 1.05, 1.1),
    "painted": (1.0, 1.0, 1.0),
    "cork": (1.0, 1.1, 1.3),
}
_VARIANTS = 3


def _smooth_noise(rs: np.random.Generator, size: int, cells: tuple[int, int]) -> np.ndarray:
    small = rs.standard_normal(cells).astype(np.float32)
    return cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)


@lru_cache(maxsize=32)
def _pattern(kind: str, variant: int, size: int) -> np.ndarray:
    """A table brightness pattern ``(size, size)`` float32 around 1 (deterministic, cached)."""
    rs = np.random.default_rng(
        9173 + 101 * variant + 7 * (TABLES + SHIFT_TABLES + RANDOM_TABLES).index(kind))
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
    elif kind == "tile":  # square tiles with grout lines, each tile a little different
        side = float(rs.uniform(28, 44))
        ti, tj = np.floor(yy / side).astype(int), np.floor(xx / side).astype(int)
        tone = rs.uniform(-0.08, 0.08, (int(size / side) + 2, int(size / side) + 2))
        p = 1.0 + tone.astype(np.float32)[ti, tj] + 0.02 * _smooth_noise(rs, size, (8, 8))
        grout = ((yy % side) < 2.0) | ((xx % side) < 2.0)
        p[grout] = 0.62
    elif kind == "slate":  # dark stone: veins and strong speckle
        veins = np.abs(np.sin(_smooth_noise(rs, size, (4, 4)) * 6.0))
        fine = rs.standard_normal((size, size)).astype(np.float32)
        p = 1.0 + 0.12 * (1.0 - veins) + 0.06 * fine + 0.05 * _smooth_noise(rs, size, (16, 16))
    elif kind == "painted":  # painted board: brush strokes along one axis, a few scuffs
        strokes = cv2.resize(rs.standard_normal((size, size // 16)).astype(np.float32),
                             (size, size), interpolation=cv2.INTER_LINEAR)
        scuffs = (rs.random((size, size)) < 0.002).astype(np.float32)
        scuffs = np.asarray(cv2.GaussianBlur(scuffs, (0, 0), 1.5), dtype=np.float32)
        p = 1.0 + 0.03 * strokes + 0.02 * _smooth_noise(rs, size, (6, 6)) + 2.0 * scuffs
    elif kind == "cork":  # granules: dense blotches of two tones
        blot = np.asarray(cv2.GaussianBlur(rs.standard_normal((size, size)).astype(np.float32),
                                           (0, 0), 1.6), dtype=np.float32)
        p = 1.0 + 0.35 * blot + 0.04 * _smooth_noise(rs, size, (10, 10))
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


def table_texture(kind: str, app: np.random.Generator, h: int, w: int, style: RenderStyle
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


def normal_noise(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    bank = _normal_bank(_BANK + n)
    k = int(rng.integers(_BANK))
    return bank[k : k + n].reshape(shape)


def uniform_noise(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    n = int(np.prod(shape))
    bank = _uniform_bank(_BANK + n)
    k = int(rng.integers(_BANK))
    return bank[k : k + n].reshape(shape)


