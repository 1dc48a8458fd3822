"""On-the-fly photometric augmentation of training images (the grounding network's).

Every recorded scene is one fixed picture; a network that sees it six times learns its exact
light and noise. Each training step therefore redraws, per image:

* a brightness gain ``g ~ U(1 - b, 1 + b)`` and per-channel colour gains ``U(1 - c, 1 + c)``;
* a contrast change about the image mean, ``x' = m + k (x - m)``, ``k ~ U(1 - b, 1 + b)``;
* with probability ``blur_p`` a 3 x 3 Gaussian blur (sigma 0.8 px);
* Gaussian pixel noise, sigma ``U(0, noise)`` (in [0, 1] units);
* ``erase`` rectangles (random erasing, Zhong et al. 2020), each 4-10 % of the image side
  (smaller than a bottle), filled with one random grey: parts of objects go missing, as
  when a neighbour hides them.

Boxes do not move (no geometric change), so the labels stay exact. The ranges stay inside
what the randomised training look draws (docs/sim.md), far from the shifted test look.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class Photometric:
    """Augmentation strengths; see the module docstring."""

    brightness: float = 0.2
    colour: float = 0.06
    blur_p: float = 0.3
    noise: float = 4.0 / 255.0
    erase: int = 2


def _gaussian_3x3(sigma: float = 0.8) -> torch.Tensor:
    t = torch.tensor([-1.0, 0.0, 1.0])
    k1 = torch.exp(-(t**2) / (2 * sigma**2))
    k = torch.outer(k1, k1)
    return (k / k.sum()).expand(3, 1, 3, 3).contiguous()


def photometric(x: torch.Tensor, aug: Photometric, gen: torch.Generator) -> torch.Tensor:
    """Augment a batch ``x: (B, 3, H, W)`` float in [0, 1]; returns a new tensor, same shape."""
    B, C, H, W = x.shape

    def u(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=gen)

    gain = u(1 - aug.brightness, 1 + aug.brightness, B, 1, 1, 1)
    gain = gain * u(1 - aug.colour, 1 + aug.colour, B, C, 1, 1)
    y = x * gain
    mean = y.mean(dim=(1, 2, 3), keepdim=True)
    y = mean + u(1 - aug.brightness, 1 + aug.brightness, B, 1, 1, 1) * (y - mean)
    blur = torch.rand(B, generator=gen) < aug.blur_p
    if bool(blur.any()):
        y[blur] = F.conv2d(F.pad(y[blur], (1, 1, 1, 1), mode="replicate"), _gaussian_3x3(),
                           groups=C)
    y = y + torch.randn(y.shape, generator=gen) * u(0.0, aug.noise, B, 1, 1, 1)
    for b in range(B):
        for _ in range(aug.erase):
            h = int(u(0.04, 0.1, 1) * H)
            w = int(u(0.04, 0.1, 1) * W)
            top = int(torch.randint(0, H - h + 1, (1,), generator=gen))
            left = int(torch.randint(0, W - w + 1, (1,), generator=gen))
            y[b, :, top : top + h, left : left + w] = float(u(0.2, 0.8, 1))
    return y.clamp_(0.0, 1.0)
