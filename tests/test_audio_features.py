"""MFCC (torch vs librosa), the noise gate, splits and bottle decisions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avgcli.audio.decision import decide
from avgcli.audio.features import FrameGeometry, TorchMfcc, add_deltas, mfcc_librosa
from avgcli.audio.gate import noise_gate
from avgcli.audio.splits import assign_folds, assign_splits
from avgcli.manifest.schema import MfccSettings, NoiseGate

SR = 16000


def _clips(rng: np.random.Generator) -> list[np.ndarray]:
    lengths = (32000, 24011, 4800, 481, 100)
    return [
        (rng.standard_normal(n) * np.exp(-np.arange(n) / 6000) * 0.3).astype(np.float32)
        for n in lengths
    ]


@pytest.mark.parametrize(
    "settings",
    [MfccSettings(), MfccSettings(window="hann", n_mfcc=13, n_mels=32, fmin=50, fmax=7000)],
)
def test_torch_mfcc_matches_librosa(settings: MfccSettings) -> None:
    clips = _clips(np.random.default_rng(0))
    fast = TorchMfcc(settings, SR).clips(clips, batch_size=3)
    g = FrameGeometry.of(settings, SR)
    assert (g.n_fft, g.hop) == (480 if settings.window_s == 0.03 else g.n_fft, 240)
    for y, f in zip(clips, fast, strict=True):
        ref = mfcc_librosa(y, SR, settings)
        assert f.shape == ref.shape == (settings.n_mfcc, 1 + len(y) // 240)
        assert np.abs(f - ref).max() / np.abs(ref).max() < 1e-4


def test_torch_mfcc_call_in_cpu_chunks_equals_one_pass() -> None:
    """A batch larger than ``cpu_chunk`` is cut into chunks; the result must not change."""
    rng = np.random.default_rng(1)
    batch = rng.standard_normal((7, 4000)).astype(np.float32) * 0.1
    tm = TorchMfcc(MfccSettings(), SR)
    whole = tm(batch)
    tm.cpu_chunk = 3
    chunked = tm(batch)
    assert chunked.shape == whole.shape == (7, 21, 1 + 4000 // 240)
    assert torch.allclose(chunked, whole, atol=1e-5)


def test_deltas_shape_and_constant_signal() -> None:
    f = np.tile(np.arange(21, dtype=np.float32)[:, None], (1, 50))
    d = add_deltas(f)
    assert d.shape == (63, 50)
    np.testing.assert_allclose(d[21:], 0.0, atol=1e-5)
    assert add_deltas(f[:, :1]).shape == (63, 1)


# -- the gate --------------------------------------------------------------------------------
def _bursts(onsets_s: list[float], length_s: float = 0.15, seconds: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(3)
    y = rng.normal(0, 0.003, int(seconds * SR))
    for t0 in onsets_s:
        i, n = int(t0 * SR), int(length_s * SR)
        y[i : i + n] += rng.normal(0, 0.2, n)
    return y.astype(np.float32)


@pytest.mark.parametrize("envelope", ["rms", "hilbert"])
def test_gate_finds_known_bursts(envelope: str) -> None:
    onsets = [0.2, 0.9, 1.5]
    y = _bursts(onsets)
    res = noise_gate(y, SR, NoiseGate(envelope=envelope), hop=240)
    assert res.warning is None and len(res.mask) == 1 + len(y) // 240
    edges = np.flatnonzero(np.diff(res.mask.astype(int)) == 1) + 1
    assert len(edges) == 3
    found = edges * 240 / SR
    np.testing.assert_allclose(found, onsets, atol=0.035)  # within two 15-ms frames
    kept_s = res.mask.sum() * 240 / SR
    assert 0.40 < kept_s < 0.62  # 3 x 0.15 s of burst, give or take two frames per edge


def test_gate_drops_events_shorter_than_min_length() -> None:
    y = _bursts([0.5], length_s=0.01)  # a 10 ms click
    y[int(1.2 * SR) : int(1.5 * SR)] += 0.2  # and a 300 ms event
    res = noise_gate(y, SR, NoiseGate(min_event_s=0.045), hop=240)
    opened = np.flatnonzero(res.mask) * 240 / SR
    assert opened.min() > 1.1 and opened.max() < 1.6


def test_gate_keeps_a_quiet_clip_whole_with_a_warning() -> None:
    y = np.random.default_rng(0).normal(0, 0.003, SR).astype(np.float32)  # only noise
    res = noise_gate(y, SR, NoiseGate(threshold_db=30.0), hop=240)
    assert res.mask.all() and res.warning and "kept whole" in res.warning
    silent = noise_gate(np.zeros(SR, np.float32), SR, NoiseGate(), hop=240)
    assert silent.mask.all() and silent.warning


# -- splits ----------------------------------------------------------------------------------
def _items(n_contents: int = 4, takes: int = 20, actions: int = 4):
    groups, strata = [], []
    for c in range(n_contents):
        for t in range(takes):
            for _ in range(actions):
                groups.append((f"c{c}", t))
                strata.append(f"c{c}")
    return groups, strata


def test_splits_grouped_stratified_deterministic() -> None:
    groups, strata = _items()
    splits = assign_splits(groups, strata, (0.6, 0.2, 0.2), seed=0)
    assert splits == assign_splits(groups, strata, (0.6, 0.2, 0.2), seed=0)
    assert splits != assign_splits(groups, strata, (0.6, 0.2, 0.2), seed=1)
    where: dict = {}
    for g, s in zip(groups, splits, strict=True):
        where.setdefault(g, set()).add(s)
    assert all(len(v) == 1 for v in where.values())  # never one take in two splits
    for c in range(4):
        counts = [
            sum(1 for (o, _), v in where.items() if o == f"c{c}" and s in v)
            for s in ("train", "val", "test")
        ]
        assert counts == [12, 4, 4]


def test_small_strata_still_get_train_and_test() -> None:
    groups, strata = _items(n_contents=2, takes=3, actions=1)
    splits = assign_splits(groups, strata, (0.6, 0.2, 0.2))
    for c in ("c0", "c1"):
        mine = sorted(s for (o, _), s in zip(groups, splits, strict=True) if o == c)
        assert mine == ["test", "train", "val"]


def test_folds_grouped_and_balanced() -> None:
    groups, strata = _items(takes=8)
    folds = assign_folds(groups, strata, k=4, seed=0)
    per_group: dict = {}
    for g, f in zip(groups, folds, strict=True):
        per_group.setdefault(g, set()).add(int(f))
    assert all(len(v) == 1 for v in per_group.values())
    for c in range(4):
        fs = [next(iter(v)) for (o, _), v in per_group.items() if o == f"c{c}"]
        assert sorted(np.bincount(fs, minlength=4).tolist()) == [2, 2, 2, 2]
    with pytest.raises(ValueError):
        assign_folds(groups, strata, k=1)


# -- decisions -------------------------------------------------------------------------------
def test_vote_and_fusion() -> None:
    p = np.array(
        [[0.6, 0.4, 0.0], [0.6, 0.4, 0.0], [0.0, 0.9, 0.1], [0.0, 0.95, 0.05]], dtype=float
    )
    cls, post = decide(p, "vote")  # 2-2 tie: class 1 has the larger summed probability
    assert cls == 1 and np.isclose(post.sum(), 1) and np.isclose(post[0], 0.5)
    cls, post = decide(p, "fusion")  # log-sum: class 0 has a zero -> class 1
    assert cls == 1 and np.isclose(post.sum(), 1)
    assert decide(np.array([0.2, 0.8]), "vote")[0] == 1
    with pytest.raises(ValueError):
        decide(p, "mean")
    confident_minority = np.array([[0.34, 0.33, 0.33]] * 3 + [[0.0, 1.0, 0.0]])
    assert decide(confident_minority, "vote")[0] == 0
    assert decide(confident_minority, "fusion")[0] == 1


def test_feature_spec_refuses_what_its_kind_cannot_do() -> None:
    from avgcli.audio.frontend import FeatureSpec

    m, g = MfccSettings(), NoiseGate(enabled=False)
    with pytest.raises(ValueError, match="deltas"):
        FeatureSpec(16000, m, g, kind="logmel", deltas=True)
    with pytest.raises(ValueError, match="noise-floor"):
        FeatureSpec(16000, m, g, kind="mfcc", floor=True)
    with pytest.raises(ValueError, match="kind"):
        FeatureSpec(16000, m, g, kind="cqt")  # type: ignore[arg-type]
    assert FeatureSpec(16000, m, g, kind="mfcc", deltas=True).n_features == 3 * m.n_mfcc
