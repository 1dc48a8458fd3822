"""Bring-up check of a ``ur`` cell: connect to each part and say what it reports.

Used by ``avg drivers --check ur``. Nothing moves unless ``move`` is set (then the arm goes
home through the limit checks and the hand closes and opens once). Every part is tried even
when another fails; each row says what to put in the settings.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from avgcli.drivers.base import DriverError
from avgcli.drivers.ur.arm import Arm
from avgcli.drivers.ur.camera import (
    CameraPart,
    K4aCamera,
    OpenCVCamera,
    RealsenseCamera,
    TwinCamera,
)
from avgcli.drivers.ur.hand import Hand
from avgcli.drivers.ur.mic import Mic, SoundDeviceMic, TwinMic, level_dbfs
from avgcli.drivers.ur.settings import URSettings
from avgcli.drivers.ur.twin import TwinWorld


class Cell(Protocol):
    """What the check needs of a configured :class:`avgcli.drivers.ur.driver.URDriver`: its
    settings and its four parts (the driver module imports this one, not the other way)."""

    settings: URSettings
    arm: Arm
    hand: Hand
    cam: CameraPart
    mic: Mic
    world: TwinWorld
    sample_rate: int
    connected: bool

    def home(self) -> None: ...

    def disconnect(self) -> None: ...

SAFETY = {1: "normal", 2: "reduced", 3: "protective stop", 4: "recovery", 5: "safeguard stop",
          6: "system emergency stop", 7: "robot emergency stop", 8: "violation", 9: "fault"}
ROBOT = {-1: "no controller", 0: "connected", 1: "confirm safety", 2: "booting", 3: "power off",
         4: "power on", 5: "idle", 6: "backdrive", 7: "running"}


def _row(part: str, backend: str, ok: bool, detail: str) -> dict[str, Any]:
    return {"part": part, "backend": backend, "ok": ok, "detail": detail}


def find_devices(d: Cell) -> list[dict[str, Any]]:
    """Devices the chosen real backends can see (static discovery)."""
    s = d.settings
    found: list[dict[str, Any]] = []
    cam = s.part("camera")
    if cam == "realsense":
        found += RealsenseCamera.find()
    elif cam == "k4a":
        found += K4aCamera.find()
    elif cam == "opencv":
        found += OpenCVCamera.find()
    if s.part("mic") == "sounddevice":
        found += SoundDeviceMic.find()
    return found


def check_parts(d: Cell, *, move: bool = False, seconds: float = 1.0) -> list[dict[str, Any]]:
    """One row per part: ``{"part", "backend", "ok", "detail"}``. ``d`` is configured, not
    connected; every part it opens is closed again."""
    s = d.settings
    timeout = s.connect_timeout
    rows = []
    # arm
    try:
        d.arm.connect(timeout)
        st = d.arm.read()
        mode = ROBOT.get(st.robot_mode, str(st.robot_mode))
        safety = SAFETY.get(st.safety_mode, str(st.safety_mode))
        detail = (f"{d.arm.address}: mode {mode}, safety {safety}; q = "
                  f"[{', '.join(f'{v:.3f}' for v in st.q)}] rad")
        if move:
            d.connected = True
            d.home()
            detail += "; moved home"
        rows.append(_row("arm", s.part("arm"), not (st.protective_stop or st.emergency_stop),
                         detail))
    except (DriverError, RuntimeError, OSError) as e:
        rows.append(_row("arm", s.part("arm"), False, str(e)))
    # hand
    try:
        d.hand.connect(timeout)
        detail = f"holding: {d.hand.holding()}"
        if move:
            closed = d.hand.close(s.grip_force)
            d.hand.open()
            detail += f"; closed (object: {closed}) and opened"
        rows.append(_row("hand", s.part("hand"), True, detail))
    except (DriverError, RuntimeError, OSError) as e:
        rows.append(_row("hand", s.part("hand"), False, str(e)))
    # camera
    try:
        d.cam.connect(timeout)
        rgb, depth = d.cam.read()
        valid = float(np.mean(depth > 0)) if depth.size else 0.0
        k = d.cam.intrinsics()
        rows.append(_row("camera", s.part("camera"), True,
                         f"{rgb.shape[1]}x{rgb.shape[0]} frame, valid depth {valid:.1%}; "
                         f"fx {k['fx']:.1f} fy {k['fy']:.1f} cx {k['cx']:.1f} cy {k['cy']:.1f}"))
    except (DriverError, RuntimeError, OSError) as e:
        rows.append(_row("camera", s.part("camera"), False, str(e)))
    # microphone
    try:
        d.mic.connect(timeout)
        if isinstance(d.mic, SoundDeviceMic):
            db = d.mic.level(seconds, d.sample_rate)
            note = "room level"
        else:
            from avgcli.drivers.sim.sound import PRESETS

            assert isinstance(d.mic, TwinMic)
            db = float(PRESETS[d.mic.preset].mic_noise_dbfs)
            note = "the twin's microphone noise"
        text = "silent" if not np.isfinite(db) else f"{db:.1f} dBFS"
        rows.append(_row("mic", s.part("mic"), bool(np.isfinite(db)),
                         f"{text} over {seconds:g} s ({note}) at {d.sample_rate} Hz"))
    except (DriverError, RuntimeError, OSError) as e:
        rows.append(_row("mic", s.part("mic"), False, str(e)))
    if isinstance(d.cam, TwinCamera) and d.world.camera is None:
        rows[-2]["ok"] = False
    d.disconnect()
    return rows


__all__ = ["check_parts", "find_devices", "level_dbfs"]
