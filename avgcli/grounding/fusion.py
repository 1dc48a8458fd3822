"""Visual-language fusion (paper: "Visual Model", eq. f_m_i; MCN/SimREC's SimpleFusion).

    f_m_i = LeakyReLU(f_t W_t) (.) LeakyReLU(BN(f_v_i W_v_i))     per pyramid level i

then the levels are merged coarse to fine with 2x upsampling (MCN): the 8 x 8 map is
upsampled, concatenated with the 16 x 16 one (and an x/y coordinate map, as in FAOA), mixed
by a 1x1 conv, upsampled again and mixed with the 32 x 32 one -> f_m at stride 8. (Spatial
context comes from the backbone's receptive field and from the region attention.)

Computed where it is cheapest, with the same parameters and the same result: BN(f_v W_v) depends
on the image only, so it is computed once per image, not once per expression (an image comes
with several expressions in training); and a merge's 1x1 conv over the concatenation splits
into one conv per part, W [up(x); m; xy] = up(W_x x) + W_m m + W_xy xy, where a 1x1 conv
commutes with the nearest 2x upsampling (so W_x runs on the coarse map, 4x fewer positions)
and W_xy xy is one map for the whole batch. The grounding step is about a quarter faster on CPU
(benchmarks/train_cost.py).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from avgcli.grounding.darknet import ConvBN


def coord_map(batch: int, h: int, w: int, device: torch.device) -> torch.Tensor:
    """``(batch, 2, h, w)`` pixel-centre coordinates in [-1, 1] (x, then y)."""
    ys = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h * 2 - 1
    xs = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w * 2 - 1
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), 0)
    return grid[None].expand(batch, -1, -1, -1)


class LevelFusion(nn.Module):
    """f_m_i = LeakyReLU(f_t W_t) (.) LeakyReLU(BN(W_v_i f_v_i)), D channels."""

    def __init__(self, text_dim: int, vis_channels: int, dim: int) -> None:
        super().__init__()
        self.W_t = nn.Linear(text_dim, dim)
        self.W_v = nn.Sequential(nn.Conv2d(vis_channels, dim, 1, bias=False), nn.BatchNorm2d(dim))

    def visual(self, f_v: torch.Tensor) -> torch.Tensor:
        """LeakyReLU(BN(W_v_i f_v_i)): ``f_v`` (B, C_i, h, w) -> (B, D, h, w)."""
        return F.leaky_relu(self.W_v(f_v), 0.1)

    def text(self, f_t: torch.Tensor) -> torch.Tensor:
        """LeakyReLU(f_t W_t): ``f_t`` (E, T) -> (E, D, 1, 1)."""
        return F.leaky_relu(self.W_t(f_t), 0.1)[:, :, None, None]

    def forward(self, f_v: torch.Tensor, f_t: torch.Tensor) -> torch.Tensor:
        """``f_v`` (E, C_i, h, w), ``f_t`` (E, T) -> ``f_m_i`` (E, D, h, w)."""
        return self.text(f_t) * self.visual(f_v)


def merge(block: nn.Sequential, coarse: torch.Tensor, fine: torch.Tensor) -> torch.Tensor:
    """``block`` (ConvBN, 1x1 over 2D + 2 channels) of [up2(coarse); fine; xy], computed as
    up2(W_x coarse) + W_m fine + W_xy xy: ``coarse`` (E, D, h, w), ``fine`` (E, D, 2h, 2w) ->
    (E, D_out, 2h, 2w)."""
    conv, bn, act = block[0], block[1], block[2]
    assert isinstance(conv, nn.Conv2d)
    W, d = conv.weight, coarse.shape[1]
    h, w = fine.shape[2], fine.shape[3]
    xy = F.conv2d(coord_map(1, h, w, fine.device).to(fine.dtype), W[:, 2 * d :])
    y = F.interpolate(F.conv2d(coarse, W[:, :d]), scale_factor=2.0)
    return act(bn(y + F.conv2d(fine, W[:, d : 2 * d]) + xy))


class PyramidFusion(nn.Module):
    """Fuse every level with f_t and merge them to one stride-8 map f_m (E, D, H/8, W/8)."""

    def __init__(self, text_dim: int, vis_channels: list[int], dim: int) -> None:
        super().__init__()
        self.levels = nn.ModuleList([LevelFusion(text_dim, c, dim) for c in vis_channels])
        self.merge2 = ConvBN(2 * dim + 2, dim, 1)
        self.merge3 = ConvBN(2 * dim + 2, dim, 1)

    def forward(
        self, f_v: list[torch.Tensor], f_t: torch.Tensor, img_index: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``f_v`` [(B, C_i, h_i, w_i)] per image, ``f_t`` (E, T), ``img_index`` (E,) the image
        of each expression (None: ``f_v`` is per expression already) -> f_m (E, D, H/8, W/8)."""
        m = []
        for fuse, f in zip(self.levels, f_v, strict=True):
            assert isinstance(fuse, LevelFusion)
            v = fuse.visual(f)  # once per image
            m.append(fuse.text(f_t) * (v if img_index is None else v[img_index]))
        m1, m2, m3 = m
        return merge(self.merge3, merge(self.merge2, m1, m2), m3)

    def as_written(
        self, f_v: list[torch.Tensor], f_t: torch.Tensor, img_index: torch.Tensor
    ) -> torch.Tensor:
        """The same f_m as :meth:`forward`, computed as the equations read: every level once
        per expression, each merge a 1x1 convolution over the concatenation [up2(x); m; xy].
        Kept as the statement ``forward`` is checked against (tests) and timed against
        (``benchmarks/train_cost.py``); 35 % slower per training step."""
        m1, m2, m3 = (lvl(v[img_index], f_t) for lvl, v in zip(self.levels, f_v, strict=True))
        x = F.interpolate(m1, scale_factor=2.0)
        xy = coord_map(len(x), m2.shape[2], m2.shape[3], x.device)
        x = self.merge2(torch.cat([x, m2, xy], 1))
        x = F.interpolate(x, scale_factor=2.0)
        xy = coord_map(len(x), m3.shape[2], m3.shape[3], x.device)
        return self.merge3(torch.cat([x, m3, xy], 1))
