"""The ``ur`` driver on its twin: motion sequences, clip motion fields, limits, faults."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from avgcli.drivers.base import ActionSpec, DriverError, Target
from avgcli.drivers.registry import make_driver
from avgcli.drivers.ur import URDriver
from avgcli.errors import UsageError
from avgcli.manifest.paper import paper_manifest

M = paper_manifest()
ACTIONS = {a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
           for a in M.actions}


def make(**opts: Any) -> URDriver:
    d = URDriver({"backend": "twin", **opts})
    d.connect()
    d.configure(sample_rate=M.audio.sample_rate, camera=M.camera, contents=M.content_names)
    return d


@pytest.fixture
def twin() -> Iterator[URDriver]:
    d = make()
    d.new_scene(M.scene_type(1), 5)
    yield d
    d.disconnect()


def whats(d: URDriver) -> list[str]:
    return [e["what"] for e in d.drain_events()]


def first_bottle(d: URDriver) -> Any:
    layout = d.capture().layout
    assert layout is not None
    return layout, layout.bottles[0]


def test_registered_and_options_refused_in_one_line() -> None:
    assert isinstance(make_driver("ur", {"backend": "twin"}), URDriver)
    for bad, word in [({"model": "ur10"}, "model"), ({"speedy": "1"}, "speedy"),
                      ({"home_q": "1,2"}, "home_q"), ({"fault": "boom:1"}, "fault"),
                      ({"workspace": "1,0,0,1,0,1"}, "workspace"), ({"fault": "grasp:1"}, "fault")]:
        with pytest.raises(UsageError, match=word) as e:
            make_driver("ur", bad)
        assert "\n" not in str(e.value)


def test_pick_perform_place_sequence_and_world(twin: URDriver) -> None:
    layout, bottle = first_bottle(twin)
    whats(twin)
    twin.pick(Target(position=bottle.position))
    assert twin.holding
    assert whats(twin) == ["pick approach", "pick descend", "pick lift"]
    tcp = twin.tcp_pose()[:3, 3]
    assert tcp[2] == pytest.approx(bottle.position[2] + twin.settings.lift, abs=1e-6)
    clip = twin.perform(ACTIONS["roll"])
    assert whats(twin) == ["roll start pose", "roll stroke 1"]
    assert clip.meta["joint"] == "wrist 3"
    bowl = layout.bowls[0]
    twin.place(Target(position=bowl.position))
    assert whats(twin) == ["place over bowl", "place retreat"]
    twin.home()
    assert whats(twin) == ["home"]
    np.testing.assert_allclose(twin.arm.read().q, twin.home_q, atol=1e-9)
    after = twin.capture().layout
    assert after is not None and after.get(bottle.id).in_bowl == bowl.id
    assert not twin.holding


def test_put_back_returns_the_bottle_home(twin: URDriver) -> None:
    _, bottle = first_bottle(twin)
    twin.pick(Target(position=bottle.position))
    twin.perform(ACTIONS["shake"])
    whats(twin)
    twin.put_back()
    assert whats(twin) == ["put back approach", "put back descend", "put back retreat"]
    after = twin.capture().layout
    assert after is not None
    back = after.get(bottle.id)
    assert back.in_bowl is None and back.position == bottle.position


@pytest.mark.parametrize("action", ["yaw", "roll", "pitch", "shake"])
def test_clip_motion_fields(twin: URDriver, action: str) -> None:
    """Peak from the reported joint speeds ≤ 1.05 × 3.14 rad/s, reaching it within 5 % where
    the stroke is long enough at 8 rad/s²; the clip spans the whole motion."""
    from avgcli.drivers.sim.motion import KINEMATICS

    _, bottle = first_bottle(twin)
    twin.pick(Target(position=bottle.position))
    spec = ACTIONS[action]
    clip = twin.perform(spec)
    m = clip.meta
    assert set(m) >= {"joint", "peak_wrist_velocity", "motion_start", "motion_end", "wrist_speed"}
    peak = m["peak_wrist_velocity"]
    assert peak <= 1.05 * spec.angular_velocity
    if KINEMATICS[action].stroke_rad >= spec.angular_velocity**2 / spec.angular_acceleration:
        assert peak >= 0.95 * spec.angular_velocity
    assert 0.0 < m["motion_start"] < m["motion_end"] < clip.duration_s
    assert clip.duration_s == pytest.approx(spec.duration)
    pairs = np.asarray(m["wrist_speed"])
    assert pairs.shape[1] == 2 and np.all(np.diff(pairs[:, 0]) >= 0)
    rate = twin.kin.state_rate_hz
    assert np.max(np.diff(pairs[:, 0])) < 1.5 / rate + 1e-6  # states at the arm's rate
    assert pairs[0, 0] <= 1e-9 and pairs[-1, 0] >= clip.duration_s - 1.5 / rate  # whole clip
    assert m["contents"] == bottle.contents and clip.samples.dtype == np.float32


def test_sound_follows_the_executed_motion(twin: URDriver) -> None:
    """The twin microphone hears what the arm did: the same command executed at half the
    speed (as a slowed controller would) is quieter; the strokes are the executed ones."""
    from avgcli.drivers.sim.motion import strokes_of
    from avgcli.drivers.ur.arm import ArmState
    from avgcli.drivers.ur.mic import ExecutedMotion, TwinMic
    from avgcli.drivers.ur.twin import HeldBottle

    twin.hand_over("hawthorn", 0.5, 0, 3)
    clip = twin.perform(ACTIONS["yaw"])
    pairs = np.asarray(clip.meta["wrist_speed"])
    starts, ends = strokes_of(pairs[:, 1])
    assert len(starts) == len(ends) == 2  # two 1.3-rad yaw strokes fit in 2 s

    def hear(scale: float) -> np.ndarray:
        states = [ArmState(float(t), np.zeros(6), np.r_[0, 0, 0, 0, scale * w, 0], np.zeros(6))
                  for t, w in pairs]
        ex = ExecutedMotion("yaw", 4, 0.0, states, 2.0, 3.14, 8.0)
        mic = TwinMic("lab")
        mic.start(2.0, 16000)
        return mic.finish(1.0, ex, HeldBottle("hawthorn", 0.5, 11))

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x.astype(np.float64) ** 2)))

    full, half = hear(1.0), hear(0.5)
    assert full.shape == half.shape == (32000,)
    assert rms(half) < 0.9 * rms(full)


def test_limits_refuse_before_anything_moves() -> None:
    d = make(workspace="-0.3,1.0,-0.7,0.7,0.2,0.9")  # floor above every bottle's grasp height
    d.new_scene(M.scene_type(1), 5)
    _, bottle = first_bottle(d)
    q0 = d.arm.read().q
    sent = len(d.arm.sent)
    with pytest.raises(DriverError, match="workspace box"):
        d.pick(Target(position=bottle.position))
    assert len(d.arm.sent) == sent and np.array_equal(d.arm.read().q, q0)
    assert not d.holding
    with pytest.raises(DriverError, match="no joint solution"):
        make().move_tcp(np.array([[1, 0, 0, 2.0], [0, -1, 0, 0], [0, 0, -1, 0.1], [0, 0, 0, 1]]))


def test_tcp_speed_limit_refuses_an_action_before_the_microphone_starts(twin: URDriver) -> None:
    _, bottle = first_bottle(twin)
    slow = make(tcp_speed_limit="0.5", move_speed="0.3")
    slow.new_scene(M.scene_type(1), 5)
    slow.pick(Target(position=bottle.position))
    sent = len(slow.arm.sent)
    with pytest.raises(DriverError, match="TCP speed limit"):
        slow.perform(ACTIONS["pitch"])
    assert len(slow.arm.sent) == sent


@pytest.mark.parametrize(("fault", "message"), [("protective_stop", "protective stop"),
                                                 ("disconnect", "lost connection")])
def test_fault_mid_action_halts_and_raises(fault: str, message: str) -> None:
    d = make(fault=f"{fault}:5")  # pick is 3 moves; the 4th is the start pose, 5th a stroke
    d.new_scene(M.scene_type(1), 5)
    _, bottle = first_bottle(d)
    d.pick(Target(position=bottle.position))
    with pytest.raises(DriverError, match=message):
        d.perform(ACTIONS["yaw"])
    st_moving = d.arm._motion  # type: ignore[attr-defined]
    assert st_moving is None  # halted
    assert len(d.arm.sent) == 5
    d.disconnect()


def test_grasp_fault_retreats_and_reports() -> None:
    d = make(fault="grasp:2")
    d.new_scene(M.scene_type(1), 5)
    _, bottle = first_bottle(d)
    with pytest.raises(DriverError, match="grasp failed"):
        d.pick(Target(position=bottle.position))
    assert not d.holding
    assert [e["what"] for e in d.drain_events()][-1] == "retreat after a failed grasp"


def test_hand_over_for_recording_and_dry_run(capsys: pytest.CaptureFixture[str]) -> None:
    d = make(dry_run="true")
    d.hand_over("pill", 0.5, 0, 1)
    clip = d.perform(ACTIONS["pitch"])
    assert clip.meta["contents"] == "pill" and clip.meta["joint"] == "wrist 1"
    d.hand_over("hawthorn", 0.4, 1, 1)
    assert d.perform(ACTIONS["yaw"]).meta["contents"] == "hawthorn"
    err = capsys.readouterr().err
    assert "ur plan: pitch stroke 1" in err and "rad/s" in err


def test_calibration_hooks(twin: URDriver) -> None:
    true = twin.twin_camera_to_robot
    assert true is not None and true.shape == (4, 4)
    pose = twin.tcp_pose()
    target = pose.copy()
    target[:3, 3] += (0.05, 0.02, 0.03)
    twin.move_tcp(target)
    np.testing.assert_allclose(twin.tcp_pose(), target, atol=1e-6)
    calls: list[tuple[int, ...]] = []

    def draw(rgb: np.ndarray, depth: np.ndarray, t_tcp: np.ndarray, t_cam: np.ndarray,
             k: np.ndarray) -> None:
        calls.append(rgb.shape)
        rgb[:4, :4] = 255

    twin.attach_tool(draw)
    frame = twin.capture()
    assert calls == [frame.rgb.shape] and int(frame.rgb[0, 0, 0]) == 255
    assert twin.camera_intrinsics()["fx"] == pytest.approx(M.camera.fx)
    assert math.isfinite(frame.depth.mean())


def test_motion_profile_takes_an_executed_velocity() -> None:
    """The sim's hook: an executed wrist velocity replaces the drawn strokes."""
    from avgcli.drivers.sim.motion import motion_profile, strokes_of

    omega = np.zeros(1600)
    omega[100:500], omega[600:900] = 2.0, -2.0
    assert strokes_of(omega) == ([100, 600], [499, 899])
    p = motion_profile("shake", 0.1, 3.14, 8.0, 16000, np.random.default_rng(0), omega=omega)
    np.testing.assert_allclose(p.omega, omega)
    assert (p.start, p.stop) == (100, 899) and list(p.reversals) == [100, 499, 899]
    assert p.excitation[:100].max() == 0.0 and p.excitation[100:900].max() > 0.0
    with pytest.raises(ValueError, match="shape"):
        motion_profile("shake", 0.1, 3.14, 8.0, 16000, np.random.default_rng(0),
                       omega=np.zeros(5))
