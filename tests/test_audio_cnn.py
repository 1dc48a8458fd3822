"""The best recipe's 2-D CNN and its log-mel + noise-floor input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avgcli.audio.cnn import SpecCNN
from avgcli.audio.features import TorchMfcc, add_floor_map
from avgcli.audio.frontend import FeatureExtractor, FeatureSpec
from avgcli.audio.netconfig import ModelConfig
from avgcli.audio.networks import build_model
from avgcli.manifest.schema import MfccSettings, NoiseGate


def test_floor_map_is_the_height_above_each_bands_median() -> None:
    logmel = np.tile(np.linspace(-60, -20, 8)[:, None], (1, 50)).astype(np.float32)
    logmel[3, 20] += 15.0  # one faint burst in band 3
    out = add_floor_map(logmel)
    assert out.shape == (16, 50) and np.array_equal(out[:8], logmel)
    floor = out[8:]
    assert floor[3, 20] == 15.0 and np.count_nonzero(floor) == 1  # the level is gone


def test_logmel_features_have_two_maps_of_n_mels() -> None:
    settings = MfccSettings(n_mels=64)
    spec = FeatureSpec(16000, settings, NoiseGate(enabled=False), kind="logmel", floor=True)
    assert spec.n_maps == 2 and spec.n_features == 128
    y = np.random.default_rng(0).normal(0, 0.1, 8000).astype(np.float32)
    (unit,), _ = FeatureExtractor(spec).clips([y])
    assert unit.shape == (1 + 8000 // 240, 128)
    db = TorchMfcc(settings, 16000, logmel=True).clips([y])[0]
    assert np.allclose(unit[:, :64], db.T)
    assert np.allclose(np.median(unit[:, 64:], axis=0), 0, atol=1e-5)
    assert FeatureSpec.from_json(spec.to_json()) == spec


@pytest.mark.parametrize(("stride", "pool"), [(1, "mean"), (2, "mean"), (2, "bands")])
def test_spec_cnn_shapes_and_frames_past_the_length_are_ignored(stride: int, pool: str) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(n_features=2 * 16, n_classes=5, arch="cnn2d", n_maps=2, channels=4,
                      time_stride=stride, freq_pool=pool)  # type: ignore[arg-type]  # fmt: skip
    net = SpecCNN(cfg).eval()
    x = torch.randn(3, 30, 32)
    lengths = torch.tensor([30, 17, 5])
    with torch.no_grad():
        a = net(x, lengths)
        junk = x.clone()
        for i, n in enumerate(lengths.tolist()):
            junk[i, n:] = 100.0
        b = net(junk, lengths)
    assert a.shape == (3, 5) and torch.equal(a, b)
    ens = build_model(ModelConfig(**{**cfg.to_json(), "members": 2}))
    assert len(ens.members) == 2 and isinstance(ens.members[0], SpecCNN)


def test_time_stride_halves_the_frames_and_old_models_keep_stride_one() -> None:
    from avgcli.audio.recipes import get_recipe

    assert get_recipe("best").time_stride == 2 and get_recipe("paper").time_stride == 1
    old = ModelConfig(n_features=32, n_classes=5, arch="cnn2d", n_maps=2, channels=4).to_json()
    del old["time_stride"]  # a model folder written before the field existed
    assert ModelConfig.from_json(old).time_stride == 1
    seen: list[int] = []
    x = torch.randn(2, 134, 32)  # a 2-s clip at the 15-ms hop
    for stride in (1, 2):
        net = SpecCNN(ModelConfig(**{**old, "time_stride": stride})).eval()
        hook = net.block3.register_forward_hook(lambda m, i, o: seen.append(o.shape[-1]))
        with torch.no_grad():
            net(x, torch.tensor([134, 60]))
        hook.remove()
    assert seen == [34, 17]  # frames after block 3: ceil(134 / 4) and ceil(134 / 8)
    with pytest.raises(ValueError, match="time_stride 3"):
        SpecCNN(ModelConfig(**{**old, "time_stride": 3}))


def test_band_pooling_keeps_where_in_frequency_and_old_models_average() -> None:
    old = ModelConfig(n_features=2 * 64, n_classes=5, arch="cnn2d", n_maps=2, channels=4).to_json()
    del old["freq_pool"]  # a model folder written before the field existed
    assert ModelConfig.from_json(old).freq_pool == "mean"
    torch.manual_seed(0)
    mean = SpecCNN(ModelConfig.from_json(old)).eval()
    bands = SpecCNN(ModelConfig(**{**old, "freq_pool": "bands"})).eval()
    assert mean.head.in_features == 8 * 4 and bands.head.in_features == 8 * 4 * 8  # 64 / 8 bands
    got: list[torch.Tensor] = []
    for net in (mean, bands):
        net.head.register_forward_pre_hook(lambda _m, inp: got.append(inp[0]))
    # the same narrow-band burst, low (mel bands 8-15) or high (40-47) in the spectrum
    x = torch.zeros(3, 40, 128)  # row 2 stays silent: the reference for distances
    x[0, 10:30, 8:16] = x[0, 10:30, 64 + 8 : 64 + 16] = 1.0
    x[1, 10:30, 40:48] = x[1, 10:30, 64 + 40 : 64 + 48] = 1.0
    with torch.no_grad():
        for net in (mean, bands):
            net(x, torch.tensor([40, 40, 40]))
    z_mean, z_bands = got
    # averaged over frequency the two bursts look more alike (only the spectrum's edges
    # tell them apart); kept per band they differ as much as a burst differs from silence
    gap = lambda z: float((z[0] - z[1]).norm() / (z[0] - z[2]).norm())  # noqa: E731
    assert gap(z_bands) > 1.0 and gap(z_bands) > 3 * gap(z_mean)  # 1.50 against 0.41
    with pytest.raises(ValueError, match="freq_pool"):
        SpecCNN(ModelConfig(**{**old, "freq_pool": "max"}))  # type: ignore[arg-type]


def test_inference_batch_is_small_for_the_cnn_and_does_not_change_the_answers() -> None:
    from avgcli.audio.classifier import inference_batch, unit_probabilities
    from avgcli.audio.frontend import Normaliser

    torch.manual_seed(0)
    cnn = build_model(ModelConfig(n_features=2 * 16, n_classes=5, arch="cnn2d", n_maps=2,
                                  channels=4, members=2))  # fmt: skip
    gru = build_model(ModelConfig(n_features=8, n_classes=5))
    assert inference_batch(cnn, "cpu") == 16 and inference_batch(gru, "cpu") == 128
    assert inference_batch(cnn, "cuda") == inference_batch(gru, "cuda:1") == 256
    rng = np.random.default_rng(0)
    norm = Normaliser(np.zeros(32, np.float32), np.ones(32, np.float32))
    same = [rng.normal(size=(30, 32)).astype(np.float32) for _ in range(50)]  # 2-s clips alike
    small = unit_probabilities(cnn, same, norm)
    assert small.shape == (50, 5)
    assert np.allclose(small, unit_probabilities(cnn, same, norm, batch_size=128), atol=1e-6)
    # clips of other lengths are padded to their batch's longest: the frames past a clip's end
    # are zeros, but batch norm's shift makes them nonzero for the next convolution
    mixed = [rng.normal(size=(int(n), 32)).astype(np.float32) for n in rng.integers(5, 40, 50)]
    a, b = (unit_probabilities(cnn, mixed, norm, batch_size=k) for k in (16, 128))
    assert np.allclose(a, b, atol=1e-3)
