"""The microphone part of the ``ur`` driver: records exactly the span of one action.

The driver starts the microphone, then the motion, and stamps both on the arm's clock
(:class:`ExecutedMotion`), so a clip's ``motion_start`` / ``motion_end`` are known.

Backends (``--driver-opt mic=...``):

* ``sounddevice``: PortAudio through sounddevice, imported lazily (without Debian's
  ``libportaudio2`` it says so in one line). ``find()`` lists input devices and rates.
* ``twin``: the simulator's sound model (:func:`avgcli.drivers.sim.sound.synthesize_take`)
  driven by the wrist speed the arm twin REPORTED while it moved, resampled to the clip: a
  slower or shorter motion sounds different.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from avgcli.drivers.base import DriverError, DriverTimeout
from avgcli.drivers.ur.arm import ArmState
from avgcli.drivers.ur.twin import HeldBottle

CLIP_LEVEL = 0.999  # |x| at or above this counts as clipped
NOISE_FLOOR_DBFS = -70.0


@dataclass(frozen=True)
class ExecutedMotion:
    """What the arm did during one clip.

    Attributes:
        action: its name. joint: 0-based index of the wrist joint that moved.
        clip_t0: arm-clock time (s) at which the microphone started.
        states: the arm's reported states while it moved.
        duration_s: the clip's length, s.
        angular_velocity, angular_acceleration: what the action commanded (rad/s, rad/s^2).
    """

    action: str
    joint: int
    clip_t0: float
    states: list[ArmState]
    duration_s: float
    angular_velocity: float = 3.14
    angular_acceleration: float = 8.0

    def wrist_speed(self) -> tuple[np.ndarray, np.ndarray]:
        """Clip-clock times (s) and the joint's reported signed speed (rad/s), ``(k,)`` each."""
        if not self.states:
            return np.zeros(0), np.zeros(0)
        t = np.array([s.t for s in self.states]) - self.clip_t0
        w = np.array([s.qd[self.joint] for s in self.states])
        return t, w

    def on_samples(self, sample_rate: int) -> np.ndarray:
        """The signed wrist speed on the clip's samples, rad/s, ``(round(duration * rate),)``
        (linear between reported states, 0 outside the motion)."""
        n = round(self.duration_s * sample_rate)
        t, w = self.wrist_speed()
        if t.size == 0:
            return np.zeros(n)
        return np.interp(np.arange(n) / sample_rate, t, w, left=0.0, right=0.0)


def level_dbfs(x: np.ndarray) -> float:
    """RMS level of ``x`` (full scale 1.0) in dBFS; -inf for silence."""
    rms = float(np.sqrt(np.mean(np.square(x, dtype=np.float64)))) if x.size else 0.0
    return 20.0 * np.log10(rms) if rms > 0 else float("-inf")


def clip_warnings(x: np.ndarray) -> list[str]:
    """``"clipped"`` when samples reach full scale, ``"noise floor"`` when the clip is near
    silent (below -70 dBFS RMS)."""
    out = []
    if x.size and float(np.max(np.abs(x))) >= CLIP_LEVEL:
        out.append("clipped")
    if level_dbfs(x) < NOISE_FLOOR_DBFS:
        out.append("noise floor")
    return out


class Mic(abc.ABC):
    kind = "mic"

    def connect(self, timeout: float) -> None:  # noqa: B027 - optional for a backend
        """Open the device."""

    def disconnect(self) -> None:  # noqa: B027
        """Release; must not raise."""

    @abc.abstractmethod
    def start(self, duration_s: float, sample_rate: int) -> None:
        """Begin recording ``duration_s`` s at ``sample_rate`` Hz (returns at once)."""

    @abc.abstractmethod
    def finish(
        self, timeout: float, executed: ExecutedMotion, bottle: HeldBottle | None
    ) -> np.ndarray:
        """The recording, float32 ``(n,)`` in [-1, 1]; waits at most ``timeout`` s."""

    def abort(self) -> None:  # noqa: B027 - optional for a backend
        """Stop a recording that will not be finished (a fault mid-action); never raises."""

    @staticmethod
    def find() -> list[dict[str, Any]]:
        return []


class TwinMic(Mic):
    """Synthesizes the clip from the executed wrist motion and the held bottle."""

    kind = "twin"

    def __init__(self, preset: str = "lab") -> None:
        self.preset = preset
        self._spec: tuple[float, int] | None = None

    def start(self, duration_s: float, sample_rate: int) -> None:
        self._spec = (duration_s, sample_rate)

    def finish(
        self, timeout: float, executed: ExecutedMotion, bottle: HeldBottle | None
    ) -> np.ndarray:
        from avgcli.drivers.sim.sound import synthesize_take
        from avgcli.seeding import stable_seed

        if self._spec is None:
            raise DriverError("ur twin: microphone finish() without start()")
        duration, fs = self._spec
        self._spec = None
        n = round(duration * fs)
        if bottle is None:  # an empty hand: only the room
            rng = np.random.default_rng(0)
            return (1e-3 * rng.standard_normal(n)).astype(np.float32)
        count = bottle.performed.get(executed.action, 0)
        bottle.performed[executed.action] = count + 1
        rng = np.random.default_rng(stable_seed(bottle.seed, executed.action, count))
        # Excitation is relative to the commanded speed: a slower executed motion is quieter.
        return synthesize_take(
            bottle.contents, executed.action, bottle.fill, duration_s=duration, sample_rate=fs,
            angular_velocity=executed.angular_velocity,
            angular_acceleration=executed.angular_acceleration, preset=self.preset, rng=rng,
            wrist_omega=executed.on_samples(fs),
        )


def _sounddevice() -> Any:
    try:
        import sounddevice as sd
    except ImportError as e:
        raise DriverError(
            "ur: mic=sounddevice needs the sounddevice package; run: pip install -e '.[ur]'"
        ) from e
    except OSError as e:  # "PortAudio library not found"
        raise DriverError(
            f"ur: sounddevice cannot load PortAudio ({e}); install it: apt-get install "
            "libportaudio2"
        ) from e
    return sd


class SoundDeviceMic(Mic):
    """A microphone through sounddevice (PortAudio). ``device``: a name or index."""

    kind = "sounddevice"

    def __init__(self, device: str | int | None = None, channels: int = 1,
                 sd_module: Any = None) -> None:
        self.device, self.channels = device, channels
        self._sd = sd_module
        self._rec: np.ndarray | None = None
        self._end = 0.0

    def connect(self, timeout: float) -> None:
        sd = self._sd = self._sd or _sounddevice()
        try:
            sd.check_input_settings(device=self.device, channels=self.channels)
        except Exception as e:  # PortAudioError, ValueError: name the device
            raise DriverError(f"ur: microphone {self.device!r} cannot record: {e}") from e

    @staticmethod
    def find() -> list[dict[str, Any]]:
        try:
            sd = _sounddevice()
        except DriverError:
            return []
        out = []
        for i, d in enumerate(sd.query_devices()):
            if d.get("max_input_channels", 0) > 0:
                out.append({"backend": "sounddevice", "index": i, "name": d["name"],
                            "channels": d["max_input_channels"],
                            "rate": d.get("default_samplerate")})
        return out

    def start(self, duration_s: float, sample_rate: int) -> None:
        sd = self._sd or _sounddevice()
        n = round(duration_s * sample_rate)
        self._rec = sd.rec(n, samplerate=sample_rate, channels=self.channels,
                           device=self.device, dtype="float32", blocking=False)
        self._end = time.monotonic() + duration_s

    def finish(
        self, timeout: float, executed: ExecutedMotion, bottle: HeldBottle | None
    ) -> np.ndarray:
        sd = self._sd
        if self._rec is None or sd is None:
            raise DriverError("ur: microphone finish() without start()")
        deadline = max(self._end, time.monotonic()) + timeout
        stream = sd.get_stream()
        while stream.active:
            if time.monotonic() > deadline:
                sd.stop()
                raise DriverTimeout(f"ur: the microphone did not finish within {timeout:g} s")
            time.sleep(0.01)
        rec, self._rec = self._rec, None
        x = np.asarray(rec, dtype=np.float32)
        return x.mean(axis=1) if x.ndim == 2 else x

    def abort(self) -> None:
        self._rec = None
        try:
            if self._sd is not None:
                self._sd.stop()
        except Exception:  # the stream may already be gone
            pass

    def level(self, seconds: float, sample_rate: int) -> float:
        """dBFS over ``seconds`` of room sound (for ``avg drivers --check``)."""
        sd = self._sd or _sounddevice()
        x = sd.rec(round(seconds * sample_rate), samplerate=sample_rate,
                   channels=self.channels, device=self.device, dtype="float32", blocking=True)
        return level_dbfs(np.asarray(x, dtype=np.float32))
