"""Forward and inverse kinematics of the UR5 and UR5e from Universal Robots' DH parameters.

Standard (distal) DH: ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, ``T_base_flange =
T_1 ... T_6``. Metres and radians throughout; a pose is a 4x4 homogeneous matrix
``base <- frame`` (float64).

The analytic inverse follows the geometry of the arm (Hawkins 2013, "Analytic inverse
kinematics for the Universal Robots UR-5/UR-10"): the wrist centre fixes the shoulder
``q1`` (left / right), the flange's height in the shoulder plane fixes the wrist ``q5``
(flip / no flip), and the planar two-link elbow gives ``q2, q3`` (up / down): up to 8
solutions, of which :func:`nearest_solution` picks the one closest to the current joints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class URModel:
    """DH parameters of one arm model (metres; alpha in rad; a1 = a4 = a5 = a6 = 0)."""

    name: str
    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float
    state_rate_hz: float  # RTDE output rate: 125 Hz on CB3, 500 Hz on e-Series

    @property
    def a(self) -> tuple[float, ...]:
        return (0.0, self.a2, self.a3, 0.0, 0.0, 0.0)

    @property
    def d(self) -> tuple[float, ...]:
        return (self.d1, 0.0, 0.0, self.d4, self.d5, self.d6)


ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
MODELS: dict[str, URModel] = {
    "ur5": URModel("ur5", 0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823, 125.0),
    "ur5e": URModel("ur5e", 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996, 500.0),
}


def dh_matrix(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """One link's transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, 4x4 float64."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def forward(model: URModel, q: np.ndarray, tool: np.ndarray | None = None) -> np.ndarray:
    """Pose of the flange (or of the TCP, with ``tool`` = flange <- TCP) for joints ``q``.

    Args:
        model: the arm.
        q: ``(6,)`` joint angles, rad.
        tool: optional 4x4 flange <- TCP transform.

    Returns:
        4x4 base <- flange (or base <- TCP) transform, metres.
    """
    t = np.eye(4)
    for i in range(6):
        t = t @ dh_matrix(float(q[i]), model.d[i], model.a[i], ALPHA[i])
    return t @ tool if tool is not None else t


def forward_many(model: URModel, qs: np.ndarray, tool: np.ndarray | None = None) -> np.ndarray:
    """:func:`forward` of ``(N, 6)`` joints at once: ``(N, 4, 4)`` poses."""
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    n = qs.shape[0]
    t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i in range(6):
        ct, st = np.cos(qs[:, i]), np.sin(qs[:, i])
        ca, sa = math.cos(ALPHA[i]), math.sin(ALPHA[i])
        a, d = model.a[i], model.d[i]
        link = np.zeros((n, 4, 4))
        link[:, 0, 0], link[:, 0, 1], link[:, 0, 2], link[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        link[:, 1, 0], link[:, 1, 1], link[:, 1, 2], link[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        link[:, 2, 1], link[:, 2, 2], link[:, 2, 3] = sa, ca, d
        link[:, 3, 3] = 1.0
        t = t @ link
    return t @ tool if tool is not None else t


def inverse(model: URModel, pose: np.ndarray, tool: np.ndarray | None = None) -> list[np.ndarray]:
    """Every joint solution (up to 8, each ``(6,)`` in (-pi, pi]) that reaches ``pose``.

    Args:
        model: the arm.
        pose: 4x4 base <- flange (or base <- TCP when ``tool`` is given) transform.
        tool: optional 4x4 flange <- TCP transform.

    Returns:
        The solutions; empty when the pose is out of reach. Near a wrist singularity
        (``sin q5 ~ 0``) ``q6`` is set to 0 and ``q4`` takes the whole wrist rotation.
    """
    t = np.asarray(pose, dtype=np.float64)
    if tool is not None:
        t = t @ np.linalg.inv(tool)
    m = model
    p6 = t[:3, 3]
    z6 = t[:3, 2]
    p5 = p6 - m.d6 * z6
    r = math.hypot(p5[0], p5[1])
    if r < abs(m.d4) - 1e-12:
        return []
    phi = math.atan2(p5[1], p5[0])
    psi = math.asin(max(-1.0, min(1.0, m.d4 / r))) if r > 0 else 0.0
    out: list[np.ndarray] = []
    for q1 in (phi + psi, phi + math.pi - psi):
        s1, c1 = math.sin(q1), math.cos(q1)
        c5 = (p6[0] * s1 - p6[1] * c1 - m.d4) / m.d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        c5 = max(-1.0, min(1.0, c5))
        r01 = dh_matrix(q1, m.d1, 0.0, ALPHA[0])
        r16 = np.linalg.inv(r01) @ t  # frame 1 <- flange
        for q5 in (math.acos(c5), -math.acos(c5)):
            s5 = math.sin(q5)
            rot = r16[:3, :3]
            if abs(s5) < 1e-9:
                q6 = 0.0
                # R16 = Rz(q234) Ry(-q5) Rz(q6): with s5 = 0 only q234 +- q6 is known.
                q234 = math.atan2(rot[1, 0], rot[0, 0])
            else:
                q6 = math.atan2(-rot[2, 1] / s5, rot[2, 0] / s5)
                q234 = math.atan2(-rot[1, 2] / s5, -rot[0, 2] / s5)
            o5 = r16[:3, 3] - m.d6 * r16[:3, 2]  # wrist centre in frame 1
            x = o5[0] - m.d5 * math.sin(q234)
            y = o5[1] + m.d5 * math.cos(q234)
            c3 = (x * x + y * y - m.a2 * m.a2 - m.a3 * m.a3) / (2.0 * m.a2 * m.a3)
            if abs(c3) > 1.0 + 1e-9:
                continue
            c3 = max(-1.0, min(1.0, c3))
            for q3 in (math.acos(c3), -math.acos(c3)):
                q2 = math.atan2(y, x) - math.atan2(m.a3 * math.sin(q3), m.a2 + m.a3 * math.cos(q3))
                q4 = q234 - q2 - q3
                q = np.array([q1, q2, q3, q4, q5, q6])
                out.append(wrap(q))
    return out


def wrap(q: np.ndarray) -> np.ndarray:
    """Angles into (-pi, pi]."""
    return np.asarray(-((-np.asarray(q) + math.pi) % TWO_PI - math.pi), dtype=np.float64)


def unwrap_near(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` shifted by multiples of 2 pi per joint to lie within pi of ``ref``."""
    q = np.asarray(q, dtype=np.float64)
    return ref + wrap(q - ref)


def nearest_solution(
    solutions: list[np.ndarray],
    current: np.ndarray,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
) -> np.ndarray | None:
    """The solution (shifted by 2 pi per joint where that brings it closer) nearest to
    ``current`` in the max-joint-travel sense that lies within ``[lower, upper]``; None if none.
    """
    best, best_cost = None, math.inf
    cur = np.asarray(current, dtype=np.float64)
    for sol in solutions:
        q = unwrap_near(sol, cur)
        if lower is not None and upper is not None:
            # a joint just outside its limit may fit one turn the other way
            for j in range(6):
                if q[j] > upper[j] and q[j] - TWO_PI >= lower[j]:
                    q[j] -= TWO_PI
                elif q[j] < lower[j] and q[j] + TWO_PI <= upper[j]:
                    q[j] += TWO_PI
            if np.any(q < lower - 1e-9) or np.any(q > upper + 1e-9):
                continue
        cost = float(np.max(np.abs(q - cur))) + 1e-3 * float(np.sum(np.abs(q - cur)))
        if cost < best_cost:
            best, best_cost = q, cost
    return best


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad) -> 3x3 rotation matrix (Rodrigues)."""
    rv = np.asarray(rv, dtype=np.float64)
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        return np.eye(3)
    k = rv / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> rotation vector (rad), as RTDE's ``[rx, ry, rz]``."""
    r = np.asarray(r, dtype=np.float64)
    cos = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    theta = math.acos(cos)
    if theta < 1e-9:
        return np.zeros(3)
    if math.pi - theta < 1e-6:
        # axis from the largest diagonal of (R + I) / 2
        m = (r + np.eye(3)) / 2.0
        k = np.sqrt(np.clip(np.diag(m), 0.0, None))
        i = int(np.argmax(k))
        k = m[:, i] / max(k[i], 1e-12)
        return k / np.linalg.norm(k) * theta
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return w / (2.0 * math.sin(theta)) * theta


def pose_to_vector(t: np.ndarray) -> np.ndarray:
    """4x4 pose -> RTDE pose ``[x, y, z, rx, ry, rz]`` (metres, rotation vector in rad)."""
    return np.concatenate([np.asarray(t)[:3, 3], matrix_to_rotvec(np.asarray(t)[:3, :3])])


def vector_to_pose(v: np.ndarray) -> np.ndarray:
    """RTDE pose ``[x, y, z, rx, ry, rz]`` -> 4x4 pose."""
    v = np.asarray(v, dtype=np.float64)
    t = np.eye(4)
    t[:3, :3] = rotvec_to_matrix(v[3:6])
    t[:3, 3] = v[:3]
    return t


def tool_down(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """A TCP pose at ``(x, y, z)`` with the tool axis pointing straight down and the tool's
    x axis at ``yaw`` about the vertical (rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    t = np.eye(4)
    # columns: tool x = (c, s, 0), tool y = (s, -c, 0), tool z = (0, 0, -1)
    t[:3, :3] = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    t[:3, 3] = (x, y, z)
    return t
