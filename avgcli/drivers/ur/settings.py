"""Settings of the ``ur`` driver: the manifest's driver options plus ``--driver-opt`` overrides.

Every option arrives as a string (``--driver-opt``) or a JSON scalar (the manifest); lists are
comma-separated (``home_q=0,-1.57,1.57,-1.57,-1.57,0``). Bad settings are refused before
anything connects, in one line naming the option (a ``ValueError``, which the CLI prints).
See docs/drivers.md for the table of options.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

Backend = Literal["real", "twin"]
SIX = 6


def _floats(v: Any, n: int | None, name: str) -> Any:
    if isinstance(v, str):
        parts = [p for p in v.replace(";", ",").split(",") if p.strip()]
        try:
            v = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"{name} must be comma-separated numbers, got {v!r}") from None
    if n is not None and isinstance(v, list | tuple) and len(v) != n:
        raise ValueError(f"{name} needs {n} numbers, got {len(v)}")
    return v


class URSettings(BaseModel):
    """All options of the ``ur`` driver (units in the field docs)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Backend = "real"
    """``real`` (default) or ``twin``: the default backend of every part."""
    arm: Literal["rtde", "twin"] | None = None
    """Arm backend (default: rtde when backend=real)."""
    hand: Literal["robotiq", "serial", "manual", "twin"] | None = None
    """Hand backend (default: robotiq when backend=real)."""
    camera: Literal["realsense", "k4a", "opencv", "twin"] | None = None
    """Camera backend (default: realsense when backend=real)."""
    mic: Literal["sounddevice", "twin"] | None = None
    """Microphone backend (default: sounddevice when backend=real)."""
    host: str = "192.168.1.10"
    """Controller address (RTDE on port 30004, gripper socket on 63352)."""
    model: Literal["ur5", "ur5e"] = "ur5"
    """Arm model (DH parameters, state rate)."""
    connect_timeout: float = Field(3.0, gt=0, le=10)
    """Seconds to wait for each part to connect."""
    move_speed: float = Field(1.0, gt=0)
    """Joint speed of pick / place / home moves, rad/s."""
    move_acceleration: float = Field(1.4, gt=0)
    """Joint acceleration of those moves, rad/s^2."""
    joint_lower: list[float] = Field(default_factory=lambda: [-2 * math.pi] * SIX)
    """Lowest joint angles, rad (6 numbers)."""
    joint_upper: list[float] = Field(default_factory=lambda: [2 * math.pi] * SIX)
    """Highest joint angles, rad (6 numbers)."""
    workspace: list[float] = Field(default_factory=lambda: [-0.3, 1.0, -0.7, 0.7, 0.0, 0.9])
    """Box the TCP and flange stay in: x_min,x_max,y_min,y_max,z_min,z_max, m (base frame)."""
    tcp_speed_limit: float = Field(1.5, gt=0)
    """Peak TCP speed of any motion, m/s (the pendant's default tool speed limit)."""
    tool_z: float = Field(0.15, ge=0, le=0.5)
    """TCP offset along the flange axis, m (hand length to the grasp point)."""
    table_z: float = 0.0
    """Table top height in the base frame, m."""
    approach: float = Field(0.10, gt=0)
    """Height above a bottle's top to approach from, m."""
    grasp_depth: float = Field(0.03, ge=0)
    """How far below a bottle's top the fingers close, m."""
    lift: float = Field(0.15, gt=0)
    """Height above the picked bottle's top to lift to, m."""
    drop_height: float = Field(0.12, gt=0)
    """Height above a bowl's rim at which the bottle is released, m."""
    grip_force: float = Field(0.6, ge=0, le=1)
    """Closing force, fraction of the hand's maximum."""
    home_q: list[float] | None = None
    """Home joints, rad (default: TCP 0.15, -0.30, 0.35 m, tool down, out of the camera's view)."""
    listen_q: list[float] | None = None
    """Joints where the actions are performed, rad (default: TCP 0.45, 0, 0.40 m, tool
    horizontal pointing away from the base)."""
    lead_in: float = Field(0.08, ge=0, le=0.5)
    """Recording before the motion starts, s."""
    robotiq_port: int = 63352
    """Gripper socket port on the controller."""
    serial_port: str = "/dev/ttyUSB0"
    """hand=serial: the port."""
    serial_baud: int = 115200
    """hand=serial: baud rate."""
    hand_timeout: float = Field(5.0, gt=0)
    """Seconds a hand command may take (manual: the operator's answer, x24)."""
    camera_serial: str | None = None
    """camera=realsense: the serial to open (default: the first found)."""
    camera_index: str = "0"
    """camera=opencv: VideoCapture index or URL; camera=k4a: device number."""
    mic_device: str | None = None
    """mic=sounddevice: input device name or index (default: the system's)."""
    mic_channels: int = Field(1, ge=1, le=8)
    """Channels to record (averaged to mono)."""
    fault: str | None = None
    """Twin fault injection KIND:N[,KIND:N] (see faults.py)."""
    dry_run: bool = False
    """Print every planned motion (the arm on its twin)."""
    preset: str = "lab"
    """Twin microphone: the simulator's sound preset."""
    render: Literal["default", "clean"] = "default"
    """Twin camera: render style."""

    @field_validator("joint_lower", "joint_upper", "home_q", "listen_q", mode="before")
    @classmethod
    def _six(cls, v: Any, info: Any) -> Any:
        return None if v is None else _floats(v, SIX, info.field_name)

    @field_validator("workspace", mode="before")
    @classmethod
    def _box(cls, v: Any) -> Any:
        v = _floats(v, 6, "workspace")
        if isinstance(v, list) and not (v[0] < v[1] and v[2] < v[3] and v[4] < v[5]):
            raise ValueError("workspace must be x_min,x_max,y_min,y_max,z_min,z_max with min < max")
        return v

    @field_validator("fault")
    @classmethod
    def _fault(cls, v: str | None) -> str | None:
        from avgcli.drivers.ur.faults import parse_faults

        if v:
            parse_faults(v)
        return v

    @field_validator("preset")
    @classmethod
    def _preset(cls, v: str) -> str:
        from avgcli.drivers.sim.sound import PRESETS

        if v not in PRESETS:
            raise ValueError(f"choose one of {', '.join(PRESETS)}")
        return v

    def part(self, name: str) -> str:
        """The backend of part ``name`` (arm, hand, camera, mic)."""
        chosen = getattr(self, name)
        if chosen is not None:
            return str(chosen)
        if self.backend == "twin" or (name == "arm" and self.dry_run):
            return "twin"
        return {"arm": "rtde", "hand": "robotiq", "camera": "realsense", "mic": "sounddevice"}[name]


def parse_settings(options: dict[str, Any]) -> URSettings:
    """Validate driver options. Raises ``ValueError`` with one line naming the option."""
    try:
        s = URSettings.model_validate(dict(options))
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "options"
        if err["type"] == "extra_forbidden":
            known = ", ".join(URSettings.model_fields)
            raise ValueError(f"unknown option {loc!r}; the ur driver knows: {known}") from None
        msg = str(err["msg"]).removeprefix("Value error, ")
        raise ValueError(f"{loc}={options.get(loc)!r}: {msg}") from None
    if any(lo >= hi for lo, hi in zip(s.joint_lower, s.joint_upper, strict=True)):
        raise ValueError("joint_lower must be below joint_upper for every joint")
    if s.fault and s.part("arm") != "twin":
        raise ValueError("fault= works on the arm twin only (add arm=twin or backend=twin)")
    return s
