"""Visual-language fusion (paper: "Visual Model", eq. f_m_i; MCN/SimREC's SimpleFusion).

    f_m_i = LeakyReLU(f_t W_t) (.) LeakyReLU(BN(f_v_i W_v_i))     per pyramid level i

then the levels are merged coarse to fine with 2x upsampling (MCN): the 8 x 8 map is
upsampled, concatenated with the 16 x 16 one (and an x/y coordinate map, as in FAOA), mixed
by a 1x1 conv, upsampled again and mixed with the 32 x 32 one -> f_m at stride 8. (Spatial
context comes from the backbone's receptive field and from the region attention.)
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

    def forward(self, f_v: torch.Tensor, f_t: torch.Tensor) -> torch.Tensor:
        """``f_v`` (E, C_i, h, w), ``f_t`` (E, T) -> ``f_m_i`` (E, D, h, w)."""
        text = F.leaky_relu(self.W_t(f_t), 0.1)[:, :, None, None]
        return text * F.leaky_relu(self.W_v(f_v), 0.1)


class PyramidFusion(nn.Module):
    """Fuse every level with f_t and merge them to one stride-8 map f_m (E, D, H/8, W/8)."""

    def __init__(self, text_dim: int, vis_channels: list[int], dim: int) -> None:
        super().__init__()
        self.levels = nn.ModuleList([LevelFusion(text_dim, c, dim) for c in vis_channels])
        self.merge2 = ConvBN(2 * dim + 2, dim, 1)
        self.merge3 = ConvBN(2 * dim + 2, dim, 1)

    def forward(self, f_v: list[torch.Tensor], f_t: torch.Tensor) -> torch.Tensor:
        m1, m2, m3 = (fuse(v, f_t) for fuse, v in zip(self.levels, f_v, strict=True))
        x = F.interpolate(m1, scale_factor=2.0)
        x = self.merge2(
            torch.cat([x, m2, coord_map(len(x), m2.shape[2], m2.shape[3], x.device)], 1)
        )
        x = F.interpolate(x, scale_factor=2.0)
        return self.merge3(
            torch.cat([x, m3, coord_map(len(x), m3.shape[2], m3.shape[3], x.device)], 1)
        )
