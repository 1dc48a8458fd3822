"""How one take differs from the next: the sound presets and the drawn physical state.

A :class:`SoundPreset` (``lab``, ``clean``, ...) gives the ranges; :func:`draw_variation`
draws a :class:`TakeVariation` (grain count, drive, hardness, resonance detune and Q, grip
damping, microphone distance/orientation/gain, SNR) per take. The constants at the top are the
mixer's calibration (internal units to full scale).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from avgcli.drivers.sim.materials import (
    BOTTLE,
    BottleModel,
    ContentModel,
)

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


