"""Finding the board in an image and its pose in the camera frame.

``cv2.aruco.CharucoDetector`` finds the ArUco markers, interpolates the chessboard corners
between them and refines them to sub-pixel accuracy; ``cv2.solvePnP`` (planar IPPE, then
Levenberg-Marquardt refinement) turns the corners and the intrinsics into ``T_cam_board``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from avgcli.calibrate.board import BoardSpec
from avgcli.calibrate.geometry import from_rvec

__all__ = ["BoardDetection", "detect_board"]

#: Fewest interpolated corners accepted for a pose (below this, PnP is fragile).
MIN_CORNERS = 6


@dataclass(frozen=True)
class BoardDetection:
    """One detected board.

    Attributes:
        ids: ``(N,)`` int indices of the detected inner corners (into
            :meth:`BoardSpec.corners_m`).
        image_points: ``(N, 2)`` float64 sub-pixel corner positions ``(u, v)``, pixels.
        object_points: ``(N, 3)`` float64 the same corners in the board frame, metres.
        T_cam_board: ``(4, 4)`` board frame -> camera frame, metres.
        reprojection_px: RMS distance between the corners and their reprojection by
            ``T_cam_board``, pixels.
    """

    ids: np.ndarray
    image_points: np.ndarray
    object_points: np.ndarray
    T_cam_board: np.ndarray
    reprojection_px: float


def _detector(spec: BoardSpec, k: np.ndarray) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.CharucoParameters()
    params.cameraMatrix = k
    params.distCoeffs = np.zeros((5, 1))
    params.minMarkers = 1
    params.tryRefineMarkers = True
    det = cv2.aruco.DetectorParameters()
    det.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    # Small images (the paper's camera is 256 px across): accept small markers.
    det.minMarkerPerimeterRate = 0.02
    return cv2.aruco.CharucoDetector(spec.cv_board(), params, det)


def detect_board(
    image: np.ndarray,
    spec: BoardSpec,
    K: np.ndarray,
    dist: np.ndarray | None = None,
    min_corners: int = MIN_CORNERS,
) -> BoardDetection | None:
    """Detect ``spec`` in ``image`` and solve its pose.

    Args:
        image: ``(H, W, 3)`` uint8 RGB or ``(H, W)`` uint8 grey.
        spec: the board.
        K: ``(3, 3)`` intrinsic matrix, pixels.
        dist: OpenCV distortion coefficients (``None`` = no distortion).
        min_corners: fewest corners for a pose.

    Returns:
        The detection, or ``None`` when fewer than ``min_corners`` corners are found.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    k = np.asarray(K, dtype=np.float64)
    d = np.zeros((5, 1)) if dist is None else np.asarray(dist, dtype=np.float64)
    corners, ids, _, _ = _detector(spec, k).detectBoard(grey)
    if ids is None or len(ids) < min_corners:
        return None
    obj, img = spec.cv_board().matchImagePoints(corners, ids)  # type: ignore[call-overload]
    obj = obj.reshape(-1, 3).astype(np.float64)
    img = img.reshape(-1, 2).astype(np.float64)
    if spec.cv_board().checkCharucoCornersCollinear(ids):
        return None
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, d, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, d, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, d)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return BoardDetection(
        ids=ids.reshape(-1).astype(int),
        image_points=img,
        object_points=obj,
        T_cam_board=from_rvec(rvec, tvec),
        reprojection_px=err,
    )
