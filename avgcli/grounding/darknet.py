"""Darknet-53 with a YOLOv3 feature pyramid (paper: "Visual Model"; FAOA's visual backbone).

Full configuration (``width=1``, ``blocks=(1, 2, 8, 8, 4)``): at 256 x 256 the three
pyramid levels f_v_1, f_v_2, f_v_3 are 8 x 8 x 1024, 16 x 16 x 512 and 32 x 32 x 256.
``width`` scales every channel count, ``blocks`` the residual blocks per stage and
``neck_depth`` the 1x1/3x3 pairs per pyramid level; the default CPU configuration is
``width=1/8, blocks=(1, 1, 2, 2, 1), neck_depth=1``.

``stem_stride=2`` moves the first stage's stride-2 step into the stem: the stem's 3x3 conv
runs at stride 2 and the first stage's 3x3 at stride 1, so the outputs keep strides 8/16/32
and the same parameters, but nothing runs at the input's full resolution (the stem's
BatchNorm and LeakyReLU over 8 x 256 x 256 per image were a tenth of a training step at width
1/8, memory traffic rather than arithmetic; ``benchmarks/train_cost.py``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def ch(c: int, width: float) -> int:
    """Channels ``c`` scaled by ``width`` (at least 8)."""
    return max(8, round(c * width))


class ConvBN(nn.Sequential):
    """Conv (no bias) + BatchNorm + LeakyReLU(0.1), 'same' padding."""

    def __init__(self, c_in: int, c_out: int, k: int = 3, stride: int = 1) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, k, stride, k // 2, bias=False),
            nn.BatchNorm2d(c_out),
            nn.LeakyReLU(0.1, inplace=True),
        )


class Residual(nn.Module):
    """Darknet residual block: 1x1 to c/2, 3x3 back to c, plus the input."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.reduce = ConvBN(c, c // 2, 1)
        self.expand = ConvBN(c // 2, c, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.expand(self.reduce(x))


class Darknet53(nn.Module):
    """Stem 3x3/32, then five stages (3x3 stride 2 to 64/128/256/512/1024, residual blocks).

    ``forward(x (B, 3, H, W))`` -> ``(C3, C4, C5)`` at strides 8, 16, 32.
    ``stem_stride``: 1 as in Darknet-53, or 2 (see the module doc).
    """

    def __init__(
        self, width: float = 1.0, blocks: tuple[int, ...] = (1, 2, 8, 8, 4), stem_stride: int = 1
    ) -> None:
        super().__init__()
        if stem_stride not in (1, 2):
            raise ValueError(f"stem_stride must be 1 or 2, not {stem_stride}")
        self.channels = [ch(c, width) for c in (64, 128, 256, 512, 1024)]
        self.stem = ConvBN(3, ch(32, width), 3, stem_stride)
        stages = []
        c_prev = ch(32, width)
        for i, (c, n) in enumerate(zip(self.channels, blocks, strict=True)):
            down = 2 if i > 0 or stem_stride == 1 else 1
            stages.append(
                nn.Sequential(ConvBN(c_prev, c, 3, down), *[Residual(c) for _ in range(n)])
            )
            c_prev = c
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats[2], feats[3], feats[4]


def conv_set(c_in: int, c: int, depth: int) -> nn.Sequential:
    """YOLOv3 neck block: ``depth`` pairs of 1x1 (c/2) and 3x3 (c) convolutions."""
    layers: list[nn.Module] = []
    for _ in range(depth):
        layers += [ConvBN(c_in, c // 2, 1), ConvBN(c // 2, c, 3)]
        c_in = c
    return nn.Sequential(*layers)


class FeaturePyramid(nn.Module):
    """Top-down YOLOv3 pyramid on (C3, C4, C5).

    ``forward`` -> ``[f_v_1, f_v_2, f_v_3]``: strides 32, 16, 8 with 1024, 512, 256 channels
    at full width.
    """

    def __init__(self, in_channels: list[int], width: float = 1.0, depth: int = 3) -> None:
        super().__init__()
        c3, c4, c5 = in_channels[2], in_channels[3], in_channels[4]
        self.out_channels = [ch(1024, width), ch(512, width), ch(256, width)]
        o1, o2, o3 = self.out_channels
        self.level1 = conv_set(c5, o1, depth)
        self.lateral1 = ConvBN(o1, o2 // 2, 1)
        self.level2 = conv_set(o2 // 2 + c4, o2, depth)
        self.lateral2 = ConvBN(o2, o3 // 2, 1)
        self.level3 = conv_set(o3 // 2 + c3, o3, depth)

    def forward(self, feats: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> list[torch.Tensor]:
        c3, c4, c5 = feats
        p1 = self.level1(c5)
        p2 = self.level2(torch.cat([F.interpolate(self.lateral1(p1), scale_factor=2.0), c4], 1))
        p3 = self.level3(torch.cat([F.interpolate(self.lateral2(p2), scale_factor=2.0), c3], 1))
        return [p1, p2, p3]
