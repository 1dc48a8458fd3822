"""Wrist motion profiles of the four sound-making actions.

An action is a sequence of back-and-forth *strokes* of the wrist joint, each a trapezoidal
velocity profile limited by the commanded peak angular velocity (paper: 3.14 rad/s) and
angular acceleration (8 rad/s^2). Besides the kinematics, a profile carries an
``excitation`` in [0, 1]: how strongly the motion drives the bottle contents at each
sample, the PhISEM "shake energy" input of :mod:`avgcli.drivers.sim.sound`. It comes from
one granular-bed model for every action (:mod:`avgcli.drivers.sim.bed`): what makes the
actions sound different is only which joint turns, the bottle's lever arm and the executed
motion:

* ``yaw``   wrist 2, about the vertical axis: the bed slides across the lying bottle.
* ``roll``  wrist 3, about the bottle's own axis: a rotating drum, a steady avalanche.
* ``pitch`` wrist 1, end over end (+-0.7 rad): the bed slides the bottle's length and hits
  its end, hard.
* ``shake`` wrist 1, short strokes that never reach the commanded speed at 8 rad/s^2: more,
  softer end-wall impacts.

Take-to-take variation (stroke amplitude, dwell, lead-in, angle of repose, wobble) comes
from the caller's ``rng``; the same generator state gives the same profile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avgcli.drivers.sim.bed import bed_excitation, bed_motion

ACTIONS: tuple[str, ...] = ("yaw", "roll", "pitch", "shake")


@dataclass(frozen=True)
class ActionKinematics:
    """Nominal stroke pattern of one action.

    Attributes
    ----------
    stroke_rad : float
        Joint travel of one stroke, rad.
    dwell_s : float
        Pause at each reversal, s.
    """

    stroke_rad: float
    dwell_s: float


#: Stroke patterns (a 2-s take holds two yaw or pitch strokes, one long roll turn of
#: ~240 degrees, three shake strokes). Shake uses short strokes: with 8 rad/s^2 a 0.5-rad
#: stroke is a triangular profile of ~0.5 s peaking at ~2.0 rad/s (the acceleration limit
#: rules). A shorter one would tilt the bottle less than the bed's friction angle (bed.py).
KINEMATICS: dict[str, ActionKinematics] = {
    "yaw": ActionKinematics(stroke_rad=1.3, dwell_s=0.03),
    "roll": ActionKinematics(stroke_rad=4.2, dwell_s=0.03),
    "pitch": ActionKinematics(stroke_rad=1.4, dwell_s=0.05),
    "shake": ActionKinematics(stroke_rad=0.5, dwell_s=0.0),
}


@dataclass(frozen=True, eq=False)
class MotionProfile:
    """Per-sample kinematics and excitation of one performed action.

    Attributes
    ----------
    action : str
        ``"yaw"``, ``"roll"``, ``"pitch"`` or ``"shake"``.
    sample_rate : int
        Hz.
    angular_velocity : float
        Commanded peak angular velocity, rad/s.
    angular_acceleration : float
        Commanded acceleration, rad/s^2.
    omega : np.ndarray [shape=(n,), dtype=float32]
        Signed joint angular velocity, rad/s.
    alpha : np.ndarray [shape=(n,), dtype=float32]
        Its time derivative, rad/s^2.
    angle : np.ndarray [shape=(n,), dtype=float32]
        Joint angle relative to the start, rad.
    excitation : np.ndarray [shape=(n,), dtype=float32]
        Energy input to the contents in [0, 1] (PhISEM shake energy; also scales the
        collision rate).
    reversals : np.ndarray [shape=(k,), dtype=int64]
        Sample indices of the first stroke's start and of every stroke's end (velocity
        through zero: where the grains hit the wall).
    start : int
        First moving sample.
    stop : int
        Sample where the last stroke ends.
    """

    action: str
    sample_rate: int
    angular_velocity: float
    angular_acceleration: float
    omega: np.ndarray
    alpha: np.ndarray
    angle: np.ndarray
    excitation: np.ndarray
    reversals: np.ndarray
    start: int
    stop: int

    @property
    def n_samples(self) -> int:
        """Number of samples ``n``."""
        return int(self.omega.shape[0])

    @property
    def speed(self) -> np.ndarray:
        """``|omega| / angular_velocity`` in [0, ~1], float32, shape (n,)."""
        return np.abs(self.omega) / np.float32(max(self.angular_velocity, 1e-6))


def _wobble(n: int, sample_rate: int, rng: np.random.Generator, rate_hz: float) -> np.ndarray:
    """Smooth zero-mean unit-variance random modulation, ~``rate_hz`` changes/s, float32.

    Interpolated on a 32-sample grid and held (2 ms steps at 16 kHz: smooth for an envelope).
    """
    knots = max(int(n / sample_rate * rate_hz) + 2, 2)
    values = rng.standard_normal(knots)
    step = 32
    coarse = np.interp(np.linspace(0.0, knots - 1.0, n // step + 1), np.arange(knots), values)
    return np.repeat(coarse.astype(np.float32), step)[:n]


def _velocity(
    n: int,
    sample_rate: int,
    vmax: float,
    amax: float,
    kin: ActionKinematics,
    rng: np.random.Generator,
    jitter: float,
) -> tuple[np.ndarray, list[int], list[int]]:
    """Trapezoidal strokes: signed velocity (n,), stroke starts and stroke ends (samples)."""
    omega = np.zeros(n)
    starts: list[int] = []
    ends: list[int] = []
    tail = 0.06 * sample_rate
    t = rng.uniform(0.04, 0.12)  # lead-in before the controller moves, s
    sign = 1.0 if rng.random() < 0.5 else -1.0
    # The controller tracks the command within ~1-2 %; grip geometry varies the stroke.
    v = vmax * (1.0 + 0.2 * jitter * rng.standard_normal())
    a = amax * (1.0 + 0.2 * jitter * rng.standard_normal())
    while True:
        travel = kin.stroke_rad * max(1.0 + jitter * rng.standard_normal(), 0.5)
        if travel >= v * v / a:  # trapezoid: ramp, cruise, ramp
            peak, t_ramp = v, v / a
            t_total = 2.0 * t_ramp + travel / v - t_ramp
        else:  # triangle: the acceleration limit never lets it reach v
            peak = np.sqrt(travel * a)
            t_ramp = peak / a
            t_total = 2.0 * t_ramp
        # Strokes start on a sample, so the sampled profile keeps |d omega / dt| <= a.
        i0 = round(t * sample_rate)
        t = i0 / sample_rate
        i1 = i0 + int(np.ceil(t_total * sample_rate))
        if i0 >= n or (starts and i1 > n - tail):
            break
        tt = np.arange(min(i1, n) - i0) / sample_rate
        omega[i0 : i0 + tt.size] = sign * np.clip(
            np.minimum(a * tt, a * (t_total - tt)), 0.0, peak
        )
        starts.append(i0)
        ends.append(min(i1, n - 1))
        dwell = kin.dwell_s * max(1.0 + 2.0 * jitter * rng.standard_normal(), 0.0)
        t += t_total + dwell
        sign = -sign
    return omega, starts, ends


def strokes_of(omega: np.ndarray, rest: float = 1e-3) -> tuple[list[int], list[int]]:
    """Strokes of a velocity trace: first and last sample of every run of one sign.

    Parameters
    ----------
    omega : np.ndarray [shape=(n,)]
        Signed angular velocity, rad/s.
    rest : float
        Speeds at or below this are at rest, rad/s.
    """
    sign = np.sign(np.where(np.abs(omega) > rest, omega, 0.0))
    starts: list[int] = []
    ends: list[int] = []
    prev = 0.0
    for i, s in enumerate(sign):
        if s != prev:
            if prev != 0.0:
                ends.append(i - 1)
            if s != 0.0:
                starts.append(i)
            prev = s
    if prev != 0.0:
        ends.append(len(sign) - 1)
    return starts, ends


def motion_profile(
    action: str,
    duration_s: float,
    angular_velocity: float,
    angular_acceleration: float,
    sample_rate: int,
    rng: np.random.Generator,
    *,
    timing_jitter: float = 0.06,
    omega: np.ndarray | None = None,
    fill: float = 0.5,
) -> MotionProfile:
    """The wrist motion of one take and the excitation it gives the bottle's contents.

    Parameters
    ----------
    action : str
        ``"yaw"``, ``"roll"``, ``"pitch"`` or ``"shake"``.
    duration_s : float > 0
        Length of the recording, s; strokes are fitted into it (the last one ends before
        the end, leaving the sound to decay).
    angular_velocity : float > 0
        Peak joint angular velocity, rad/s (paper: 3.14).
    angular_acceleration : float > 0
        Ramp acceleration, rad/s^2 (paper: 8).
    sample_rate : int > 0
        Hz.
    rng : np.random.Generator
        Source of the take-to-take timing jitter.
    timing_jitter : float >= 0
        Relative standard deviation of stroke travel and dwell (velocity and acceleration
        vary by a fifth of it); 0 gives the nominal strokes.
    omega : np.ndarray [shape=(round(duration_s * sample_rate),)] or None
        An executed signed wrist angular velocity, rad/s, on the clip's samples (a robot's
        reported joint speed, resampled): used instead of the drawn strokes, which are then
        the runs of one sign (:func:`strokes_of`). None draws them (the simulator).
    fill : float in (0, 1)
        Fill fraction of the bottle (how far its bed can slide, :func:`bed.bed_motion`).

    Returns
    -------
    MotionProfile
        Arrays of shape ``(round(duration_s * sample_rate),)``, float32.

    Raises
    ------
    ValueError
        On an unknown action or non-positive duration, velocity or acceleration.
    """
    if action not in KINEMATICS:
        raise ValueError(f"unknown action {action!r}; choose one of {', '.join(ACTIONS)}")
    if duration_s <= 0 or angular_velocity <= 0 or angular_acceleration <= 0:
        raise ValueError("duration_s, angular_velocity and angular_acceleration must be > 0")
    fs = int(sample_rate)
    n = round(duration_s * fs)
    jitter = float(timing_jitter)
    if omega is None:
        omega, starts, ends = _velocity(
            n, fs, angular_velocity, angular_acceleration, KINEMATICS[action], rng, jitter
        )
    else:
        omega = np.asarray(omega, dtype=np.float64)
        if omega.shape != (n,):
            raise ValueError(f"omega has shape {omega.shape}; expected ({n},)")
        starts, ends = strokes_of(omega)
    f32 = np.float32
    omega = omega.astype(f32)
    alpha = np.zeros_like(omega)  # backward difference, rad/s^2
    np.subtract(omega[1:], omega[:-1], out=alpha[1:])
    alpha *= f32(fs)
    angle = np.cumsum(omega) * f32(1.0 / fs)
    k = len(starts)
    # Reversals: the first stroke's start and every stroke's end (velocity through zero).
    rev_index = np.asarray([starts[0], *ends] if k else [], dtype=np.int64)
    # One bed model for every action (bed.py): the executed motion and the rig's geometry
    # decide how hard the contents are driven.
    wobble = _wobble(n, fs, rng, rate_hz=4.0)
    bed = bed_motion(action, omega, angle, fs, fill=fill,
                     repose_jitter=3.0 * jitter * rng.standard_normal())
    excitation = bed_excitation(bed, n, fs, rng, fluctuation=wobble)

    return MotionProfile(
        action=action,
        sample_rate=fs,
        angular_velocity=float(angular_velocity),
        angular_acceleration=float(angular_acceleration),
        omega=omega,
        alpha=alpha,
        angle=angle,
        excitation=excitation,
        reversals=rev_index,
        start=starts[0] if k else n,
        stop=ends[-1] if k else n,
    )
