"""The simulator's sound model: what a hand-held bottle sounds like while the robot moves it.

Pipeline of one take (:func:`synthesize_take`):

1. **Take variation** (:class:`SoundPreset`): grain count, drive strength, hardness,
   resonance detune and Q, grip damping, microphone distance/orientation/gain, SNR.
2. **Motion** (:func:`avgcli.drivers.sim.motion.motion_profile`): trapezoidal wrist strokes
   and the excitation they give the contents.
3. **Contents** (by ``ContentModel.kind``):

   * ``granular`` / ``flake``: a vectorised PhISEM model (Cook 1997; STK ``Shakers.cpp``).
     Cook's per-sample loop (energy decay, random collision, sound-level decay, resonator
     bank) becomes array operations: the system energy is a one-pole filter of the motion
     excitation; collisions are a non-homogeneous Poisson process (rate ~ grains x energy)
     drawn by inverse-CDF sampling; the sound level is a one-pole filter of the collision
     impulses; it modulates noise (Cook's ``sndLevel * noise``), which rings through the
     content's resonances (detuned per collision group, STK's ``varyFactor``) and the
     bottle's wall modes. Flakes add a friction rustle.
   * ``liquid``: a Poisson bubble population (van den Doel 2005) with power-law radii,
     Minnaert (1933) pitch, radius-dependent damping and rising pitch; low slosh noise and
     wall slaps of the moving liquid.
   * ``empty``: only the bottle's own modes, excited by grip micro-slips.
4. **Microphone**: distance gain, a random spectral tilt (orientation, hand shadow) and a
   few early reflections from the hand and arm.
5. **Noise** (:mod:`avgcli.drivers.sim.egonoise`): motor/gear ego-noise plus lab background,
   mixed at the take's SNR, ``x + n * ref / rms(n) * 10 ** (-snr / 20)``.
6. **Gain**: a fixed recording gain with a random +- few dB; only clips that would exceed
   full scale are scaled down (loudness stays a cue).

No per-sample Python loops: one 2-s clip at 16 kHz takes a few milliseconds.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import lfilter

from avgcli.drivers.sim.egonoise import ego_noise, nominal_noise_rms, resonator, white_noise
from avgcli.drivers.sim.materials import (
    BOTTLE,
    CONTENTS,
    BottleModel,
    ContentModel,
    LiquidModel,
    bubble_damping,
    minnaert_frequency,
    rescale_decay,
)
from avgcli.drivers.sim.motion import MotionProfile, motion_profile

#: Content RMS (internal units) that the per-content gains are calibrated against: a pill
#: bottle half full, shaken, at the nominal microphone distance, is about 1.
REFERENCE_RMS = 1.0
#: Recording gain from internal units to full scale (a shaken pill bottle peaks near -11 dBFS).
OUTPUT_GAIN = 0.025
#: Nominal microphone distance, m (the mic sits on the wrist, near the hand).
NOMINAL_MIC_DISTANCE_M = 0.1
#: Peak ceiling of the output.
PEAK_CEILING = 0.99


@dataclass(frozen=True)
class SoundPreset:
    """Recording conditions and take-to-take variation (the calibration knobs).

    Attributes
    ----------
    name : str
        Preset key.
    snr_db : float
        Mean SNR of the content sound against ego-noise + background, dB. The noise is
        mixed as ``x + n * ref / rms_n * 10 ** (-snr / 20)`` with
        ``ref = rms(x) ** c * REFERENCE_RMS ** (1 - c)`` (``c = snr_level_coupling``) and
        ``rms_n`` the noise's RMS (see ``noise_follows_motion``).
    snr_jitter_db : float
        Half-width of the uniform SNR jitter, dB (per bottle: the lab's condition during
        a bottle's session).
    snr_level_coupling : float
        ``c`` in 0..1: how the noise follows the content's level. ``c = 1`` is the classic
        per-clip formula (every clip at exactly its SNR); ``c = 0`` (default) an absolute
        noise level, physically right (the arm does not know what the bottle holds):
        ``snr_db`` is then the SNR of a half-full, shaken pill bottle, and quiet contents
        (cicada slough, empty) drown. ``empty`` always uses ``c = 0``.
    noise_follows_motion : bool
        True: ``rms_n`` is the noise RMS of the arm at full speed
        (:func:`~avgcli.drivers.sim.egonoise.nominal_noise_rms`), so the motor's loudness
        follows each action's speed profile. False: ``rms_n = rms(n)`` of the clip.
    ego_noise : bool
        Whether motor/gear noise and lab background are added at all.
    motor_level, background_level : float
        Mix of motor noise and room tone inside the noise (before SNR scaling).
    grain_count_jitter : float
        Standard deviation of ``log`` grain count (the fill is never exactly nominal).
    energy_jitter_db : float
        Standard deviation of the drive strength (grip tightness, pose), dB.
    hardness_jitter : float
        Standard deviation of the hardness (batch, moisture), absolute.
    detune_jitter : float
        Standard deviation of ``log`` resonance frequency per take (grain size/shape).
    decay_jitter : float
        Standard deviation of ``log`` resonance damping ``1 - R`` per take.
    vary_scale : float
        Multiplies each content's ``vary_factor`` (detune between collision groups).
    collision_groups : int
        Collision groups, each with its own detuned resonator bank (>= 1).
    grip_damping_jitter : float
        Standard deviation of ``log`` grip damping of the bottle modes.
    mic_distance_m : tuple[float, float]
        Uniform range of the microphone distance, m (content level ~ 1 / distance).
    mic_gain_jitter_db : float
        Standard deviation of the recording gain, dB (per bottle/session).
    tilt_jitter_db : float
        Standard deviation of the high-shelf gain above ~1.5 kHz, dB (hand shadow, mic
        orientation; 80 % of the variance per bottle, 20 % per action).
    reflections : int
        Early reflections (hand, arm) added to the content sound.
    reflection_gain : float
        Upper bound of each reflection's gain.
    timing_jitter : float
        Relative jitter of stroke travel and timing (see ``motion_profile``).
    mic_noise_dbfs : float
        Microphone self-noise, dBFS RMS (always present).
    output_gain_db : float
        Extra recording gain, dB.
    """

    name: str
    snr_db: float = 6.0
    snr_jitter_db: float = 5.0
    snr_level_coupling: float = 0.0
    noise_follows_motion: bool = True
    ego_noise: bool = True
    motor_level: float = 1.0
    background_level: float = 0.6
    grain_count_jitter: float = 0.3
    energy_jitter_db: float = 4.0
    hardness_jitter: float = 0.18
    detune_jitter: float = 0.18
    decay_jitter: float = 0.4
    vary_scale: float = 1.0
    collision_groups: int = 2
    grip_damping_jitter: float = 0.4
    mic_distance_m: tuple[float, float] = (0.06, 0.15)
    mic_gain_jitter_db: float = 3.0
    tilt_jitter_db: float = 5.0
    reflections: int = 3
    reflection_gain: float = 0.3
    timing_jitter: float = 0.06
    mic_noise_dbfs: float = -75.0
    output_gain_db: float = 0.0


PRESETS: dict[str, SoundPreset] = {
    # A realistic lab: motors, gears and fans, varying takes (the default). Calibrated so
    # that the paper's method lands near the paper's Table I (docs/sim.md, "Calibration"):
    # loud ego-noise (mean SNR -2 dB) and a third of the default per-bottle jitter.
    "lab": SoundPreset(
        name="lab",
        snr_db=-2.0,
        grain_count_jitter=0.1,
        hardness_jitter=0.06,
        detune_jitter=0.06,
        decay_jitter=0.13,
        grip_damping_jitter=0.13,
    ),
    # The same lab on a quiet day / a better microphone placement.
    "quiet_lab": SoundPreset(name="quiet_lab", snr_db=20.0, snr_jitter_db=4.0),
    # No ego-noise, little variation: an upper bound for the classifier.
    "clean": SoundPreset(
        name="clean",
        ego_noise=False,
        snr_jitter_db=0.0,
        grain_count_jitter=0.08,
        energy_jitter_db=0.5,
        hardness_jitter=0.02,
        detune_jitter=0.01,
        decay_jitter=0.05,
        vary_scale=0.5,
        grip_damping_jitter=0.1,
        mic_distance_m=(0.095, 0.105),
        mic_gain_jitter_db=0.3,
        tilt_jitter_db=0.3,
        reflections=0,
        timing_jitter=0.02,
        mic_noise_dbfs=-90.0,
    ),
}


@dataclass(frozen=True)
class TakeVariation:
    """The randomly drawn physical state of one take (see :func:`draw_variation`).

    The first group belongs to the filled, grasped bottle and is shared by all actions
    performed on it; ``energy_scale`` changes from action to action.

    Attributes
    ----------
    count_scale : float
        Multiplies the grain count (the fill is never exactly nominal). Per bottle.
    hardness : float
        Hardness of this bottle's contents (batch, moisture), 0..1. Per bottle.
    detune : np.ndarray [shape=(k,)]
        Frequency factors of the content's resonances (grain size/shape). Per bottle.
    damping : np.ndarray [shape=(k,)]
        Factors on the resonances' damping (as exponents on R). Per bottle.
    bottle_detune : np.ndarray [shape=(m,)]
        Frequency factors of the bottle modes (manufacturing tolerance). Per bottle.
    grip_damping : float
        Extra damping of the bottle modes by the grasp. Per bottle.
    mic_distance_m : float
        Distance from the bottle to the wrist microphone (where it sits in the hand), m.
        Per bottle.
    snr_offset_db : float
        Offset from the preset's SNR (the lab's condition during this bottle's session).
        Per bottle.
    mic_gain_db : float
        Recording gain offset of the session. Per bottle.
    tilt_db : float
        High-shelf gain above ~1.5 kHz from the hand's shadow and the mic's orientation:
        a per-bottle part plus a smaller per-action part.
    energy_scale : float
        Multiplies the motion excitation (how vigorously this action moves the grains).
        Per action.
    """

    count_scale: float
    hardness: float
    detune: np.ndarray
    damping: np.ndarray
    bottle_detune: np.ndarray
    grip_damping: float
    mic_distance_m: float
    snr_offset_db: float
    mic_gain_db: float
    tilt_db: float
    energy_scale: float


def bottle_state_seed(content: str, fill: float) -> int:
    """Seed of a filled bottle's physical state, from its content and exact fill.

    The four actions performed on one bottle are four calls of :func:`synthesize_take`
    with independent generators but the same ``(content, fill)``; deriving the bottle's
    state from them keeps it the same across those actions (as for a real bottle).

    Parameters
    ----------
    content : str
    fill : float

    Returns
    -------
    int
        A 32-bit seed.
    """
    return zlib.crc32(f"{content}:{float(fill)!r}".encode())


def draw_variation(
    model: ContentModel,
    preset: SoundPreset,
    bottle_rng: np.random.Generator,
    take_rng: np.random.Generator,
    bottle: BottleModel = BOTTLE,
) -> TakeVariation:
    """Draw the variation of one take: the bottle's state and the action's vigour.

    Parameters
    ----------
    model : ContentModel
        Nominal contents.
    preset : SoundPreset
        Jitter magnitudes.
    bottle_rng : np.random.Generator
        Source of the per-bottle state (see :func:`bottle_state_seed`).
    take_rng : np.random.Generator
        Source of the per-action variation.
    bottle : BottleModel
        The bottle.

    Returns
    -------
    TakeVariation
    """
    rng = bottle_rng
    k = len(model.resonances_hz)
    m = len(bottle.modes_hz)
    hardness = float(
        np.clip(model.hardness + preset.hardness_jitter * rng.standard_normal(), 0.02, 1.0)
    )
    # Harder (drier) grains ring longer: the damping follows the hardness offset.
    damping = np.exp(
        preset.decay_jitter * rng.standard_normal(k) - 1.5 * (hardness - model.hardness)
    )
    lo, hi = sorted(preset.mic_distance_m)
    return TakeVariation(
        count_scale=float(np.exp(preset.grain_count_jitter * rng.standard_normal())),
        hardness=hardness,
        detune=np.exp(preset.detune_jitter * rng.standard_normal(k)),
        damping=damping,
        bottle_detune=np.exp(0.2 * preset.detune_jitter * rng.standard_normal(m)),
        grip_damping=float(
            bottle.grip_damping * np.exp(preset.grip_damping_jitter * rng.standard_normal())
        ),
        mic_distance_m=float(rng.uniform(lo, hi)),
        snr_offset_db=float(preset.snr_jitter_db * rng.uniform(-1.0, 1.0)),
        mic_gain_db=float(preset.mic_gain_jitter_db * rng.standard_normal()),
        tilt_db=float(
            preset.tilt_jitter_db * (rng.standard_normal() + 0.5 * take_rng.standard_normal())
            / np.sqrt(1.25)
        ),
        energy_scale=float(
            10.0 ** (preset.energy_jitter_db * take_rng.standard_normal() / 20.0)
        ),
    )


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def _one_pole(x: np.ndarray, pole: float, axis: int = -1) -> np.ndarray:
    """``y[n] = (1 - p) x[n] + p y[n-1]``: unit-DC-gain leaky integrator / low-pass."""
    return lfilter([1.0 - pole], [1.0, -pole], x, axis=axis)


def _lowpass_pole(cutoff_hz: float, sample_rate: int) -> float:
    return float(np.exp(-2.0 * np.pi * min(cutoff_hz, 0.45 * sample_rate) / sample_rate))


def impact_noise(
    rng: np.random.Generator, n: int, hardness: float, sample_rate: int
) -> np.ndarray:
    """White noise low-passed by the contact time of an impact: the excitation carrier.

    Parameters
    ----------
    rng : np.random.Generator
    n : int
        Length, samples.
    hardness : float
        0..1; cutoff ``400 * 20 ** hardness`` Hz (0.2: ~730 Hz, 0.9: ~6.6 kHz), two
        cascaded one-pole sections (12 dB/octave).
    sample_rate : int
        Hz.

    Returns
    -------
    np.ndarray [shape=(n,), dtype=float64]
        Unit-variance noise.
    """
    p = _lowpass_pole(400.0 * 20.0**hardness, sample_rate)
    # (1 - p)^2 / (1 - p z^-1)^2 has noise gain (1 - p)^4 (1 + p^2) / (1 - p^2)^3.
    gain = np.sqrt((1.0 - p * p) ** 3 / ((1.0 - p) ** 4 * (1.0 + p * p)))
    return lfilter([(1.0 - p) ** 2 * gain], [1.0, -2.0 * p, p * p], white_noise(rng, n))


def resonator_bank(
    x: np.ndarray,
    freqs_hz: np.ndarray,
    radii: np.ndarray,
    gains: np.ndarray,
    sample_rate: int,
) -> np.ndarray:
    """Parallel two-pole resonators (PhISEM step 4), each of unit noise gain.

    Same result as summing :func:`avgcli.drivers.sim.egonoise.resonator` outputs, computed
    as a single IIR filter of order ``2k`` (partial fractions put together). Each
    resonator's zeros at DC and Nyquist, ``(1 - z^-2)``, are STK's final (1, 0, -1)
    equaliser (PhISEM step 5) folded into the bank.

    Parameters
    ----------
    x : np.ndarray [shape=(n,)]
        Excitation.
    freqs_hz : np.ndarray [shape=(k,)]
        Centre frequencies, Hz; those above 0.45 ``sample_rate`` are skipped.
    radii : np.ndarray [shape=(k,)]
        Pole radii at ``sample_rate``.
    gains : np.ndarray [shape=(k,)]
        Output gains.
    sample_rate : int
        Hz.

    Returns
    -------
    np.ndarray [shape=(n,), dtype=float64]
        Sum of the resonator outputs.
    """
    # Sum of H_i = g_i (1 - z^-2) / A_i(z) as one IIR: one lfilter call instead of k.
    num = np.zeros(1)
    den = np.ones(1)
    for f, r, g in zip(freqs_hz, radii, gains, strict=True):
        if not (20.0 < f < 0.45 * sample_rate and g != 0.0):
            continue
        r = float(min(r, 0.99995))
        a_i = np.array([1.0, -2.0 * r * np.cos(2.0 * np.pi * f / sample_rate), r * r])
        b_i = g * np.sqrt((1.0 - r * r) / 2.0) * np.array([1.0, 0.0, -1.0])
        num = np.asarray(np.polyadd(np.convolve(num, a_i), np.convolve(b_i, den)), float)
        den = np.convolve(den, a_i)
    if den.size == 1:
        return np.zeros(x.shape[-1])
    return lfilter(num, den, x, axis=-1)


def collision_times(rate: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Draw a non-homogeneous Poisson process by inverse-CDF sampling.

    The event count is Poisson with mean ``sum(rate)``; the events are uniform in the
    "operational time" ``cumsum(rate)`` and mapped back through it.

    Parameters
    ----------
    rate : np.ndarray [shape=(n,)]
        Expected events per sample (>= 0).
    rng : np.random.Generator

    Returns
    -------
    np.ndarray [shape=(k,), dtype=int64]
        Sorted sample indices of the events (repeats allowed: several per sample).
    """
    cum = np.cumsum(rate, dtype=np.float64)
    total = float(cum[-1]) if cum.size else 0.0
    if total <= 0.0:
        return np.zeros(0, dtype=np.int64)
    u = np.sort(rng.random(int(rng.poisson(total)))) * total
    # np.interp walks sorted queries in linear time (a binary search would be k log n).
    where = np.ceil(np.interp(u, cum, np.arange(cum.size, dtype=np.float64)))
    return np.clip(where, 0, cum.size - 1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Collisions:
    """Collision events of one take (PhISEM step 2).

    Attributes
    ----------
    index : np.ndarray [shape=(k,), dtype=int64]
        Sample of each collision.
    amplitude : np.ndarray [shape=(k,)]
        Energy it adds to the sound level.
    group : np.ndarray [shape=(k,), dtype=int64]
        Collision group (resonator detuning) of each collision.
    n_grains : float
        Effective number of grains of this take.
    """

    index: np.ndarray
    amplitude: np.ndarray
    group: np.ndarray
    n_grains: float


def system_energy(
    model: ContentModel, profile: MotionProfile, energy_scale: float = 1.0
) -> np.ndarray:
    """PhISEM step 1: the shaking energy, decaying with ``systemDecay``, driven by the motion.

    Parameters
    ----------
    model : ContentModel
    profile : MotionProfile
    energy_scale : float
        Multiplies the excitation (take variation).

    Returns
    -------
    np.ndarray [shape=(n,), dtype=float64]
        Energy in [0, 1] (a leaky integrator of the excitation with unit DC gain).
    """
    decay = float(rescale_decay(model.system_decay, profile.sample_rate))
    drive = np.clip(profile.excitation.astype(np.float64) * energy_scale, 0.0, 1.0)
    return _one_pole(drive, decay)


def grain_collisions(
    model: ContentModel,
    profile: MotionProfile,
    fill: float,
    rng: np.random.Generator,
    *,
    energy: np.ndarray | None = None,
    count_scale: float = 1.0,
    groups: int = 1,
) -> Collisions:
    """PhISEM step 2: when the grains collide and how hard.

    The rate is ``n_grains * collision_rate * mobility * E(t)`` collisions per second with
    ``n_grains ~ fill`` (linearly; ``model.n_grains`` at 50 %) and a ``mobility =
    free_path ** 0.2`` that drops a little as the bottle fills (``free_path = (1 - fill) /
    0.5``); the rate still grows with the fill. An impact's amplitude grows with
    ``sqrt(E * free_path)`` (impact speed after a free flight) and ``mass ** 0.4``, so a
    half-full bottle rattles loudest.

    Parameters
    ----------
    model : ContentModel
    profile : MotionProfile
    fill : float in (0, 1]
        Fill fraction of the bottle.
    rng : np.random.Generator
    energy : np.ndarray [shape=(n,)] or None
        System energy; :func:`system_energy` of the profile when None.
    count_scale : float
        Multiplies the grain count (take variation).
    groups : int
        Number of collision groups to assign the events to at random.

    Returns
    -------
    Collisions
    """
    fs = profile.sample_rate
    e = system_energy(model, profile) if energy is None else energy
    n_grains = max(model.n_grains * fill / 0.5 * count_scale, 1.0)
    free_path = float(np.clip((1.0 - fill) / 0.5, 0.1, 2.0))
    # A fuller bottle: more (and more frequent) contacts, but weaker ones (short flights).
    mobility = free_path**0.2
    rate = n_grains * model.collision_rate * mobility * e / fs
    index = collision_times(rate, rng)
    k = index.size
    impact = (max(model.grain_mass_g, 1e-3) ** 0.4) * (0.3 + 0.7 * model.hardness)
    # The grains' kinetic energies are exponentially distributed (a granular gas), so an
    # impact's amplitude ~ sqrt(energy) is Rayleigh; its mean grows with sqrt(E * free path).
    amplitude = impact * np.sqrt(e[index] * free_path * rng.standard_exponential(k))
    group = rng.integers(0, max(groups, 1), k)
    return Collisions(index=index, amplitude=amplitude, group=group, n_grains=n_grains)


def _impulses(col: Collisions, groups: int, n: int) -> np.ndarray:
    """Collision impulses per group, shape (groups, n)."""
    flat = col.group * n + col.index
    return np.bincount(flat, weights=col.amplitude, minlength=groups * n).reshape(groups, n)


def _hand_slips(
    profile: MotionProfile, bottle: BottleModel, rng: np.random.Generator
) -> np.ndarray:
    """Impulses of the grip's micro-slips on the bottle wall (shape (n,)), any content."""
    # Sparse events: thin a homogeneous process at the peak rate instead of integrating
    # the rate over every sample (rate = hand_rate * (0.7 |alpha| / alpha_max + 0.3 e)).
    n = profile.n_samples
    candidates = rng.integers(0, n, int(rng.poisson(bottle.hand_rate * n / profile.sample_rate)))
    accel = np.minimum(np.abs(profile.alpha[candidates]) / profile.angular_acceleration, 1.0)
    p_keep = 0.7 * accel + 0.3 * profile.excitation[candidates]
    index = candidates[rng.random(candidates.size) < p_keep]
    amp = bottle.hand_gain * np.sqrt(rng.standard_exponential(index.size))
    return np.bincount(index, weights=amp, minlength=n)


def _bottle_modes(
    excitation: np.ndarray,
    bottle: BottleModel,
    var: TakeVariation,
    sample_rate: int,
) -> np.ndarray:
    """Ring the (gripped) bottle's wall modes with an excitation of shape (n,)."""
    radii = rescale_decay(np.asarray(bottle.radii), sample_rate) ** (1.0 + var.grip_damping)
    freqs = np.asarray(bottle.modes_hz) * var.bottle_detune
    return resonator_bank(excitation, freqs, radii, np.asarray(bottle.gains), sample_rate)


def _granular(
    model: ContentModel,
    profile: MotionProfile,
    fill: float,
    var: TakeVariation,
    preset: SoundPreset,
    rng: np.random.Generator,
    bottle: BottleModel,
) -> np.ndarray:
    """PhISEM synthesis of grains and flakes, shape (n,)."""
    fs, n = profile.sample_rate, profile.n_samples
    groups = max(int(preset.collision_groups), 1)
    # Step 1: system energy.
    energy = system_energy(model, profile, var.energy_scale)
    # Step 2: collisions; each adds energy to the sound level of its group.
    col = grain_collisions(
        replace(model, hardness=var.hardness), profile, fill, rng,
        energy=energy, count_scale=var.count_scale, groups=groups,
    )
    # Step 3: sound level decays with soundDecay (the impact's contact time).
    sound_decay = float(rescale_decay(model.sound_decay, fs))
    level = lfilter([1.0], [1.0, -sound_decay], _impulses(col, groups, n), axis=1)
    # Cook's excitation: sound level times noise. Harder grains have shorter contacts and
    # brighter impacts: the noise is low-passed (12 dB/octave) at 400 Hz * 20 ** hardness.
    noise = impact_noise(rng, n, var.hardness, fs)
    excitation = level * noise  # (groups, n)
    total = excitation.sum(axis=0)
    # Step 4: resonator bank, the content's resonances detuned per collision group.
    freqs = np.asarray(model.resonances_hz) * var.detune
    radii = rescale_decay(np.asarray(model.radii), fs) ** var.damping
    gains = np.asarray(model.resonance_gains)
    vary = model.vary_factor * preset.vary_scale
    out = model.direct_mix * total
    for g in range(groups):
        detune = 1.0 + vary * np.clip(rng.standard_normal(freqs.size), -2.5, 2.5)
        out += resonator_bank(excitation[g], freqs * detune, radii, gains, fs)
    if model.kind == "flake":
        # Flakes also rub: a friction rustle that follows the energy, high and broad.
        rustle = white_noise(rng, n) * np.sqrt(energy * col.n_grains / 35.0)
        out += 0.04 * resonator(rustle, 5200.0, float(rescale_decay(0.55, fs)), fs)
    # The bottle walls ring from the grains' impacts and from the grip.
    wall = model.bottle_coupling * total + _hand_slips(profile, bottle, rng) * noise
    out += _bottle_modes(wall, bottle, var, fs)
    return out * model.gain


def synthesize_bubbles(
    index: np.ndarray,
    radius_m: np.ndarray,
    amplitude: np.ndarray,
    n: int,
    sample_rate: int,
    *,
    density_kg_m3: float = 1000.0,
    pitch_rise: float = 0.1,
    detune: float = 1.0,
    max_duration_s: float = 0.15,
) -> np.ndarray:
    """A population of bubbles (van den Doel 2005), summed without per-sample loops.

    Bubble ``k`` rings as ``a_k sin(2 pi int f dt) exp(-d t)`` from sample ``index[k]``,
    with Minnaert pitch ``f0 = 3.26 / r`` (water), damping ``d = 0.13 / r + 0.0072 r^-1.5``
    and rising pitch ``f = f0 (1 + xi d t)``.

    Parameters
    ----------
    index : np.ndarray [shape=(k,), dtype=int]
        Onset sample of each bubble.
    radius_m : np.ndarray [shape=(k,)]
        Radii, m.
    amplitude : np.ndarray [shape=(k,)]
        Peak amplitudes.
    n : int
        Output length, samples.
    sample_rate : int
        Hz.
    density_kg_m3 : float
        Liquid density, kg/m^3.
    pitch_rise : float
        van den Doel's xi.
    detune : float
        Factor on all frequencies (take variation).
    max_duration_s : float
        Longest ring of a bubble, s (it is also cut at exp(-5)).

    Returns
    -------
    np.ndarray [shape=(n,), dtype=float64]
    """
    out = np.zeros(n)
    if index.size == 0:
        return out
    f0 = np.asarray(minnaert_frequency(radius_m, density_kg_m3)) * detune
    d = np.asarray(bubble_damping(radius_m))
    length = np.minimum(np.ceil(5.0 / d * sample_rate), max_duration_s * sample_rate)
    length = np.maximum(length.astype(np.int64), 1)
    offsets = np.cumsum(length) - length
    total = int(length.sum())
    owner = np.repeat(np.arange(index.size), length)
    t = (np.arange(total) - offsets[owner]) / sample_rate
    fk, dk = f0[owner], d[owner]
    freq_end = fk * (1.0 + pitch_rise * dk * t)
    # Phase = 2 pi f0 (t + xi d t^2 / 2); stop a bubble whose pitch would alias.
    phase = 2.0 * np.pi * fk * (t + 0.5 * pitch_rise * dk * t * t)
    wave = amplitude[owner] * np.exp(-dk * t) * np.sin(phase)
    wave[freq_end > 0.45 * sample_rate] = 0.0
    where = index[owner] + np.round(t * sample_rate).astype(np.int64)
    keep = where < n
    out += np.bincount(where[keep], weights=wave[keep], minlength=n)[:n]
    return out


def _bubble_radii(liq: LiquidModel, k: int, rng: np.random.Generator) -> np.ndarray:
    """Power-law radii ``p(r) ~ r ** -beta`` between the model's bounds, m."""
    lo, hi = (r * 1e-3 for r in liq.radius_mm)
    e = 1.0 - liq.radius_exponent
    u = rng.random(k)
    if abs(e) < 1e-9:
        return lo * (hi / lo) ** u
    return (lo**e + u * (hi**e - lo**e)) ** (1.0 / e)


def _liquid(
    model: ContentModel,
    profile: MotionProfile,
    fill: float,
    var: TakeVariation,
    preset: SoundPreset,
    rng: np.random.Generator,
    bottle: BottleModel,
) -> np.ndarray:
    """Bubbles + slosh + wall slaps of a liquid, shape (n,)."""
    assert model.liquid is not None
    liq = model.liquid
    fs, n = profile.sample_rate, profile.n_samples
    # The liquid keeps moving after the bottle stops: a slower energy than grains'.
    slosh_decay = float(rescale_decay(liq.slosh_decay, fs))
    drive = np.clip(profile.excitation.astype(np.float64) * var.energy_scale, 0.0, 1.0)
    slosh = _one_pole(drive, slosh_decay)
    mass = np.sqrt(fill / 0.5)
    # Bubbles need both liquid and air: most entrainment at half fill.
    air_liquid = 4.0 * fill * (1.0 - fill)
    rate = liq.bubble_rate * var.count_scale * air_liquid * slosh * np.sqrt(slosh) / fs
    index = collision_times(rate, rng)
    radii = _bubble_radii(liq, index.size, rng)
    amp = (
        liq.bubble_gain * (radii / 1e-3) ** 0.5 * np.sqrt(slosh[index])
        * rng.lognormal(0.0, 0.4, index.size)
    )
    out = synthesize_bubbles(
        index, radii, amp, n, fs, density_kg_m3=liq.density_kg_m3,
        pitch_rise=liq.pitch_rise, detune=float(var.detune[0]) if var.detune.size else 1.0,
    )
    # Low slosh: noise through broad low resonances, following the liquid's energy.
    noise = white_noise(rng, n)
    slosh_noise = resonator_bank(
        noise * slosh * mass, np.asarray(liq.slosh_hz) * var.detune.mean(),
        np.full(len(liq.slosh_hz), float(rescale_decay(liq.slosh_radius, fs))),
        np.ones(len(liq.slosh_hz)), fs,
    )
    out += liq.slosh_gain * slosh_noise
    # Wall slaps: the liquid mass hits the bottle end at reversals (few "grains").
    out += _granular(
        replace(model, kind="granular", gain=1.0), profile, fill, var,
        replace(preset, collision_groups=1), rng, bottle,
    ) * mass
    return out * model.gain


def _empty(
    model: ContentModel,
    profile: MotionProfile,
    var: TakeVariation,
    rng: np.random.Generator,
    bottle: BottleModel,
) -> np.ndarray:
    """An empty bottle: its own modes excited by the grip's micro-slips, shape (n,)."""
    fs, n = profile.sample_rate, profile.n_samples
    sound_decay = float(rescale_decay(model.sound_decay, fs))
    level = lfilter([1.0], [1.0, -sound_decay], _hand_slips(profile, bottle, rng))
    excitation = level * white_noise(rng, n)
    out = model.direct_mix * excitation + _bottle_modes(excitation, bottle, var, fs)
    return out * model.gain


def content_sound(
    content: str | ContentModel,
    profile: MotionProfile,
    fill: float,
    variation: TakeVariation,
    preset: SoundPreset,
    rng: np.random.Generator,
    bottle: BottleModel = BOTTLE,
) -> np.ndarray:
    """The bottle's own sound (no microphone, no noise) for one performed motion.

    Parameters
    ----------
    content : str or ContentModel
        A key of :data:`CONTENTS` or a model.
    profile : MotionProfile
        The performed motion.
    fill : float in (0, 1]
        Fill fraction.
    variation : TakeVariation
        This take's physical state (:func:`draw_variation`).
    preset : SoundPreset
        Supplies the collision groups and vary scale.
    rng : np.random.Generator
    bottle : BottleModel

    Returns
    -------
    np.ndarray [shape=(profile.n_samples,), dtype=float64]
        Sound pressure in internal units (a half-full shaken pill bottle has RMS ~1).
    """
    model = CONTENTS[content] if isinstance(content, str) else content
    if model.kind == "empty":
        return _empty(model, profile, variation, rng, bottle)
    if model.kind == "liquid":
        return _liquid(model, profile, fill, variation, preset, rng, bottle)
    return _granular(model, profile, fill, variation, preset, rng, bottle)


def _microphone(
    x: np.ndarray,
    var: TakeVariation,
    preset: SoundPreset,
    rng: np.random.Generator,
    sample_rate: int,
) -> np.ndarray:
    """Distance gain, spectral tilt and early reflections of the content sound."""
    y = x * (NOMINAL_MIC_DISTANCE_M / max(var.mic_distance_m, 1e-3))
    shelf_db = var.tilt_db
    if shelf_db != 0.0:
        low = _one_pole(y, _lowpass_pole(1500.0, sample_rate))
        y = low + 10.0 ** (shelf_db / 20.0) * (y - low)
    n = y.size
    out = y.copy()
    for _ in range(max(int(preset.reflections), 0)):
        delay = int(rng.integers(round(0.0008 * sample_rate), round(0.006 * sample_rate) + 1))
        gain = rng.uniform(0.0, preset.reflection_gain) * (1.0 if rng.random() < 0.5 else -1.0)
        if 0 < delay < n:
            out[delay:] += gain * y[:-delay]
    return out


def synthesize_take(
    content: str,
    action: str,
    fill: float,
    *,
    duration_s: float,
    sample_rate: int,
    angular_velocity: float = 3.14,
    angular_acceleration: float = 8.0,
    preset: SoundPreset | str = "lab",
    rng: np.random.Generator,
    bottle_seed: int | None = None,
    wrist_omega: np.ndarray | None = None,
) -> np.ndarray:
    """Synthesize the microphone recording of one take: a bottle moved by one action.

    Parameters
    ----------
    content : str
        A key of :data:`avgcli.drivers.sim.materials.CONTENTS` (e.g. ``"pill"``).
    action : str
        ``"yaw"``, ``"roll"``, ``"pitch"`` or ``"shake"``.
    fill : float in [0, 1]
        Fill fraction of the bottle (paper: 0.2-0.8); clipped to [0.02, 0.98].
        Ignored for ``"empty"``.
    duration_s : float > 0
        Length of the recording, s.
    sample_rate : int > 0
        Hz (16000 in the data sets; works at 8-48 kHz).
    angular_velocity : float > 0
        Peak wrist angular velocity, rad/s.
    angular_acceleration : float > 0
        Ramp acceleration, rad/s^2.
    preset : SoundPreset or str
        Recording conditions, or a key of :data:`PRESETS`.
    rng : np.random.Generator
        Source of the take's randomness: the same seed gives the same samples.
    bottle_seed : int or None
        Seed of the filled bottle's physical state (grain count, hardness, resonance
        detune, grip, where it sits in the hand), shared by every action performed on it.
        None derives it from ``(content, fill)`` (:func:`bottle_state_seed`), so the four
        actions on one bottle agree without the caller doing anything.
    wrist_omega : np.ndarray [shape=(round(duration_s * sample_rate),)] or None
        The wrist's executed signed angular velocity on the clip's samples, rad/s (the
        ``ur`` twin passes what its arm really did); None draws the strokes.

    Returns
    -------
    np.ndarray [shape=(round(duration_s * sample_rate),), dtype=float32]
        The recording, in [-1, 1] (a fixed recording gain; only a clip that would exceed
        full scale is scaled down).

    Raises
    ------
    ValueError
        On an unknown content, action or preset, a fill outside [0, 1] or a
        non-positive duration, sample rate, velocity or acceleration.
    """
    parts = synthesize_parts(
        content, action, fill, duration_s=duration_s, sample_rate=sample_rate,
        angular_velocity=angular_velocity, angular_acceleration=angular_acceleration,
        preset=preset, rng=rng, bottle_seed=bottle_seed, wrist_omega=wrist_omega,
    )
    y = parts.contents if parts.noise is None else parts.contents + parts.noise
    # 6. Fixed recording gain with the take's jitter; the mic's own noise; peak safety.
    preset = parts.preset
    n = len(y)
    y = y * (OUTPUT_GAIN * 10.0 ** (preset.output_gain_db / 20.0) * parts.mic_gain)
    y += 10.0 ** (preset.mic_noise_dbfs / 20.0) * white_noise(rng, n)
    peak = float(np.max(np.abs(y))) if n else 0.0
    if peak > PEAK_CEILING:
        y *= PEAK_CEILING / peak
    return y.astype(np.float32)


@dataclass(frozen=True)
class TakeParts:
    """A take before the recording gain: what :func:`synthesize_take` adds up.

    ``contents`` and ``noise`` are ``(n_samples,)`` float64 at the microphone, at the level
    where they are mixed (``noise`` already scaled to the take's SNR; None without ego-noise);
    ``mic_gain`` is the take's linear recording-gain jitter.
    """

    contents: np.ndarray
    noise: np.ndarray | None
    mic_gain: float
    preset: SoundPreset


def synthesize_parts(
    content: str,
    action: str,
    fill: float,
    *,
    duration_s: float,
    sample_rate: int,
    angular_velocity: float = 3.14,
    angular_acceleration: float = 8.0,
    preset: SoundPreset | str = "lab",
    rng: np.random.Generator,
    bottle_seed: int | None = None,
    wrist_omega: np.ndarray | None = None,
) -> TakeParts:
    """Steps 1-5 of :func:`synthesize_take` (same parameters, same draws from ``rng``), with the
    contents and the ego-noise kept apart: for measuring how far a content rises above the
    noise (``benchmarks/sim_cell_snr.py``)."""
    if content not in CONTENTS:
        raise ValueError(f"unknown content {content!r}; choose one of {', '.join(CONTENTS)}")
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
        preset = PRESETS[preset]
    if not 0.0 <= fill <= 1.0:
        raise ValueError(f"fill={fill} must be within [0, 1]")
    if sample_rate <= 0:
        raise ValueError("sample_rate must be > 0")
    model = CONTENTS[content]
    seed = bottle_state_seed(content, fill) if bottle_seed is None else int(bottle_seed)
    fill = float(np.clip(fill, 0.02, 0.98))
    fs = int(sample_rate)

    # 1. Take variation (the bottle's state is shared by all actions on it), 2. motion.
    variation = draw_variation(model, preset, np.random.default_rng(seed), rng)
    profile = motion_profile(
        action, duration_s, angular_velocity, angular_acceleration, fs, rng,
        timing_jitter=preset.timing_jitter, omega=wrist_omega,
    )
    # 3. The contents' sound, 4. through the microphone.
    x = content_sound(model, profile, fill, variation, preset, rng)
    x = _microphone(x, variation, preset, rng, fs)
    snr_db = preset.snr_db + variation.snr_offset_db
    mic_gain = 10.0 ** (variation.mic_gain_db / 20.0)
    # 5. Ego-noise and background at the take's SNR.
    scaled = None
    if preset.ego_noise and (preset.motor_level > 0 or preset.background_level > 0):
        noise = ego_noise(
            profile, fs, rng,
            motor_level=preset.motor_level, background_level=preset.background_level,
        ).astype(np.float64)
        coupling = 0.0 if model.kind == "empty" else float(preset.snr_level_coupling)
        reference = max(_rms(x), 1e-9) ** coupling * REFERENCE_RMS ** (1.0 - coupling)
        if preset.noise_follows_motion:
            noise_rms = nominal_noise_rms(fs, preset.motor_level, preset.background_level)
        else:
            noise_rms = max(_rms(noise), 1e-12)
        scaled = noise * (reference / noise_rms) * 10.0 ** (-snr_db / 20.0)
    return TakeParts(x, scaled, mic_gain, preset)
