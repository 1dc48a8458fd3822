"""The eye-to-hand solve: where the fixed camera is in the robot base frame.

Unknowns: ``X = T_base_cam`` (the manifest's ``camera_to_robot``) and ``Y = T_tcp_board``
(where the hand holds the board). Each pose ``i`` gives the measured TCP pose
``A_i = T_base_tcp`` (robot kinematics) and the detected board pose ``B_i = T_cam_board``
(PnP), related by ``X B_i = A_i Y``.

1. **Linear initial guess.** Hand-eye methods (``cv2.calibrateHandEye``: Tsai-Lenz, Park-Martin,
   Horaud, Andreff, Daniilidis) solve ``AX = XB`` for an eye-in-hand camera; for a fixed camera
   one passes the *inverted* TCP poses (``T_tcp_base``) where the gripper-to-base poses go,
   and the answer ("camera to gripper") is camera to base. Robot-world/hand-eye methods
   (``cv2.calibrateRobotWorldHandEye``: Shah, Li) solve ``X`` and ``Y`` together from the
   un-inverted poses: there "world" is the board, "gripper" the robot base and "base" the TCP.
2. **Refinement (default).** Levenberg-Marquardt over both transforms (12 parameters) on the
   pixel error of every detected corner reprojected through the whole chain
   ``K T_cam_base T_base_tcp,i T_tcp_board``, which weighs each pose by what the camera saw
   instead of by its PnP pose, and gives the reported reprojection error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from avgcli.calibrate.detect import BoardDetection
from avgcli.calibrate.geometry import from_rt, from_rvec, invert, mean_transform, to_rvec

__all__ = ["HAND_EYE_METHODS", "METHODS", "HandEyeResult", "rotation_spread", "solve_eye_to_hand"]

#: ``cv2.calibrateHandEye`` methods (inverted TCP poses).
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
#: ``cv2.calibrateRobotWorldHandEye`` methods (both transforms at once).
ROBOT_WORLD_METHODS = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
METHODS = (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS)


@dataclass(frozen=True)
class HandEyeResult:
    """A solved calibration.

    Attributes:
        T_base_cam: ``(4, 4)`` camera -> robot base, metres (the manifest's ``camera_to_robot``).
        T_tcp_board: ``(4, 4)`` board -> TCP, metres.
        reprojection_px: RMS pixel distance of every detected corner from its reprojection
            through the chain (after refinement if any).
        per_pose_px: ``(n,)`` the same RMS per pose, pixels.
        method: the linear method, with ``"+lm"`` when refined.
        poses: poses used.
    """

    T_base_cam: np.ndarray
    T_tcp_board: np.ndarray
    reprojection_px: float
    per_pose_px: np.ndarray
    method: str
    poses: int


def rotation_spread(T_base_tcp: list[np.ndarray]) -> tuple[float, float]:
    """The two largest singular values (rad) of the TCP rotations relative to the first one,
    as rotation vectors: the second is near 0 when all rotations share one axis (degenerate)."""
    r0 = T_base_tcp[0][:3, :3]
    rv = np.array([cv2.Rodrigues(r0.T @ t[:3, :3])[0].reshape(3) for t in T_base_tcp[1:]])
    s = np.linalg.svd(rv, compute_uv=False) / math.sqrt(max(1, len(rv)))
    return float(s[0]), float(s[1]) if len(s) > 1 else 0.0


def _chain_residuals(
    params: np.ndarray,
    T_base_tcp: list[np.ndarray],
    detections: list[BoardDetection],
    K: np.ndarray,
) -> np.ndarray:
    T_cam_base = invert(from_rvec(params[0:3], params[3:6]))
    T_tcp_board = from_rvec(params[6:9], params[9:12])
    out = []
    for a, det in zip(T_base_tcp, detections, strict=True):
        rvec, tvec = to_rvec(T_cam_base @ a @ T_tcp_board)
        proj, _ = cv2.projectPoints(det.object_points, rvec, tvec, K, None)
        out.append((proj.reshape(-1, 2) - det.image_points).ravel())
    return np.concatenate(out)


def _linear(
    T_base_tcp: list[np.ndarray], detections: list[BoardDetection], method: str
) -> tuple[np.ndarray, np.ndarray]:
    b = [d.T_cam_board for d in detections]
    if method in ROBOT_WORLD_METHODS:
        # OpenCV's "base to world" maps TCP coordinates to board ones: T_board_tcp.
        r_board_tcp, t_board_tcp, r_cam_base, t_cam_base = cv2.calibrateRobotWorldHandEye(
            [x[:3, :3] for x in b],
            [x[:3, 3:4] for x in b],
            [a[:3, :3] for a in T_base_tcp],
            [a[:3, 3:4] for a in T_base_tcp],
            method=ROBOT_WORLD_METHODS[method],
        )
        return invert(from_rt(r_cam_base, t_cam_base)), invert(from_rt(r_board_tcp, t_board_tcp))
    inv = [invert(a) for a in T_base_tcp]
    r, t = cv2.calibrateHandEye(
        [x[:3, :3] for x in inv],
        [x[:3, 3:4] for x in inv],
        [x[:3, :3] for x in b],
        [x[:3, 3:4] for x in b],
        method=HAND_EYE_METHODS[method],
    )
    x = from_rt(r, t)
    y = mean_transform([invert(a) @ x @ bi for a, bi in zip(T_base_tcp, b, strict=True)])
    return x, y


def solve_eye_to_hand(
    T_base_tcp: list[np.ndarray],
    detections: list[BoardDetection],
    K: np.ndarray,
    method: str = "park",
    refine: bool = True,
) -> HandEyeResult:
    """Solve ``T_base_cam`` and ``T_tcp_board`` from matched TCP poses and board detections.

    Args:
        T_base_tcp: ``n`` measured ``(4, 4)`` TCP poses, metres.
        detections: the ``n`` board detections in the same order.
        K: ``(3, 3)`` intrinsics the detections were solved with, pixels.
        method: one of :data:`METHODS`.
        refine: refine both transforms on the chain's reprojection error.

    Raises:
        ValueError: fewer than 3 poses, or an unknown method.
    """
    if len(T_base_tcp) != len(detections):
        raise ValueError("one detection per TCP pose")
    if len(T_base_tcp) < 3:
        raise ValueError(f"the hand-eye solve needs at least 3 poses, got {len(T_base_tcp)}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    k = np.asarray(K, dtype=np.float64)
    x, y = _linear(T_base_tcp, detections, method)
    p0 = np.concatenate([*to_rvec(x), *to_rvec(y)])
    if refine:
        fit = least_squares(
            _chain_residuals, p0, args=(T_base_tcp, detections, k), method="lm", x_scale="jac"
        )
        p = fit.x
        x, y = from_rvec(p[0:3], p[3:6]), from_rvec(p[6:9], p[9:12])
    else:
        p = p0
    res = _chain_residuals(p, T_base_tcp, detections, k).reshape(-1, 2)
    sizes = [len(d.image_points) for d in detections]
    sq = np.sum(res**2, axis=1)
    per_pose = np.array([np.sqrt(np.mean(c)) for c in np.split(sq, np.cumsum(sizes)[:-1])])
    return HandEyeResult(
        T_base_cam=x,
        T_tcp_board=y,
        reprojection_px=float(np.sqrt(np.mean(sq))),
        per_pose_px=per_pose,
        method=method + ("+lm" if refine else ""),
        poses=len(detections),
    )
