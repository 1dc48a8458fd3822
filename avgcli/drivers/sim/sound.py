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

Where each step lives: :mod:`~avgcli.drivers.sim.variation` (1), :mod:`~avgcli.drivers.sim.motion`
(2), :mod:`~avgcli.drivers.sim.grains` and :mod:`~avgcli.drivers.sim.liquid` (3), this module
(3 for ``empty``, 4-6: the mixer).

No per-sample Python loops: one 2-s clip at 16 kHz takes a few milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from avgcli.drivers.sim.egonoise import ego_noise, nominal_noise_rms, white_noise
from avgcli.drivers.sim.grains import (
    bottle_modes,
    grain_collisions,
    granular_sound,
    hand_slips,
    lowpass_pole,
    one_pole,
    resonator_bank,
    rms,
)
from avgcli.drivers.sim.liquid import liquid_sound, synthesize_bubbles
from avgcli.drivers.sim.materials import (
    BOTTLE,
    CONTENTS,
    BottleModel,
    ContentModel,
    rescale_decay,
)
from avgcli.drivers.sim.motion import MotionProfile, motion_profile
from avgcli.drivers.sim.variation import (
    NOMINAL_MIC_DISTANCE_M,
    OUTPUT_GAIN,
    PEAK_CEILING,
    PRESETS,
    REFERENCE_RMS,
    SoundPreset,
    TakeVariation,
    bottle_state_seed,
    draw_variation,
)

__all__ = [
    "OUTPUT_GAIN",
    "PEAK_CEILING",
    "PRESETS",
    "REFERENCE_RMS",
    "SoundPreset",
    "TakeParts",
    "TakeVariation",
    "bottle_state_seed",
    "content_sound",
    "draw_variation",
    "grain_collisions",
    "resonator_bank",
    "synthesize_bubbles",
    "synthesize_parts",
    "synthesize_take",
]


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
    level = lfilter([1.0], [1.0, -sound_decay], hand_slips(profile, bottle, rng))
    excitation = level * white_noise(rng, n)
    out = model.direct_mix * excitation + bottle_modes(excitation, bottle, var, fs)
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
        return liquid_sound(model, profile, fill, variation, preset, rng, bottle)
    return granular_sound(model, profile, fill, variation, preset, rng, bottle)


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
        low = one_pole(y, lowpass_pole(1500.0, sample_rate))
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
        timing_jitter=preset.timing_jitter, omega=wrist_omega, fill=fill,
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
        reference = max(rms(x), 1e-9) ** coupling * REFERENCE_RMS ** (1.0 - coupling)
        if preset.noise_follows_motion:
            noise_rms = nominal_noise_rms(fs, preset.motor_level, preset.background_level)
        else:
            noise_rms = max(rms(noise), 1e-12)
        scaled = noise * (reference / noise_rms) * 10.0 ** (-snr_db / 20.0)
    return TakeParts(x, scaled, mic_gain, preset)
