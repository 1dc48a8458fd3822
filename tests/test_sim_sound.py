"""Tests of the simulator's sound model (avgcli.drivers.sim: materials, motion, egonoise, sound).

Fast: the whole file runs in a few seconds on one core.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from avgcli.drivers.sim import sound
from avgcli.drivers.sim.bed import bed_motion
from avgcli.drivers.sim.egonoise import ego_noise, motor_noise, resonator
from avgcli.drivers.sim.materials import (
    BOTTLE,
    CONTENTS,
    bubble_damping,
    minnaert_frequency,
    rescale_decay,
)
from avgcli.drivers.sim.motion import ACTIONS, MotionProfile, motion_profile
from avgcli.drivers.sim.sound import PRESETS, SoundPreset, synthesize_take

FS = 16000
PAPER_CONTENTS = (
    "capsule", "alcohol", "red_dates", "tablet", "hawthorn", "pill", "semen_cassiae",
    "oyster", "wax_pill", "cicada_slough", "particle", "empty",
)


def take(content: str, action: str = "shake", fill: float = 0.5, seed: int = 0,
         preset: str | SoundPreset = "clean", **kw: object) -> np.ndarray:
    return synthesize_take(content, action, fill, duration_s=2.0, sample_rate=FS,
                           preset=preset, rng=np.random.default_rng(seed), **kw)


def rms_db(x: np.ndarray) -> float:
    return float(20.0 * np.log10(np.sqrt(np.mean(np.square(x, dtype=np.float64))) + 1e-12))


def centroid(x: np.ndarray) -> float:
    spec = np.abs(np.fft.rfft(x.astype(np.float64))) ** 2
    freqs = np.fft.rfftfreq(x.size, 1.0 / FS)
    return float(np.sum(freqs * spec) / np.sum(spec))


def mean_over_seeds(fn, content: str, seeds: range = range(4), **kw: object) -> float:
    return float(np.mean([fn(take(content, seed=s, **kw)) for s in seeds]))


# -- the content table ---------------------------------------------------------------------
def test_content_table_has_the_paper_contents_with_consistent_parameters() -> None:
    assert tuple(CONTENTS) == PAPER_CONTENTS
    for name, model in CONTENTS.items():
        assert model.name == name
        assert model.kind in ("granular", "liquid", "flake", "empty")
        assert len(model.resonances_hz) == len(model.radii) == len(model.resonance_gains)
        assert all(0.0 < r < 1.0 for r in model.radii)
        assert 0.0 < model.sound_decay < 1.0 and 0.0 < model.system_decay < 1.0
        assert 0.0 <= model.hardness <= 1.0
        assert model.note
    assert CONTENTS["alcohol"].kind == "liquid" and CONTENTS["alcohol"].liquid is not None
    assert CONTENTS["cicada_slough"].kind == "flake"
    assert CONTENTS["empty"].kind == "empty" and CONTENTS["empty"].n_grains == 0
    # Physical ordering of the table itself: many small seeds, few large dates.
    assert CONTENTS["semen_cassiae"].n_grains > CONTENTS["pill"].n_grains > (
        CONTENTS["red_dates"].n_grains
    )
    assert CONTENTS["pill"].hardness > CONTENTS["red_dates"].hardness
    assert CONTENTS["cicada_slough"].grain_mass_g < CONTENTS["pill"].grain_mass_g
    assert all(f < 7200.0 for f in BOTTLE.modes_hz)


def test_minnaert_and_bubble_damping_follow_the_published_formulas() -> None:
    assert minnaert_frequency(1e-3) == pytest.approx(3.26e3, rel=0.02)
    assert minnaert_frequency(4e-3) == pytest.approx(3.26 / 4e-3, rel=0.02)
    assert bubble_damping(1e-3) == pytest.approx(0.13 / 1e-3 + 0.0072 * 1e-3**-1.5)
    assert bubble_damping(1e-3) == pytest.approx(358.0, rel=0.01)
    # A lighter liquid rings higher.
    assert minnaert_frequency(1e-3, 789.0) > minnaert_frequency(1e-3, 1000.0)
    # STK's decays keep their time constant across rates.
    tau_44k = -1.0 / (44100 * np.log(0.999))
    tau_16k = -1.0 / (16000 * np.log(rescale_decay(0.999, 16000)))
    assert tau_16k == pytest.approx(tau_44k)


# -- output contract -----------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["lab", "clean"])
def test_every_content_and_action_gives_finite_float32_in_range(preset: str) -> None:
    for content in CONTENTS:
        for action in ACTIONS:
            x = take(content, action, fill=0.35, seed=3, preset=preset)
            assert x.dtype == np.float32
            assert x.shape == (2 * FS,)
            assert np.all(np.isfinite(x))
            assert float(np.max(np.abs(x))) <= 1.0
            assert rms_db(x) > -110.0  # never digital silence (mic self-noise at least)


def test_length_follows_duration_and_rate() -> None:
    x = synthesize_take("pill", "roll", 0.5, duration_s=1.2345, sample_rate=44100,
                        rng=np.random.default_rng(1))
    assert x.shape == (round(1.2345 * 44100),)
    assert np.all(np.isfinite(x)) and float(np.max(np.abs(x))) <= 1.0


def test_loud_takes_are_scaled_down_not_clipped() -> None:
    loud = dataclasses.replace(PRESETS["clean"], output_gain_db=40.0)
    x = take("oyster", preset=loud)
    assert float(np.max(np.abs(x))) <= sound.PEAK_CEILING + 1e-6
    assert float(np.mean(np.abs(x) > 0.98)) < 0.001  # a scaled clip, not a clipped one


def test_invalid_arguments_raise() -> None:
    with pytest.raises(ValueError, match="content"):
        take("sand")
    with pytest.raises(ValueError, match="action"):
        take("pill", action="twist")
    with pytest.raises(ValueError, match="preset"):
        take("pill", preset="studio")
    with pytest.raises(ValueError, match="fill"):
        take("pill", fill=1.5)


# -- determinism and variation -------------------------------------------------------------
def test_same_seed_gives_identical_samples() -> None:
    for preset in ("lab", "clean"):
        a = take("hawthorn", "pitch", seed=42, preset=preset)
        b = take("hawthorn", "pitch", seed=42, preset=preset)
        np.testing.assert_array_equal(a, b)


def test_different_seeds_give_different_takes() -> None:
    a = take("pill", seed=1, preset="lab")
    b = take("pill", seed=2, preset="lab")
    assert not np.array_equal(a, b)
    # Not just a shifted copy: the waveforms are essentially uncorrelated.
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.2


def test_one_bottle_keeps_its_state_across_actions() -> None:
    model, preset = CONTENTS["tablet"], PRESETS["lab"]
    seed = sound.bottle_state_seed("tablet", 0.4321)
    v1 = sound.draw_variation(model, preset, np.random.default_rng(seed),
                              np.random.default_rng(1))
    v2 = sound.draw_variation(model, preset, np.random.default_rng(seed),
                              np.random.default_rng(2))
    np.testing.assert_array_equal(v1.detune, v2.detune)
    assert v1.hardness == v2.hardness and v1.count_scale == v2.count_scale
    assert v1.energy_scale != v2.energy_scale  # the action's vigour varies
    other = sound.draw_variation(model, preset,
                                 np.random.default_rng(sound.bottle_state_seed("tablet", 0.6)),
                                 np.random.default_rng(1))
    assert not np.array_equal(v1.detune, other.detune)
    # An explicit bottle seed overrides the derived one.
    a = take("tablet", seed=5, preset="lab", bottle_seed=7)
    b = take("tablet", seed=5, preset="lab", bottle_seed=8)
    assert not np.array_equal(a, b)


def test_lab_varies_more_between_takes_than_clean() -> None:
    def spread(preset: str) -> float:
        return float(np.std([centroid(take("pill", fill=f, seed=s, preset=preset))
                             for s, f in enumerate(np.linspace(0.3, 0.7, 6))]))

    assert spread("lab") > 2.0 * spread("clean")


# -- contents differ -----------------------------------------------------------------------
def test_hard_small_pills_are_brighter_than_soft_large_dates_and_wax_pills() -> None:
    pill = mean_over_seeds(centroid, "pill")
    assert pill > 1.5 * mean_over_seeds(centroid, "red_dates")
    assert pill > 1.5 * mean_over_seeds(centroid, "wax_pill")


def test_flakes_are_much_quieter_than_pills_and_empty_quieter_still() -> None:
    pill = mean_over_seeds(rms_db, "pill")
    cicada = mean_over_seeds(rms_db, "cicada_slough")
    empty = mean_over_seeds(rms_db, "empty")
    assert cicada < pill - 12.0
    assert empty < cicada - 12.0


def test_seeds_hiss_more_steadily_than_few_large_objects_knock() -> None:
    def crest(x: np.ndarray) -> float:  # peak-to-RMS: sparse knocks are spikier
        return float(np.max(np.abs(x)) / np.sqrt(np.mean(np.square(x, dtype=np.float64))))

    assert mean_over_seeds(crest, "red_dates") > 1.3 * mean_over_seeds(crest, "semen_cassiae")


def test_alcohol_rings_where_minnaert_predicts() -> None:
    # One bubble population of a single radius peaks at its Minnaert frequency.
    r = 1.5e-3
    idx = np.arange(200, 2 * FS - 4000, 400)
    x = sound.synthesize_bubbles(idx, np.full(idx.size, r), np.ones(idx.size), 2 * FS, FS,
                                 pitch_rise=0.0)
    spec = np.abs(np.fft.rfft(x))
    peak = np.fft.rfftfreq(x.size, 1.0 / FS)[np.argmax(spec)]
    assert peak == pytest.approx(minnaert_frequency(r), rel=0.03)
    # A whole alcohol take has most of its energy in the band of its bubble radii
    # (plus the low slosh below it), not above.
    liq = CONTENTS["alcohol"].liquid
    assert liq is not None
    f_hi = float(minnaert_frequency(liq.radius_mm[0] * 1e-3, liq.density_kg_m3))
    y = np.concatenate([take("alcohol", seed=s) for s in range(3)]).astype(np.float64)
    spec = np.abs(np.fft.rfft(y)) ** 2
    freqs = np.fft.rfftfreq(y.size, 1.0 / FS)
    f_lo = float(minnaert_frequency(liq.radius_mm[1] * 1e-3, liq.density_kg_m3))
    in_band = spec[(freqs >= f_lo) & (freqs <= min(f_hi, 7200.0))].sum()
    above = spec[freqs > min(f_hi, 7200.0)].sum()
    assert in_band / spec.sum() > 0.15 and in_band > 2.0 * above
    # ... and its bubbles make it differ from the rattling solids.
    assert abs(centroid(y) - mean_over_seeds(centroid, "pill")) > 500.0


# -- actions differ ------------------------------------------------------------------------
def test_pitch_is_louder_than_yaw_and_shake_reverses_most() -> None:
    # End over end the bed slides the bottle's length; a yaw only pushes it across.
    assert mean_over_seeds(rms_db, "pill", action="pitch") > (
        mean_over_seeds(rms_db, "pill", action="yaw") + 3.0
    )
    rng = np.random.default_rng(0)
    shake = motion_profile("shake", 2.0, 3.14, 8.0, FS, rng)
    yaw = motion_profile("yaw", 2.0, 3.14, 8.0, FS, rng)
    assert shake.reversals.size > yaw.reversals.size


def test_pitch_is_burstier_than_the_steady_roll() -> None:
    def burstiness(x: np.ndarray) -> float:
        hop = 320
        frames = np.sqrt(np.mean(np.square(x[: x.size // hop * hop].reshape(-1, hop)), axis=1))
        return float(np.std(frames) / np.mean(frames))

    assert mean_over_seeds(burstiness, "pill", action="pitch") > (
        1.5 * mean_over_seeds(burstiness, "pill", action="roll")
    )


def test_motion_profiles_respect_the_commanded_limits() -> None:
    for action in ACTIONS:
        p = motion_profile(action, 2.0, 3.14, 8.0, FS, np.random.default_rng(4),
                           timing_jitter=0.0)
        assert isinstance(p, MotionProfile)
        for arr in (p.omega, p.alpha, p.angle, p.excitation):
            assert arr.dtype == np.float32 and arr.shape == (2 * FS,)
        assert 0.0 <= float(p.excitation.min()) and float(p.excitation.max()) <= 1.0
        assert float(np.max(np.abs(p.omega))) <= 3.14 + 1e-4
        assert float(np.max(np.abs(p.alpha))) <= 8.0 * 1.01
        assert 0 < p.start < p.stop <= p.n_samples
    # The long strokes reach the commanded velocity; the short shake strokes cannot.
    for action in ("yaw", "roll", "pitch"):
        p = motion_profile(action, 2.0, 3.14, 8.0, FS, np.random.default_rng(4),
                           timing_jitter=0.0)
        assert float(np.max(np.abs(p.omega))) == pytest.approx(3.14, rel=1e-3)
        assert p.reversals.size >= 2
    shake = motion_profile("shake", 2.0, 3.14, 8.0, FS, np.random.default_rng(4),
                           timing_jitter=0.0)
    assert float(np.max(np.abs(shake.omega))) < 3.14


# -- fill ----------------------------------------------------------------------------------
def test_more_grains_collide_more_often() -> None:
    model = CONTENTS["pill"]
    counts = []
    for fill in (0.2, 0.5, 0.8):
        n = [sound.grain_collisions(model, motion_profile("shake", 2.0, 3.14, 8.0, FS,
                                                          np.random.default_rng(s)),
                                    fill, np.random.default_rng(s)).index.size
             for s in range(3)]
        counts.append(np.mean(n))
    assert counts[0] < counts[1] < counts[2]
    assert counts[2] > 2.0 * counts[0]


def test_fill_changes_the_sound() -> None:
    lo = [take("pill", fill=0.2, seed=s) for s in range(3)]
    hi = [take("pill", fill=0.8, seed=s) for s in range(3)]
    # Same seed, different fill: different takes; and the envelope density differs.
    assert not np.array_equal(lo[0], hi[0])

    # A fuller bottle leaves its bed less room to slide: slower wall impacts (bed.py).
    p = motion_profile("pitch", 2.0, 3.14, 8.0, FS, np.random.default_rng(1), timing_jitter=0.0)
    fast = bed_motion("pitch", p.omega, p.angle, FS, fill=0.2).impact_speed
    slow = bed_motion("pitch", p.omega, p.angle, FS, fill=0.8).impact_speed
    assert fast.size and slow.size and fast.max() > 1.5 * slow.max()


# -- noise and SNR -------------------------------------------------------------------------
def _content_only(content: str, seed: int, preset: SoundPreset) -> tuple[np.ndarray, np.ndarray]:
    """A take with and without its ego-noise (same rng draws up to the noise)."""
    quiet = dataclasses.replace(preset, ego_noise=False, mic_noise_dbfs=-200.0)
    loud = dataclasses.replace(preset, mic_noise_dbfs=-200.0)
    return take(content, seed=seed, preset=quiet), take(content, seed=seed, preset=loud)


def test_per_clip_mixing_hits_the_requested_snr_exactly() -> None:
    exact = dataclasses.replace(PRESETS["lab"], snr_db=5.0, snr_jitter_db=0.0,
                                snr_level_coupling=1.0, noise_follows_motion=False)
    clean, noisy = _content_only("hawthorn", 3, exact)
    snr = rms_db(clean) - rms_db(noisy.astype(np.float64) - clean)
    assert snr == pytest.approx(5.0, abs=0.1)


def test_lab_is_noisy_and_clean_is_not() -> None:
    lab_snr, clean_snr = [], []
    for seed in range(3):
        clean, noisy = _content_only("pill", seed, PRESETS["lab"])
        lab_snr.append(rms_db(clean) - rms_db(noisy.astype(np.float64) - clean))
        c1 = take("pill", seed=seed, preset="clean")
        c2 = take("pill", seed=seed, preset=dataclasses.replace(PRESETS["clean"],
                                                                  mic_noise_dbfs=-200.0))
        clean_snr.append(rms_db(c2) - rms_db(c1.astype(np.float64) - c2))
    assert all(-10.0 < s < 20.0 for s in lab_snr)  # realistic, not trivially separable
    assert min(clean_snr) > 50.0
    # Quiet contents drown in the arm's noise: cicada slough's SNR is far below the pill's.
    clean, noisy = _content_only("cicada_slough", 0, PRESETS["lab"])
    assert rms_db(clean) - rms_db(noisy.astype(np.float64) - clean) < min(lab_snr) - 8.0


def test_empty_in_the_lab_is_the_arm_noise_at_an_absolute_level() -> None:
    lab_empty = rms_db(take("empty", seed=1, preset="lab"))
    assert lab_empty > rms_db(take("empty", seed=1, preset="clean")) + 25.0
    # As loud as the noise under a shaken pill bottle (same lab), not scaled to the bottle.
    clean, noisy = _content_only("pill", 1, PRESETS["lab"])
    pill_noise = rms_db(noisy.astype(np.float64) - clean)
    assert lab_empty == pytest.approx(pill_noise, abs=8.0)


def test_motor_noise_follows_the_wrist_speed() -> None:
    n = FS
    steady = MotionProfile(
        action="roll", sample_rate=FS, angular_velocity=3.14, angular_acceleration=8.0,
        omega=np.full(n, 3.14, dtype=np.float32), alpha=np.zeros(n, dtype=np.float32),
        angle=np.zeros(n, dtype=np.float32), excitation=np.zeros(n, dtype=np.float32),
        reversals=np.zeros(0, dtype=np.int64), start=0, stop=n,
    )
    x = motor_noise(steady, FS, np.random.default_rng(0)).astype(np.float64)
    spec = np.abs(np.fft.rfft(x))
    freqs = np.fft.rfftfreq(n, 1.0 / FS)
    band = (freqs > 60) & (freqs < 160)
    # 30 rpm x 100:1 = 3000 rpm; two coils: the rotor fundamental near 100 Hz.
    assert freqs[band][np.argmax(spec[band])] == pytest.approx(100.0, rel=0.05)
    slow = dataclasses.replace(steady, omega=np.full(n, 1.0, dtype=np.float32))
    assert rms_db(motor_noise(slow, FS, np.random.default_rng(0))) < rms_db(x) - 3.0
    noise = ego_noise(steady, FS, np.random.default_rng(0))
    assert noise.dtype == np.float32 and noise.shape == (n,)


def test_resonator_bank_equals_the_sum_of_its_resonators() -> None:
    x = np.random.default_rng(0).standard_normal(4000)
    freqs = np.asarray(BOTTLE.modes_hz)
    radii = rescale_decay(np.asarray(BOTTLE.radii), FS) ** 2.0
    gains = np.asarray(BOTTLE.gains)
    bank = sound.resonator_bank(x, freqs, radii, gains, FS)
    ref = sum(g * resonator(x, f, r, FS) for f, r, g in zip(freqs, radii, gains, strict=True))
    np.testing.assert_allclose(bank, ref, rtol=1e-7, atol=1e-9)


def test_parts_are_the_take_before_its_gain() -> None:
    from avgcli.drivers.sim.sound import OUTPUT_GAIN, synthesize_parts

    kw = dict(duration_s=1.0, sample_rate=FS, preset="lab")
    p = synthesize_parts("alcohol", "shake", 0.5, rng=np.random.default_rng(4), **kw)
    take = synthesize_take("alcohol", "shake", 0.5, rng=np.random.default_rng(4), **kw)
    assert p.noise is not None and p.contents.shape == p.noise.shape == take.shape
    mixed = (p.contents + p.noise) * OUTPUT_GAIN * p.mic_gain
    assert np.max(np.abs(take - mixed)) < 1e-3  # only the mic's self-noise (-75 dBFS) apart
    assert np.sqrt(np.mean(p.noise**2)) > np.sqrt(np.mean(p.contents**2))  # alcohol is quiet
    clean = synthesize_parts("pill", "yaw", 0.5, rng=np.random.default_rng(4), **{
        **kw, "preset": "clean"})
    assert clean.noise is None
