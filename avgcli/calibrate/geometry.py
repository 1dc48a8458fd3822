"""Rigid transforms for calibration: 4x4 homogeneous matrices, metres and radians.

Naming: ``T_a_b`` maps coordinates in frame ``b`` to frame ``a`` (``p_a = T_a_b @ p_b``), so
``T_base_cam`` is the manifest's ``camera_to_robot`` and ``T_a_b @ T_b_c == T_a_c``.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "from_rt",
    "from_rvec",
    "invert",
    "mean_transform",
    "rotation_about",
    "rotation_angle_deg",
    "to_rvec",
]


def from_rt(rotation: ArrayLike, translation: ArrayLike) -> np.ndarray:
    """A ``(4, 4)`` float64 transform from a ``(3, 3)`` rotation and a ``(3,)`` translation (m)."""
    t = np.eye(4)
    t[:3, :3] = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    t[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return t


def from_rvec(rvec: ArrayLike, tvec: ArrayLike) -> np.ndarray:
    """A ``(4, 4)`` transform from a rotation vector (axis * angle, rad) and a translation (m)."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))
    return from_rt(r, tvec)


def to_rvec(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rvec, tvec)``, each ``(3,)`` float64, of a ``(4, 4)`` transform."""
    r, _ = cv2.Rodrigues(np.asarray(t[:3, :3], dtype=np.float64))
    return r.reshape(3), np.asarray(t[:3, 3], dtype=np.float64).copy()


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``(4, 4)`` transform (exact: transposed rotation)."""
    r = t[:3, :3]
    return from_rt(r.T, -r.T @ t[:3, 3])


def rotation_about(axis: ArrayLike, angle: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``angle`` (rad) about ``axis`` (any length > 0)."""
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    r, _ = cv2.Rodrigues(a / np.linalg.norm(a) * angle)
    return r


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle of the rotation taking ``r_a`` to ``r_b`` (both ``(3, 3)``), degrees."""
    c = (np.trace(np.asarray(r_a)[:3, :3].T @ np.asarray(r_b)[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def mean_transform(ts: list[np.ndarray]) -> np.ndarray:
    """Average of rigid transforms: mean translation, chordal-L2 mean rotation (SVD)."""
    r_sum = sum(t[:3, :3] for t in ts)
    u, _, vt = np.linalg.svd(r_sum)
    r = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    return from_rt(r, np.mean([t[:3, 3] for t in ts], axis=0))
