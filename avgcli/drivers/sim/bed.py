"""How a wrist motion drives a bottle's contents: one granular-bed model for all four actions.

The contents are a *bed* of grains lying in the bottle. Whatever action the wrist performs,
the same mechanics decide how much sound the bed makes; only the rig's geometry (which joint
turns, how far the bottle sits from its axis, which way gravity points) and the executed
motion differ between actions:

* **Inertial and gravity drive.** In the bottle's frame the bed feels gravity and the frame's
  acceleration. Along the bed's track (across the bottle, along it, or around its wall) the
  drive is ``a(t) = -alpha(t) * r + omega(t)**2 * r_c - g * sin(tilt(t))``, m/s^2, with ``r``
  the lever arm from the turning joint's axis to the bottle (m).
* **Rolling friction.** The bed starts to move when ``|a|`` exceeds ``MU * n`` (``n`` the
  normal load, m/s^2) and slides with that friction (``MU``: rolling resistance of round
  grains, one value for all contents). Sliding dissipates ``MU * n * |u|`` W/kg (``u`` the
  bed's speed relative to the bottle, m/s): a stream of grain contacts, the rustle.
* **Wall impacts.** At the end of its track the bed hits the wall with speed ``|u|`` and
  rebounds with restitution ``RESTITUTION``; the impact releases ``(1 - e^2) u^2 / 2`` J/kg
  as a pulse of power that decays over ``COOLING_S``: the grains rattle on after the impact.
* **Avalanches (roll).** Turned about its own axis, the bottle lifts the bed along its wall
  (a rotating drum in the rolling regime, Froude number ``omega^2 R / g`` about 0.02): the
  wall does work ``g * R * |omega| * sin(repose)`` W/kg on the bed, and the bed's surface
  avalanches it away at the same rate.

The dissipated power ``P(t)`` (W/kg) becomes the PhISEM shake energy as
``excitation = clip(sqrt(P / P_REF), 0, 1)``: the amplitude of a grain collision grows with
its speed, the square root of its energy. ``P_REF`` is one constant for every action.

The geometry (:data:`GEOMETRY`) follows the ``ur`` driver's joint choice (docs/drivers.md):
yaw turns wrist 2, pitch and shake wrist 1, roll wrist 3, with the bottle held on the tool
axis ``BOTTLE_OFFSET_M`` beyond the flange. Everything is computed from the executed angular
velocity, so a motion that cannot reach its speed (a shake at 8 rad/s^2) drives the bed less.

Sources: rolling-regime drum mechanics (Mellmann, *Powder Technology* 118, 2001); rolling
resistance of spheres (about 0.05-0.15 on smooth plastic); UR5e DH parameters
(``../shared/notes/rig.md``). The constants are estimates, see docs/sim.md (Doubts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

G = 9.81  # m/s^2
MU = 0.12  # rolling resistance of the bed (dimensionless)
RESTITUTION = 0.3  # grains on a plastic wall
REPOSE_RAD = 0.52  # dynamic angle of repose in a turning drum (30 degrees)
COOLING_S = 0.035  # after a wall impact the grains rattle on, cooling over this long, s
MIN_IMPACT_M_S = 0.02  # slower arrivals at the wall are resting contact, not impacts
P_REF = 2.0  # W/kg: dissipated power that drives the bed fully (excitation 1)
BOTTLE_RADIUS_M = 0.02
BOTTLE_LENGTH_M = 0.07  # inner length of the bed's axial track
BOTTLE_OFFSET_M = 0.15  # bottle centre beyond the tool flange, on the tool axis
STEP_S = 0.001  # the bed is integrated on a 1-kHz grid


@dataclass(frozen=True)
class Geometry:
    """Where the bed moves for one action.

    Attributes
    ----------
    joint : str
        The turning joint (as the ``ur`` driver assigns it).
    track : str
        ``"across"`` (horizontal, across the bottle), ``"along"`` (the bottle's axis, tilted by
        the motion) or ``"around"`` (the wall, turned about the bottle's own axis).
    lever_m : float
        Distance from the joint's axis to the bottle's centre, m.
    """

    joint: str
    track: str
    lever_m: float


#: UR5e: wrist 2 -> flange 0.0996 m (d6); wrist 1 -> wrist 2 0.0997 m (d5), at right angles.
GEOMETRY: dict[str, Geometry] = {
    "yaw": Geometry("wrist 2", "across", 0.0996 + BOTTLE_OFFSET_M),
    "pitch": Geometry("wrist 1", "along", float(np.hypot(0.0997, 0.0996 + BOTTLE_OFFSET_M))),
    "shake": Geometry("wrist 1", "along", float(np.hypot(0.0997, 0.0996 + BOTTLE_OFFSET_M))),
    "roll": Geometry("wrist 3", "around", BOTTLE_RADIUS_M),
}


@dataclass(frozen=True)
class BedMotion:
    """The bed's response on the 1-kHz grid.

    Attributes
    ----------
    power : np.ndarray [shape=(m,), dtype=float64]
        Dissipated power (sliding + impacts + avalanches), W/kg.
    impacts : np.ndarray [shape=(k,), dtype=int64]
        Grid steps of the wall impacts.
    impact_speed : np.ndarray [shape=(k,), dtype=float64]
        Their speeds, m/s.
    """

    power: np.ndarray
    impacts: np.ndarray
    impact_speed: np.ndarray


def _slide(a: np.ndarray, normal: np.ndarray, length: float, mu: float) -> BedMotion:
    """Integrate a bed on a straight track of ``length`` m under drive ``a`` (m/s^2)."""
    m = a.size
    power = np.zeros(m)
    hits: list[int] = []
    speeds: list[float] = []
    x, u = 0.5 * length, 0.0
    dt = STEP_S
    for i in range(m):
        ai, fi = float(a[i]), mu * max(float(normal[i]), 0.0)
        at_wall = (x <= 0.0 and ai < 0.0) or (x >= length and ai > 0.0)
        if u == 0.0:
            if abs(ai) <= fi or at_wall:
                continue  # held by friction, or pressed against the wall
            u = (ai - np.copysign(fi, ai)) * dt
        else:
            un = u + (ai - np.copysign(fi, u)) * dt
            u = 0.0 if un * u <= 0.0 else un  # friction stops it, never reverses it
        power[i] += fi * abs(u)
        x += u * dt
        if x <= 0.0 or x >= length:
            x = min(max(x, 0.0), length)
            if abs(u) >= MIN_IMPACT_M_S:
                hits.append(i)
                speeds.append(abs(u))
                u = -RESTITUTION * u
            else:
                u = 0.0
    return BedMotion(power, np.asarray(hits, dtype=np.int64), np.asarray(speeds))


def bed_motion(action: str, omega: np.ndarray, angle: np.ndarray, sample_rate: int,
               fill: float = 0.5, repose_jitter: float = 0.0) -> BedMotion:
    """The bed's response to one executed wrist motion.

    Parameters
    ----------
    action : str
        ``"yaw"``, ``"roll"``, ``"pitch"`` or ``"shake"`` (selects :data:`GEOMETRY`).
    omega, angle : np.ndarray [shape=(n,)]
        Signed joint angular velocity (rad/s) and angle from the start (rad) on the clip's
        samples.
    sample_rate : int
        Hz of ``omega`` and ``angle``.
    fill : float in (0, 1)
        Fill fraction: along the bottle the bed has ``BOTTLE_LENGTH_M * (1 - fill)`` to slide.
    repose_jitter : float
        Relative change of the angle of repose for this take (roll).

    Returns
    -------
    BedMotion
        On a grid of ``STEP_S``: ``m = ceil(n / (sample_rate * STEP_S))`` steps.
    """
    geo = GEOMETRY[action]
    hop = max(round(sample_rate * STEP_S), 1)
    w = np.asarray(omega, dtype=np.float64)[::hop]
    th = np.asarray(angle, dtype=np.float64)[::hop]
    alpha = np.gradient(w, STEP_S) if w.size > 1 else np.zeros_like(w)
    r = geo.lever_m
    if geo.track == "across":
        # Turned about a vertical axis: the frame's tangential acceleration pushes the bed
        # across the lying bottle; gravity is the normal load.
        return _slide(-alpha * r, np.full_like(w, G), 2.0 * BOTTLE_RADIUS_M - 0.012, MU)
    if geo.track == "along":
        # Tilted end over end about the middle of the stroke: gravity along the axis, and
        # the centripetal pull towards the far end.
        tilt = th - 0.5 * (th.max() + th.min()) if th.size else th
        a = -G * np.sin(tilt) + w * w * r
        free = BOTTLE_LENGTH_M * float(np.clip(1.0 - fill, 0.05, 0.95))
        return _slide(a, G * np.cos(tilt), free, MU)
    # Around: the wall lifts the bed to the angle of repose, the surface avalanches.
    repose = REPOSE_RAD * max(1.0 + repose_jitter, 0.3)
    power = G * BOTTLE_RADIUS_M * np.abs(w) * np.sin(repose)
    return BedMotion(power, np.zeros(0, dtype=np.int64), np.zeros(0))


def pulse_train(
    index: np.ndarray,
    amplitude: np.ndarray,
    n: int,
    sample_rate: int,
    attack_s: float,
    decay_s: float,
) -> np.ndarray:
    """Smooth attack-decay pulses (difference of two exponentials) at given samples.

    Parameters
    ----------
    index : np.ndarray [shape=(k,), dtype=int]
        Pulse onsets, samples (those outside ``[0, n)`` are dropped).
    amplitude : np.ndarray [shape=(k,)]
        Peak height of each pulse.
    n : int
        Output length, samples.
    sample_rate : int
        Hz.
    attack_s, decay_s : float
        Rise and decay time constants, s (``attack_s < decay_s``).

    Returns
    -------
    np.ndarray [shape=(n,), dtype=float64]
        Sum of the pulses; an isolated pulse peaks at its amplitude.
    """
    index = np.asarray(index, dtype=np.int64)
    amplitude = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), index.shape)
    keep = (index >= 0) & (index < n)
    impulses = np.bincount(index[keep], weights=amplitude[keep], minlength=n)[:n]
    ta, td = attack_s * sample_rate, decay_s * sample_rate
    pa, pd = np.exp(-1.0 / ta), np.exp(-1.0 / td)
    # h[m] = pd**m - pa**m peaks at m* = ln(td / ta) ta td / (td - ta): normalise to 1.
    m_peak = np.log(td / ta) * ta * td / (td - ta)
    peak = np.exp(-m_peak / td) - np.exp(-m_peak / ta)
    # 1 / (1 - pd z^-1) - 1 / (1 - pa z^-1) as one second-order filter.
    out = lfilter([0.0, pd - pa], np.convolve([1.0, -pd], [1.0, -pa]), impulses)
    return out / peak


def bed_excitation(
    bed: BedMotion, n: int, sample_rate: int, rng: np.random.Generator,
    fluctuation: np.ndarray | None = None,
) -> np.ndarray:
    """PhISEM shake energy ``clip(sqrt(P / P_REF), 0, 1)`` on the clip's samples.

    Parameters
    ----------
    bed : BedMotion
        From :func:`bed_motion`.
    n : int
        Clip length, samples.
    sample_rate : int
        Hz.
    rng : np.random.Generator
        Draws how each impact's energy spreads (log-normal, sd 0.3: grains do not arrive
        together).
    fluctuation : np.ndarray [shape=(n,)] or None
        Zero-mean unit-variance slow modulation of the continuous power (the bed's surface
        is never quite steady), applied as ``exp(0.2 * fluctuation)``.

    Returns
    -------
    np.ndarray [shape=(n,), dtype=float32]
        In [0, 1]. An impact of speed ``u`` releases ``(1 - e^2) u^2 / 2`` J/kg as a pulse of
        power decaying over ``COOLING_S`` (the grains rattle on after the wall stops them).
    """
    fs = int(sample_rate)
    hop = max(round(fs * STEP_S), 1)
    power = np.repeat(bed.power, hop)[:n]
    if power.size < n:
        power = np.pad(power, (0, n - power.size))
    if fluctuation is not None:
        power = power * np.exp(0.2 * np.asarray(fluctuation, dtype=np.float64))
    if bed.impacts.size:
        energy = 0.5 * (1.0 - RESTITUTION**2) * bed.impact_speed**2
        energy = energy * rng.lognormal(0.0, 0.3, energy.size)
        power = power + pulse_train(bed.impacts * hop, energy / COOLING_S, n, fs, 0.003,
                                    COOLING_S)
    return np.clip(np.sqrt(np.clip(power, 0.0, None) / P_REF), 0.0, 1.0).astype(np.float32)
