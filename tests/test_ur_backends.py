"""The ``ur`` driver's real backends against fakes: RTDE interfaces, the Robotiq socket (a real
socket server on 127.0.0.1), a serial hand, the sound device and an OpenCV camera."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from avgcli.drivers.base import ActionSpec, DriverError, DriverTimeout, Target
from avgcli.drivers.ur import URDriver
from avgcli.drivers.ur.arm import RtdeArm
from avgcli.drivers.ur.camera import OpenCVCamera
from avgcli.drivers.ur.hand import ManualHand, RobotiqHand, SerialHand
from avgcli.drivers.ur.kinematics import MODELS
from avgcli.drivers.ur.limits import plan
from avgcli.drivers.ur.mic import ExecutedMotion, SoundDeviceMic
from avgcli.manifest.paper import paper_manifest

M = paper_manifest()


# -- a fake UR controller behind the two RTDE interfaces ------------------------------------
class FakeController:
    """Executes moveJ as the synchronised trapezoid on wall time; can fault."""

    def __init__(self, q0: np.ndarray, *, protective_after: int | None = None,
                 lose_after: int | None = None) -> None:
        self.q = np.asarray(q0, dtype=float).copy()
        self.motion: Any = None
        self.t0 = 0.0
        self.calls: list[tuple[str, Any]] = []
        self.reads = 0
        self.protective_after, self.lose_after = protective_after, lose_after
        self.protective = False

    def _now(self) -> tuple[np.ndarray, np.ndarray]:
        if self.motion is None:
            return self.q, np.zeros(6)
        q, qd = self.motion.sample(np.array([time.monotonic() - self.t0]))
        if time.monotonic() - self.t0 >= self.motion.duration:
            self.q, self.motion = self.motion.target.copy(), None
            return self.q, np.zeros(6)
        self.q = q[0]
        return q[0], qd[0]


class FakeControl:
    def __init__(self, c: FakeController) -> None:
        self.c = c

    def moveJ(self, q: list[float], speed: float, acc: float, asynchronous: bool) -> bool:
        self.c.calls.append(("moveJ", [round(v, 6) for v in q]))
        cur, _ = self.c._now()
        self.c.motion, self.c.t0 = plan(cur, np.asarray(q), speed, acc), time.monotonic()
        return True

    def stopJ(self, a: float) -> None:
        self.c.calls.append(("stopJ", a))
        self.c._now()
        self.c.motion = None

    def getAsyncOperationProgress(self) -> int:
        self.c._now()
        return 0 if self.c.motion is not None else -1

    def stopScript(self) -> None:
        self.c.calls.append(("stopScript", None))

    def disconnect(self) -> None:
        pass


class FakeReceive:
    def __init__(self, c: FakeController) -> None:
        self.c = c

    def _tick(self) -> None:
        c = self.c
        c.reads += 1
        if c.lose_after is not None and c.reads > c.lose_after:
            raise RuntimeError("RTDE receive: connection lost")
        if c.protective_after is not None and c.reads > c.protective_after:
            c.protective = True

    def getActualQ(self) -> list[float]:
        self._tick()
        return list(self.c._now()[0])

    def getActualQd(self) -> list[float]:
        return list(self.c._now()[1])

    def getActualTCPPose(self) -> list[float]:
        return [0.0] * 6

    def isProtectiveStopped(self) -> bool:
        return self.c.protective

    def isEmergencyStopped(self) -> bool:
        return False

    def getRobotMode(self) -> int:
        return 7

    def getSafetyMode(self) -> int:
        return 3 if self.c.protective else 1

    def disconnect(self) -> None:
        pass


def rtde_driver(**fault: Any) -> tuple[URDriver, FakeController]:
    opts = {"backend": "twin", "arm": "rtde", "move_speed": "3.0", "move_acceleration": "30",
            "tcp_speed_limit": "3.0"}
    probe = URDriver(opts)
    ctl = FakeController(probe.home_q, **fault)
    arm = RtdeArm("10.0.0.9", MODELS["ur5"], lambda h: FakeControl(ctl), lambda h: FakeReceive(ctl),
                  probe=False)
    d = URDriver(opts, arm=arm)
    d.connect()
    d.configure(sample_rate=16000, camera=M.camera, contents=M.content_names)
    d.new_scene(M.scene_type(1), 5)
    return d, ctl


@pytest.mark.slow
def test_rtde_pick_and_action_send_exactly_the_planned_moves() -> None:
    d, ctl = rtde_driver()
    bottle = d.capture().layout.bottles[0]  # type: ignore[union-attr]
    d.pick(Target(position=bottle.position))
    planned = [e["target_q"] for e in d.drain_events()]
    sent = [q for kind, q in ctl.calls if kind == "moveJ"]
    assert len(sent) == 3 and len(planned) == 3
    np.testing.assert_allclose(sent, planned, atol=1e-4)
    assert d.holding
    clip = d.perform(ActionSpec("shake", 3.14, 8.0, 0.8))
    moves = [e["what"] for e in d.drain_events()]
    assert moves[0] == "shake start pose" and all(m.startswith("shake stroke") for m in moves[1:])
    assert len([c for c in ctl.calls if c[0] == "moveJ"]) == 3 + len(moves)
    assert 0 < clip.meta["motion_start"] < clip.meta["motion_end"] <= 0.8
    assert clip.meta["peak_wrist_velocity"] > 1.0
    d.disconnect()
    assert ("stopJ", 2.0) in ctl.calls and ("stopScript", None) in ctl.calls


@pytest.mark.parametrize(("fault", "message"), [({"protective_after": 5}, "protective stop"),
                                                ({"lose_after": 5}, "lost connection")])
def test_rtde_fault_mid_motion_halts_with_stopj(fault: dict, message: str) -> None:
    d, ctl = rtde_driver()
    ctl.reads = 0
    ctl.protective_after = fault.get("protective_after")
    ctl.lose_after = fault.get("lose_after")
    target = d.home_q.copy()
    target[0] += 0.6
    with pytest.raises(DriverError, match=message):
        d.move_joints(target, "test move")
    assert any(kind == "stopJ" for kind, _ in ctl.calls)
    d.disconnect()


def test_ctrl_c_mid_motion_halts_the_asynchronous_move(monkeypatch: pytest.MonkeyPatch) -> None:
    d, ctl = rtde_driver()
    target = d.home_q.copy()
    target[0] += 0.6
    reads = {"n": 0}
    real = FakeReceive.getActualQ

    def interrupted(self: FakeReceive) -> list[float]:
        reads["n"] += 1
        if reads["n"] == 3:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(FakeReceive, "getActualQ", interrupted)
    ctl.calls.clear()
    with pytest.raises(KeyboardInterrupt):
        d.move_joints(target, "test move")
    assert [kind for kind, _ in ctl.calls] == ["moveJ", "stopJ"]
    d.disconnect()


def test_host_with_nothing_listening_fails_fast_naming_address_and_port() -> None:
    with socket.socket() as s:  # a free port nobody listens on: connection refused
        s.bind(("127.0.0.1", 0))
    t0 = time.monotonic()
    arm = RtdeArm("127.0.0.1", MODELS["ur5"])
    with pytest.raises(DriverError, match=r"127\.0\.0\.1:30004"):
        arm.connect(3.0)
    assert time.monotonic() - t0 < 10.0


def test_an_address_that_drops_packets_times_out(monkeypatch: pytest.MonkeyPatch) -> None:
    def silent(addr: Any, timeout: float) -> Any:
        raise TimeoutError("timed out")

    monkeypatch.setattr(socket, "create_connection", silent)
    with pytest.raises(DriverTimeout, match=r"10\.255\.255\.1:30004 within 0\.5 s"):
        RtdeArm("10.255.255.1", MODELS["ur5"]).connect(0.5)


# -- Robotiq gripper socket ------------------------------------------------------------------
class FakeRobotiq:
    """A bounded ASCII server on 127.0.0.1 speaking the URCap gripper protocol."""

    def __init__(self, holds: bool) -> None:
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.srv.settimeout(5.0)
        self.port = self.srv.getsockname()[1]
        self.holds = holds
        self.vars = {"ACT": 0, "STA": 0, "POS": 0, "OBJ": 3, "FOR": 0, "GTO": 0, "SPE": 0}
        self.log: list[str] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            conn, _ = self.srv.accept()
        except OSError:
            return
        conn.settimeout(5.0)
        buf = b""
        with conn:
            for _ in range(200):  # bounded
                try:
                    chunk = conn.recv(1024)
                except OSError:
                    return
                if not chunk:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, _, buf = buf.partition(b"\n")
                    conn.sendall((self._answer(line.decode().strip()) + "\n").encode())

    def _answer(self, cmd: str) -> str:
        self.log.append(cmd)
        parts = cmd.split()
        if parts[0] == "SET":
            self.vars[parts[1]] = int(parts[2])
            if parts[1] == "ACT":
                self.vars["STA"] = 3
            if parts[1] == "POS":
                closing = int(parts[2]) > 0
                self.vars["OBJ"] = 2 if closing and self.holds else 3
            return "ack"
        return f"{parts[1]} {self.vars[parts[1]]}"

    def close(self) -> None:
        self.srv.close()


@pytest.fixture
def robotiq() -> Iterator[FakeRobotiq]:
    srv = FakeRobotiq(holds=True)
    yield srv
    srv.close()


def test_robotiq_activates_grasps_and_reports_holding(robotiq: FakeRobotiq) -> None:
    hand = RobotiqHand("127.0.0.1", robotiq.port, timeout=2.0)
    hand.connect(2.0)
    assert "SET ACT 1" in robotiq.log and "SET GTO 1" in robotiq.log
    assert hand.close(0.5) is True and hand.holding()
    assert "SET FOR 128" in robotiq.log and "SET POS 255" in robotiq.log
    hand.open()
    assert not hand.holding()
    hand.disconnect()


def test_robotiq_without_a_server_names_the_socket() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(DriverError, match=rf"127\.0\.0\.1:{port}"):
        RobotiqHand("127.0.0.1", port).connect(1.0)


# -- serial hand, manual hand ------------------------------------------------------------------
class FakeSerial:
    def __init__(self, port: str, baud: int, timeout: float) -> None:
        self.out: list[bytes] = []
        self.held = False
        self.replies: list[bytes] = []

    def write(self, data: bytes) -> None:
        cmd = data.decode().strip()
        self.out.append(data)
        if cmd == "PING":
            self.replies.append(b"PONG\n")
        elif cmd == "OPEN":
            self.held = False
            self.replies.append(b"OK\n")
        elif cmd.startswith("CLOSE "):
            self.held = True
            self.replies.append(b"OK\n")
        elif cmd == "HOLD?":
            self.replies.append(b"HOLD 1\n" if self.held else b"HOLD 0\n")
        else:
            self.replies.append(b"ERR unknown\n")

    def readline(self) -> bytes:
        return self.replies.pop(0) if self.replies else b""  # b"" = the port's read timeout

    def close(self) -> None:
        pass


def test_serial_hand_command_table() -> None:
    made: list[FakeSerial] = []

    def factory(*a: Any, **k: Any) -> FakeSerial:
        made.append(FakeSerial(*a, **k))
        return made[-1]

    hand = SerialHand("/dev/ttyFAKE", serial_factory=factory)
    hand.connect(1.0)
    assert hand.close(0.6) and hand.holding()
    hand.open()
    assert not hand.holding()
    assert [b.decode().strip() for b in made[0].out] == [
        "PING", "CLOSE 60", "HOLD?", "HOLD?", "OPEN", "HOLD?"]
    made[0].replies.clear()
    made[0].write = lambda data: None  # type: ignore[method-assign]  # the hand went silent
    with pytest.raises(DriverTimeout, match="did not answer"):
        hand.holding()


def test_manual_hand_asks_and_times_out() -> None:
    answers = iter(["y", None])
    hand = ManualHand(timeout=0.1, ask=lambda prompt, t: next(answers))
    assert hand.close(0.5) and hand.holding()
    with pytest.raises(DriverTimeout, match="operator"):
        hand.open()


# -- microphone ------------------------------------------------------------------------------
class FakeStream:
    def __init__(self, sd: FakeSD) -> None:
        self.sd = sd

    @property
    def active(self) -> bool:
        return time.monotonic() < self.sd.until


class FakeSD:
    def __init__(self, hang: bool = False) -> None:
        self.until = 0.0
        self.hang = hang
        self.stopped = False

    def check_input_settings(self, device: Any, channels: int) -> None:
        if device == "missing":
            raise ValueError("No input device matching 'missing'")

    def rec(self, n: int, samplerate: int, channels: int, device: Any, dtype: str,
            blocking: bool) -> np.ndarray:
        self.until = time.monotonic() + (1e9 if self.hang else n / samplerate)
        return np.full((n, channels), 0.25, dtype=np.float32)

    def get_stream(self) -> FakeStream:
        return FakeStream(self)

    def stop(self) -> None:
        self.stopped = True

    def query_devices(self) -> list[dict]:
        return [{"name": "usb mic", "max_input_channels": 1, "default_samplerate": 48000.0}]


def test_sounddevice_records_the_span_and_times_out() -> None:
    ex = ExecutedMotion("yaw", 4, 0.0, [], 0.05)
    mic = SoundDeviceMic(None, 2, sd_module=FakeSD())
    mic.connect(1.0)
    mic.start(0.05, 16000)
    x = mic.finish(1.0, ex, None)
    assert x.shape == (800,) and x.dtype == np.float32
    with pytest.raises(DriverError, match="'missing'"):
        SoundDeviceMic("missing", 1, sd_module=FakeSD()).connect(1.0)
    hung = FakeSD(hang=True)
    mic = SoundDeviceMic(None, 1, sd_module=hung)
    mic.start(0.01, 16000)
    with pytest.raises(DriverTimeout, match="microphone"):
        mic.finish(0.1, ex, None)
    assert hung.stopped


def test_sounddevice_missing_portaudio_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real = builtins.__import__

    def no_portaudio(name: str, *a: Any, **k: Any) -> Any:
        if name == "sounddevice":
            raise OSError("PortAudio library not found")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_portaudio)
    with pytest.raises(DriverError, match="libportaudio2"):
        SoundDeviceMic().connect(1.0)
    assert SoundDeviceMic.find() == []


# -- OpenCV camera ---------------------------------------------------------------------------
class FakeCapture:
    def __init__(self, index: Any) -> None:
        self.index = index

    def isOpened(self) -> bool:
        return self.index == 0

    def set(self, prop: int, value: float) -> bool:
        return True

    def read(self) -> tuple[bool, np.ndarray]:
        return True, np.full((480, 640, 3), (10, 20, 30), dtype=np.uint8)

    def release(self) -> None:
        pass


def test_opencv_camera_rgb_with_table_plane_depth() -> None:
    cam = OpenCVCamera(0, M.camera, capture_factory=FakeCapture)
    cam.connect(1.0)
    rgb, depth = cam.read()
    assert rgb.shape == (M.camera.height, M.camera.width, 3) and tuple(rgb[0, 0]) == (30, 20, 10)
    assert depth.dtype == np.float32 and depth[128, 128] == pytest.approx(1.0, abs=1e-3)
    assert cam.intrinsics()["fx"] == M.camera.fx
    with pytest.raises(DriverError, match="did not open"):
        OpenCVCamera(3, M.camera, capture_factory=FakeCapture).connect(1.0)


def test_missing_libraries_name_the_extra() -> None:
    from avgcli.drivers.ur.camera import K4aCamera, RealsenseCamera

    for part in (RealsenseCamera(640, 480), K4aCamera()):
        try:
            part.connect(0.5)
        except DriverError as e:
            assert "pip install -e '.[ur]'" in str(e) or "cannot start" in str(e)


def test_missing_ur_rtde_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "rtde_control", None)  # import raises ImportError
    with pytest.raises(DriverError, match=r"pip install -e '\.\[ur\]'"):
        RtdeArm("10.0.0.9", MODELS["ur5"], probe=False).connect(1.0)
    monkeypatch.setitem(sys.modules, "serial", None)
    with pytest.raises(DriverError, match="pyserial"):
        SerialHand("/dev/ttyUSB0").connect(1.0)
