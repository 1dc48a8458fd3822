"""Ego-noise augmentation: noisy copies of training clips from the empty-bottle recordings."""

from __future__ import annotations

import dataclasses

import numpy as np

from avgcli.audio.augment import NoiseMix, mix_ego_noise
from avgcli.audio.frontend import FeatureExtractor, FeatureSpec
from avgcli.audio.recipes import get_recipe
from avgcli.audio.table import AudioData
from avgcli.audio.training import select_units as _select
from avgcli.audio.training import training_units as _training_units
from avgcli.manifest.schema import MfccSettings, NoiseGate

SR = 16000


def _waves() -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Clips 0-3 contents (silence), 4-7 'ego-noise': action 0 is +1, action 1 is -1."""
    waves = [np.zeros(800, np.float32) for _ in range(4)]
    waves += [np.full(800, 1.0 if a == 0 else -1.0, np.float32) for a in (0, 0, 1, 1)]
    actions = np.array([0, 1, 0, 1, 0, 0, 1, 1])
    objects = np.array([0, 0, 0, 0, 1, 1, 1, 1])  # 1 = empty
    return waves, actions, objects


def test_copies_add_noise_of_the_same_action_within_the_gain_range() -> None:
    waves, actions, _ = _waves()
    mix = NoiseMix(copies=3, gain_min=0.5, gain_max=1.2, max_shift_s=0.01)
    out, owner = mix_ego_noise(
        waves, actions, np.arange(4), np.arange(4, 8), mix, SR, np.random.default_rng(0)
    )
    assert len(out) == 12 and owner.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
    for y, c in zip(out, owner, strict=True):
        assert y.shape == waves[c].shape and y.dtype == np.float32
        sign = 1.0 if actions[c] == 0 else -1.0  # never the other action's noise
        g = y * sign
        assert np.allclose(g, g[0]) and 0.5 <= g[0] <= 1.2
    again, _ = mix_ego_noise(
        waves, actions, np.arange(4), np.arange(4, 8), mix, SR, np.random.default_rng(0)
    )
    assert all(np.array_equal(a, b) for a, b in zip(out, again, strict=True))


def test_a_noise_clip_is_never_mixed_into_itself_and_short_noise_repeats() -> None:
    waves, actions, _ = _waves()
    waves[4] = np.arange(1, 101, dtype=np.float32)  # a short noise clip, action 0
    out, owner = mix_ego_noise(
        waves,
        actions,
        np.array([4, 5]),
        np.array([4]),
        NoiseMix(copies=2, max_shift_s=0.0),
        SR,
        np.random.default_rng(1),
    )
    # clip 4's only same-action noise is itself: no copy; clip 5 gets clip 4, repeated
    assert owner.tolist() == [5, 5]
    ratio = (out[0] - waves[5]) / np.resize(waves[4], 800)
    assert np.allclose(ratio, ratio[0])


def _data() -> AudioData:
    rng = np.random.default_rng(0)
    waves = [rng.normal(0, 0.05, SR // 4).astype(np.float32) for _ in range(8)]
    actions = np.array([0, 1] * 4)
    objects = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    return AudioData(
        clip_ids=[f"c{i}" for i in range(8)],
        waves=waves,
        objects=objects,
        actions=actions,
        takes=np.array([0, 0, 1, 1, 0, 0, 1, 1]),
        groups=np.array([0, 0, 1, 1, 2, 2, 3, 3]),
        splits=np.array(["train"] * 8),
        sample_rate=SR,
        classes=["rice", "empty"],
        action_names=["yaw", "shake"],
        data_hash="x",
    )


def test_training_units_append_labelled_noisy_copies() -> None:
    data = _data()
    spec = FeatureSpec(SR, MfccSettings(), NoiseGate(enabled=False), deltas=True)
    units, owner = FeatureExtractor(spec).clips(data.waves)
    clips = np.arange(8)
    best = get_recipe("best-gru")
    assert best.noise_mix == 2
    tr = _training_units(units, owner, data, clips, best, spec, seed=0)
    base = _select(units, owner, data, clips)
    assert len(tr.feats) == 8 + 2 * 8
    assert tr.labels.tolist() == base.labels.tolist() + np.repeat(data.objects, 2).tolist()
    assert all(u.shape == tr.feats[0].shape for u in tr.feats)
    assert not np.allclose(tr.feats[8], tr.feats[0])  # a copy is not its source
    same = _training_units(units, owner, data, clips, best, spec, seed=0)
    assert all(np.array_equal(a, b) for a, b in zip(tr.feats, same.feats, strict=True))
    # no copies for the paper recipe, nor for a data set without the empty content
    assert len(_training_units(units, owner, data, clips, get_recipe("paper"), spec, 0).feats) == 8
    other = dataclasses.replace(data, classes=["rice", "nothing"])
    assert len(_training_units(units, owner, other, clips, best, spec, 0).feats) == 8
