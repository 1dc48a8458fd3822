"""Planning the calibration poses: where the hand holds the board, in view of the camera.

The poses are laid out around the camera's optical axis using the manifest's nominal camera
pose (the prior): board centres on a small spiral across the image at 90-110 % of the
distance at which the board fills about half the view, the board facing the camera, tilted
by 12-30 degrees about an axis in the board plane that turns by the golden angle from pose
to pose (so the rotations vary about both board axes, which the hand-eye problem needs), and
spun about its normal by up to +-30 degrees. A pose is refused, with its reason, when its TCP
position leaves the workspace box or the reach, or when the board would leave the image.
The driver checks its own limits again before moving (joint limits, speed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from avgcli.calibrate.board import BoardSpec
from avgcli.calibrate.geometry import from_rt, invert, rotation_about
from avgcli.errors import UsageError

__all__ = ["PosePlan", "Workspace", "parse_workspace", "plan_poses"]

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))
TILTS_DEG = (20.0, 30.0, 12.0, 25.0)
SPIN_DEG = 30.0
IMAGE_MARGIN_PX = 4.0


@dataclass(frozen=True)
class Workspace:
    """Where the TCP may go: a box in the robot base frame and a reach, metres.

    Attributes:
        low: ``(x, y, z)`` lower corner of the box.
        high: ``(x, y, z)`` upper corner.
        reach_m: largest distance of the TCP from the base origin (UR5: 0.85 m); a coarse
            check: the driver's inverse kinematics decides what is reachable.
    """

    low: tuple[float, float, float] = (-0.85, -0.85, 0.05)
    high: tuple[float, float, float] = (0.85, 0.85, 0.95)
    reach_m: float = 0.85

    def __post_init__(self) -> None:
        if any(lo >= hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise UsageError(
                f"--workspace: every low must be below its high, got low {list(self.low)} "
                f"high {list(self.high)}"
            )

    def violation(self, position: np.ndarray) -> str | None:
        """Why ``position`` (``(3,)`` metres) is outside, or ``None`` when inside."""
        for axis, p, lo, hi in zip("xyz", position, self.low, self.high, strict=True):
            if p < lo:
                return f"TCP {axis}={p:.3f} m below the workspace's {lo:.3f} m"
            if p > hi:
                return f"TCP {axis}={p:.3f} m above the workspace's {hi:.3f} m"
        r = float(np.linalg.norm(position))
        if r > self.reach_m:
            return f"TCP {r:.3f} m from the base, beyond the reach {self.reach_m:.3f} m"
        return None


def parse_workspace(text: str) -> Workspace:
    """A :class:`Workspace` from ``--workspace XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX`` (metres)."""
    try:
        v = [float(x) for x in text.split(",")]
        if len(v) != 6:
            raise ValueError
    except ValueError:
        raise UsageError(
            f"--workspace {text!r} is not XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX in metres, "
            "e.g. --workspace 0.2,0.9,-0.5,0.5,0.05,0.8"
        ) from None
    return Workspace(low=(v[0], v[2], v[4]), high=(v[1], v[3], v[5]))


@dataclass
class PosePlan:
    """The planned TCP poses and the candidates refused.

    Attributes:
        poses: ``(4, 4)`` ``T_base_tcp`` targets, metres, in the order to visit them.
        refused: ``(candidate index, reason)`` for every candidate left out.
        distance_m: nominal camera-to-board distance used, metres.
    """

    poses: list[np.ndarray] = field(default_factory=list)
    refused: list[tuple[int, str]] = field(default_factory=list)
    distance_m: float = 0.0


def _board_in_image(
    T_cam_board: np.ndarray, spec: BoardSpec, K: np.ndarray, width: int, height: int
) -> str | None:
    bw, bh = spec.size_m
    pad = 0.5 * spec.square_m
    corners = np.array(
        [[-pad, -pad, 0], [bw + pad, -pad, 0], [bw + pad, bh + pad, 0], [-pad, bh + pad, 0]]
    )
    pc = corners @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
    if np.any(pc[:, 2] <= 0.05):
        return "board behind or too near the camera"
    uv = (pc @ K.T)[:, :2] / pc[:, 2:3]
    m = IMAGE_MARGIN_PX
    if (
        np.any(uv[:, 0] < m)
        or np.any(uv[:, 0] > width - 1 - m)
        or np.any(uv[:, 1] < m)
        or np.any(uv[:, 1] > height - 1 - m)
    ):
        return "board would leave the image"
    return None


def plan_poses(
    n: int,
    spec: BoardSpec,
    T_tcp_board: np.ndarray,
    T_base_cam: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    workspace: Workspace | None = None,
    fill: float = 0.5,
    max_candidates: int | None = None,
) -> PosePlan:
    """Plan ``n`` TCP poses that show the board to the camera from varied angles.

    Args:
        n: poses wanted (>= 3).
        spec: the board.
        T_tcp_board: ``(4, 4)`` nominal board mount on the hand, metres.
        T_base_cam: ``(4, 4)`` nominal (prior) camera -> base transform, metres.
        K: ``(3, 3)`` intrinsics, pixels; ``width``, ``height``: image size, pixels.
        workspace: where the TCP may go (default :class:`Workspace`).
        fill: fraction of the shorter image side the board's longer side spans at the
            nominal distance.
        max_candidates: candidates tried before giving up (default ``6 n``).

    Returns:
        The plan; it may hold fewer than ``n`` poses when candidates were refused.
    """
    if n < 3:
        raise UsageError(f"--poses {n}: the hand-eye solve needs at least 3 poses (use 10-20)")
    ws = workspace or Workspace()
    k = np.asarray(K, dtype=np.float64)
    f = math.sqrt(k[0, 0] * k[1, 1])
    distance = f * max(spec.size_m) / (fill * min(width, height))
    plan = PosePlan(distance_m=distance)
    centre = from_rt(np.eye(3), [-spec.size_m[0] / 2, -spec.size_m[1] / 2, 0.0])
    tcp_from_board = invert(np.asarray(T_tcp_board, dtype=np.float64))
    for i in range(max_candidates or 6 * n):
        if len(plan.poses) == n:
            break
        phi = i * GOLDEN_ANGLE
        tilt = math.radians(TILTS_DEG[i % len(TILTS_DEG)])
        spin = math.radians(SPIN_DEG) * math.sin(1.7 * i + 0.5)
        # Candidates that fail shrink toward the axis as i grows (later ones are more central).
        radius = 0.12 * min(width, height) / (1.0 + 0.1 * len(plan.refused))
        du, dv = radius * math.cos(phi + math.pi), radius * math.sin(phi + math.pi)
        d = distance * (0.9 + 0.2 * ((i * 0.618034) % 1.0))
        ray = np.array([du / k[0, 0], dv / k[1, 1], 1.0])
        r = rotation_about([math.cos(phi), math.sin(phi), 0.0], tilt) @ rotation_about(
            [0.0, 0.0, 1.0], spin
        )
        T_cam_board = from_rt(r, ray * d) @ centre
        why = _board_in_image(T_cam_board, spec, k, width, height)
        pose = np.asarray(T_base_cam, dtype=np.float64) @ T_cam_board @ tcp_from_board
        why = why or ws.violation(pose[:3, 3])
        if why:
            plan.refused.append((i, why))
        else:
            plan.poses.append(pose)
    return plan
