"""UR5 / UR5e kinematics against known poses, FK∘IK round trips, and the motion limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avgcli.drivers.base import DriverError
from avgcli.drivers.ur import kinematics as kin
from avgcli.drivers.ur.limits import Limits, plan


@pytest.mark.parametrize(
    ("model", "xyz"),
    [
        # q = 0: the arm stretched along -x (x = a2 + a3, y = -(d4 + d6), z = d1 - d5)
        ("ur5", (-0.81725, -0.19145, -0.005491)),
        ("ur5e", (-0.8172, -0.2329, 0.0628)),
    ],
)
def test_forward_zero_pose_matches_published_geometry(model: str, xyz: tuple) -> None:
    t = kin.forward(kin.MODELS[model], np.zeros(6))
    np.testing.assert_allclose(t[:3, 3], xyz, atol=1e-6)
    np.testing.assert_allclose(t[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_forward_upright_pose() -> None:
    """q = (0, -pi/2, 0, -pi/2, 0, 0): upper and fore arm straight up."""
    m = kin.MODELS["ur5"]
    t = kin.forward(m, np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0]))
    np.testing.assert_allclose(
        t[:3, 3], (0.0, -(m.d4 + m.d6), m.d1 - m.a2 - m.a3 + m.d5), atol=1e-9
    )


@pytest.mark.parametrize("model", ["ur5", "ur5e"])
def test_inverse_round_trips_and_recovers_the_joints(model: str) -> None:
    m = kin.MODELS[model]
    rng = np.random.default_rng(1)
    counts = []
    for _ in range(300):
        q = rng.uniform(-math.pi, math.pi, 6)
        t = kin.forward(m, q)
        sols = kin.inverse(m, t)
        counts.append(len(sols))
        assert sols, q
        for s in sols:
            np.testing.assert_allclose(kin.forward(m, s), t, atol=1e-8)
        near = kin.nearest_solution(sols, q)
        assert near is not None
        np.testing.assert_allclose(near, q, atol=1e-6)
    assert max(counts) == 8


def test_inverse_with_tool_and_out_of_reach() -> None:
    m = kin.MODELS["ur5"]
    tool = np.eye(4)
    tool[2, 3] = 0.15
    pose = kin.tool_down(0.5, 0.1, 0.1)
    sols = kin.inverse(m, pose, tool)
    assert len(sols) >= 2
    for s in sols:
        np.testing.assert_allclose(kin.forward(m, s, tool), pose, atol=1e-8)
    assert kin.inverse(m, kin.tool_down(2.0, 0.0, 0.1), tool) == []


def test_nearest_solution_respects_joint_limits() -> None:
    m = kin.MODELS["ur5"]
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.57, 0.2])
    sols = kin.inverse(m, kin.forward(m, q))
    lower = np.full(6, -math.pi)
    upper = np.full(6, math.pi)
    upper[0] = 0.0  # forbid this shoulder side
    got = kin.nearest_solution(sols, q, lower, upper)
    assert got is not None and got[0] <= 0.0


def test_rotvec_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        rv = rng.normal(size=3)
        rv *= rng.uniform(0, math.pi - 1e-3) / np.linalg.norm(rv)
        np.testing.assert_allclose(kin.matrix_to_rotvec(kin.rotvec_to_matrix(rv)), rv, atol=1e-9)
    pose = kin.tool_down(0.4, 0.0, 0.2)
    np.testing.assert_allclose(kin.vector_to_pose(kin.pose_to_vector(pose)), pose, atol=1e-9)


def _limits(**kw: object) -> Limits:
    args: dict = {
        "joint_lower": np.full(6, -2 * math.pi),
        "joint_upper": np.full(6, 2 * math.pi),
        "box": (-1.0, 1.0, -1.0, 1.0, -0.5, 1.5),
        "tcp_speed": 1.5,
    }
    args.update(kw)
    return Limits(**args)


def test_trapezoid_plan_peaks_and_duration() -> None:
    start = np.zeros(6)
    target = np.array([0, 0, 0, 0, 0, 2.0])
    m = plan(start, target, 3.14, 8.0)
    assert m.duration == pytest.approx(2.0 / 3.14 + 3.14 / 8.0)
    t = np.linspace(0, m.duration, 2001)
    q, qd = m.sample(t)
    assert np.max(np.abs(qd[:, 5])) == pytest.approx(3.14, rel=1e-6)
    np.testing.assert_allclose(q[-1], target, atol=1e-9)
    # acceleration bound on the sampled profile
    assert np.max(np.abs(np.diff(qd[:, 5]) / np.diff(t))) <= 8.0 * 1.001
    short = plan(start, np.array([0, 0, 0, 0, 0, 0.25]), 3.14, 8.0)
    assert short.peak_speed[5] == pytest.approx(math.sqrt(0.25 * 8.0))


def test_limits_refuse_with_the_limit_named() -> None:
    m = kin.MODELS["ur5"]
    tool = np.eye(4)
    q0 = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
    far = q0.copy()
    far[5] = 7.0
    with pytest.raises(DriverError, match=r"joint 6.*joint limit"):
        _limits().check(plan(q0, far, 1.0, 1.0, "x"), m, tool)
    low = q0.copy()
    low[1] = -0.2  # shoulder down: the flange goes below the floor of the box
    with pytest.raises(DriverError, match="workspace box"):
        _limits(box=(-1.0, 1.0, -1.0, 1.0, 0.0, 1.5)).check(plan(q0, low, 1.0, 1.0), m, tool)
    swing = q0.copy()
    swing[0] = 1.5
    with pytest.raises(DriverError, match="TCP speed limit"):
        _limits(tcp_speed=0.2).check(plan(q0, swing, 3.0, 8.0), m, tool)
    with pytest.raises(DriverError, match="joint speed limit"):
        _limits().check(plan(q0, swing, 4.0, 8.0), m, tool)
    _limits().check(plan(q0, swing, 1.0, 2.0), m, tool)  # within every limit
