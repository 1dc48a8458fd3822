"""The granular-bed model: one set of mechanics for all four actions (bed.py)."""

from __future__ import annotations

import numpy as np

from avgcli.drivers.sim.bed import GEOMETRY, MU, bed_excitation, bed_motion
from avgcli.drivers.sim.motion import KINEMATICS, MotionProfile, motion_profile

FS = 16000


def _profile(action: str, seed: int = 0) -> MotionProfile:
    return motion_profile(action, 2.0, 3.14, 8.0, FS, np.random.default_rng(seed),
                          timing_jitter=0.0)


def test_the_same_executed_motion_drives_pitch_and_shake_alike() -> None:
    # Pitch and shake turn the same joint: no per-action gain, only the motion differs.
    p = _profile("pitch")
    a = bed_motion("pitch", p.omega, p.angle, FS)
    b = bed_motion("shake", p.omega, p.angle, FS)
    assert GEOMETRY["pitch"] == GEOMETRY["shake"]
    assert np.array_equal(a.power, b.power) and np.array_equal(a.impacts, b.impacts)


def test_a_tilt_inside_the_friction_angle_moves_nothing() -> None:
    n = 2 * FS
    t = np.arange(n) / FS
    limit = float(np.arctan(MU))  # the bed slides once the tilt passes atan(MU)
    angle = 0.8 * limit * np.sin(2 * np.pi * 1.0 * t)  # +-0.8 of it about the middle
    omega = np.gradient(angle, 1.0 / FS)
    bed = bed_motion("pitch", omega * 1e-3, angle, FS)  # (slow: no centripetal pull)
    assert bed.impacts.size == 0 and float(bed.power.max()) == 0.0
    exc = bed_excitation(bed, n, FS, np.random.default_rng(0))
    assert float(exc.max()) == 0.0


def test_the_slow_shake_hits_softer_than_the_pitch() -> None:
    # At 8 rad/s^2 a shake stroke never reaches 3.14 rad/s (docs/sim.md): slower impacts.
    shake, pitch = _profile("shake"), _profile("pitch")
    assert float(np.abs(shake.omega).max()) < 0.75 * 3.14
    vs = bed_motion("shake", shake.omega, shake.angle, FS).impact_speed
    vp = bed_motion("pitch", pitch.omega, pitch.angle, FS).impact_speed
    assert vs.size >= 2 and vp.size >= 2 and vs.max() < vp.max()


def test_roll_power_follows_the_turning_speed() -> None:
    p = _profile("roll")
    bed = bed_motion("roll", p.omega, p.angle, FS)
    w = np.abs(p.omega[:: FS // 1000])
    moving = w > 0.5
    ratio = bed.power[: w.size][moving] / w[moving]
    assert np.allclose(ratio, ratio[0], rtol=1e-6) and bed.impacts.size == 0


def test_every_action_drives_its_contents() -> None:
    for action in KINEMATICS:
        p = _profile(action, seed=3)
        assert float(p.excitation.mean()) > 0.05, action
        assert 0.0 <= float(p.excitation.min()) and float(p.excitation.max()) <= 1.0
