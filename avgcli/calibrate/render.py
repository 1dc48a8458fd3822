"""Drawing the hand-held board into a camera image: what a twin camera would see.

:class:`BoardRenderer` is the ``render(rgb, depth, T_base_tcp, T_base_cam, K)`` callback that a
twin driver calls on every capture (``attach_tool``). The board is a plane, so its image is
the printable board image warped by the plane's homography
``H = K [r1 r2 t] A`` (``A``: board-image pixels -> board-frame metres), drawn at ``supersample``
times the resolution and area-averaged down (no aliasing at the corners), with optional mild
realism (grey levels that are not pure black and white, blur, sensor noise).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from avgcli.calibrate.board import BoardSpec
from avgcli.calibrate.geometry import from_rt, invert

__all__ = ["BoardRenderer", "as_k", "board_mount"]

MARGIN_SQUARES = 0.5


def as_k(K: object) -> np.ndarray:
    """``(3, 3)`` float64 intrinsics from a 3x3 matrix or ``(fx, fy, cx, cy[, w, h])``."""
    k = np.asarray(K, dtype=np.float64)
    if k.shape == (3, 3):
        return k
    if k.ndim == 1 and k.size in (4, 6):
        return np.array([[k[0], 0.0, k[2]], [0.0, k[1], k[3]], [0.0, 0.0, 1.0]])
    raise ValueError(f"intrinsics must be 3x3 or (fx, fy, cx, cy[, w, h]), got shape {k.shape}")


def board_mount(spec: BoardSpec, offset_m: float = 0.05) -> np.ndarray:
    """The nominal ``T_tcp_board`` (4x4): the board centred on the tool axis, ``offset_m``
    beyond the TCP along the tool z, printed side facing back along -z (toward a camera
    that looks at a tool pointing away from it, e.g. down at a tool pointing down)."""
    w, h = spec.size_m
    return from_rt(np.eye(3), [-w / 2, -h / 2, offset_m])


@dataclass
class BoardRenderer:
    """Renders ``spec`` held at ``T_tcp_board`` into captures, in place.

    Attributes:
        spec: the board.
        T_tcp_board: ``(4, 4)`` board frame -> TCP frame, metres.
        supersample: drawing resolution factor before area-averaging down.
        black, white: grey levels (0..255) of the printed black and white.
        blur_sigma: Gaussian blur of the board layer, output pixels (0 = none).
        noise_std: Gaussian sensor noise over the board, grey levels (0 = none).
        seed: seed of the noise.
    """

    spec: BoardSpec
    T_tcp_board: np.ndarray
    supersample: int = 3
    black: int = 25
    white: int = 230
    blur_sigma: float = 0.0
    noise_std: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self.drawn = 0

    def __call__(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        T_base_tcp: np.ndarray,
        T_base_cam: np.ndarray,
        K: np.ndarray,
    ) -> None:
        """Draw the board into ``rgb`` (``(H, W, 3)`` uint8) and ``depth`` (``(H, W)`` float32,
        metres along the optical axis) in place, if its printed side faces the camera."""
        T_cam_board = invert(np.asarray(T_base_cam)) @ np.asarray(T_base_tcp) @ self.T_tcp_board
        r, t = T_cam_board[:3, :3], T_cam_board[:3, 3]
        # The printed side faces -z_board; the camera (origin) sees it when it lies on that side.
        if float(r[:, 2] @ t) <= 0:
            return
        h, w = rgb.shape[:2]
        s = int(self.supersample)
        k = as_k(K)
        # Pixel centres: output (u, v) is supersampled ((u + 0.5) s - 0.5, (v + 0.5) s - 0.5).
        ks = np.array(
            [
                [k[0, 0] * s, 0, k[0, 2] * s + (s - 1) / 2],
                [0, k[1, 1] * s, k[1, 2] * s + (s - 1) / 2],
                [0, 0, 1],
            ]
        )
        bw, bh = self.spec.size_m
        corners = np.array([[0, 0, 0], [bw, 0, 0], [bw, bh, 0], [0, bh, 0]], dtype=np.float64)
        pad = MARGIN_SQUARES * self.spec.square_m
        corners[:, :2] += np.array([[-pad, -pad], [pad, -pad], [pad, pad], [-pad, pad]])
        zc = corners @ r[2] + t[2]
        if np.any(zc < 0.02):
            return
        # Board-image resolution near the drawn one (fewer samples lost, no wasted work).
        p_drawn = ks[0, 0] * self.spec.square_m / float(zc.min())
        p = int(np.clip(8 * round(1.5 * p_drawn / 8), 16, 160))
        img = self.spec.image(p, MARGIN_SQUARES)
        m = round(MARGIN_SQUARES * p)
        sq = self.spec.square_m / p
        a = np.array([[sq, 0, (0.5 - m) * sq], [0, sq, (0.5 - m) * sq], [0, 0, 1]])
        hom = ks @ np.column_stack([r[:, 0], r[:, 1], t]) @ a
        size = (w * s, h * s)
        levels = np.where(img > 127, self.white, self.black).astype(np.float32)
        layer = cv2.warpPerspective(levels, hom, size, flags=cv2.INTER_LINEAR)
        mask = cv2.warpPerspective(
            np.ones(img.shape, np.float32), hom, size, flags=cv2.INTER_LINEAR
        )
        layer = cv2.resize(layer, (w, h), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA)
        if self.blur_sigma > 0:
            layer = cv2.GaussianBlur(layer, (0, 0), self.blur_sigma)
            mask = cv2.GaussianBlur(mask, (0, 0), self.blur_sigma)
        covered = mask > 1e-3
        if not covered.any():
            return
        grey = np.where(covered, layer / np.maximum(mask, 1e-6), 0.0)
        if self.noise_std > 0:
            grey = grey + self._rng.normal(0.0, self.noise_std, grey.shape)
        out = rgb.astype(np.float32) * (1 - mask[..., None]) + (grey * mask)[..., None]
        rgb[...] = np.clip(np.rint(out), 0, 255).astype(np.uint8)
        # Depth of the board plane along each pixel's ray, where the board covers the pixel.
        vv, uu = np.nonzero(mask > 0.5)
        rays = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones(uu.size)])
        d = float(r[:, 2] @ t) / (r[:, 2] @ rays)
        old = depth[vv, uu]
        nearer = (d > 0) & ((old <= 0) | (d < old))
        depth[vv[nearer], uu[nearer]] = d[nearer].astype(depth.dtype)
        self.drawn += 1
