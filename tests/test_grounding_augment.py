"""The grounding network's photometric augmentation: what it changes and what it keeps."""

from __future__ import annotations

import torch

from avgcli.grounding.augment import Photometric, photometric


def _batch() -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.rand(4, 3, 64, 64, generator=g)


def test_same_stream_same_images_and_range_kept() -> None:
    x = _batch()
    a = photometric(x, Photometric(), torch.Generator().manual_seed(1))
    b = photometric(x, Photometric(), torch.Generator().manual_seed(1))
    c = photometric(x, Photometric(), torch.Generator().manual_seed(2))
    assert a.shape == x.shape and torch.equal(a, b) and not torch.equal(a, c)
    assert float(a.min()) >= 0.0 and float(a.max()) <= 1.0
    assert torch.equal(x, _batch())  # the input is left as it was


def test_erased_patches_are_flat_and_smaller_than_a_bottle() -> None:
    """Without light, blur and noise, only the erased patches change: each a flat grey square
    of 4-10 % of the image side (a 256-px scene's bottle is about 30 px, 12 %)."""
    x = _batch()
    only_erase = Photometric(brightness=0.0, colour=0.0, blur_p=0.0, noise=0.0, erase=1)
    y = photometric(x, only_erase, torch.Generator().manual_seed(3))
    for b in range(len(x)):
        changed = ((y[b] - x[b]).abs() > 1e-5).any(0)  # beyond float rounding
        rows, cols = changed.any(1).nonzero().flatten(), changed.any(0).nonzero().flatten()
        h, w = int(rows.max() - rows.min() + 1), int(cols.max() - cols.min() + 1)
        assert 2 <= h <= 7 and 2 <= w <= 7  # 4-10 % of 64 px
        patch = y[b, :, rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
        assert float(patch.std()) < 1e-6


def test_nothing_asked_nothing_changed() -> None:
    x = _batch()
    none = Photometric(brightness=0.0, colour=0.0, blur_p=0.0, noise=0.0, erase=0)
    assert torch.allclose(photometric(x, none, torch.Generator().manual_seed(4)), x)
