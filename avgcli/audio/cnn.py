"""The ``best`` recipe's sound classifier: a small 2-D CNN over the log-mel spectrogram.

One readable file. A clip arrives like it does for the Bi-GRU (:mod:`avgcli.audio.model`), as
a padded batch of normalised frames ``x: (batch, n_frames, n_maps * n_mels)`` with true
lengths ``lengths: (batch,)``, and leaves as logits ``(batch, n_classes)``. The frames hold
``n_maps`` spectrogram maps side by side (map 0: log-mel in dB; map 1, with the recipe's
``floor``: the same minus each band's median over the clip, i.e. how far a cell rises above
that band's noise floor; :func:`avgcli.audio.frontend.add_floor_map`).

Why a 2-D CNN: under the lab's ego-noise the quiet contents (alcohol's bubbles, the cicada
slough's rustle) leave only sparse time-frequency cells above the noise (2-6 % of the cells in
the simulator at −2 dB). A 3 × 3 convolution over (frequency, time) sees such a cell and its
neighbours in both directions; MFCCs spread a narrow-band burst over all coefficients.

    h = x.view(B, T, M, F).permute(0, 2, 3, 1)            (B, maps, mel bands, frames)
    h = block_1(h)   conv 3x3 stride (2, s) → conv 3x3    (B, C, F/2, T/s),  then avg-pool 2
    h = block_2(h)   conv 3x3 → conv 3x3                  (B, 2C, F/4, T/2s), then avg-pool 2
    h = block_3(h)   conv 3x3 → conv 3x3                  (B, 4C, F/8, T/4s)
    e = mean over frequency                               (B, 4C, T/4s)
    z = [masked mean_t e, masked max_t e]                 (B, 8C)
    logits = W · dropout(z) + b

Averaging over frequency makes the features blind to *where* a pattern lies in the spectrum
(a knock at 400 Hz and the same knock at 1.1 kHz pool alike); ``freq_pool="bands"`` (the
``best-bands`` recipe) keeps the bands.

``s`` is ``time_stride``: 2 in the ``best`` recipe, so that every layer after the first runs
on half the frames (30 ms apart instead of the front end's 15 ms hop) and a training step
costs half (docs/results.md); models trained with 1 (earlier releases) load as they were.
Every convolution is followed by batch norm and a GELU. The convolutions keep their weights,
and the maps they read, in ``channels_last`` (NHWC) order: on a CPU the oneDNN kernels run a
training step of this network about 7 % faster so (docs/results.md). ``lengths`` shrink with
the time stride and pooling (⌈T/4s⌉ valid frames, at least one), so padding never enters the
pooled features.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from avgcli.audio.netconfig import ModelConfig


def _conv(c_in: int, c_out: int, stride: tuple[int, int] = (1, 1)) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1), nn.BatchNorm2d(c_out), nn.GELU()]


class SpecCNN(nn.Module):
    """Log-mel maps -> three conv blocks -> mean over frequency -> mean+max over time -> linear."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        if cfg.n_features % cfg.n_maps:
            raise ValueError(f"n_features {cfg.n_features} is not n_maps {cfg.n_maps} x n_mels")
        self.cfg = cfg
        self.n_mels = cfg.n_features // cfg.n_maps
        c = cfg.channels
        if cfg.time_stride not in (1, 2):
            raise ValueError(f"time_stride {cfg.time_stride} is not 1 or 2")
        self.block1 = nn.Sequential(
            *_conv(cfg.n_maps, c, stride=(2, cfg.time_stride)), *_conv(c, c)
        )
        self.block2 = nn.Sequential(*_conv(c, 2 * c), *_conv(2 * c, 2 * c))
        self.block3 = nn.Sequential(*_conv(2 * c, 4 * c), *_conv(4 * c, 4 * c))
        self.drop = nn.Dropout(cfg.dropout)
        if cfg.freq_pool not in ("mean", "bands"):
            raise ValueError(f"freq_pool {cfg.freq_pool!r} is not 'mean' or 'bands'")
        bands = -(-self.n_mels // 8) if cfg.freq_pool == "bands" else 1  # ceil(F/8)
        self.head = nn.Linear(8 * c * bands, cfg.n_classes)
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Logits ``(batch, n_classes)`` of ``x: (batch, n_frames, n_maps * n_mels)``."""
        B, T, _ = x.shape
        lengths = lengths.to(x.device, torch.int64)
        keep = torch.arange(T, device=x.device)[None, :] < lengths[:, None]  # (B, T)
        h = (x * keep[:, :, None]).view(B, T, self.cfg.n_maps, self.n_mels).permute(0, 2, 3, 1)
        h = h.contiguous(memory_format=torch.channels_last)
        h = F.avg_pool2d(self.block1(h), 2, ceil_mode=True)
        h = F.avg_pool2d(self.block2(h), 2, ceil_mode=True)
        h = self.block3(h)  # (B, 4C, F/8, T')
        if self.cfg.freq_pool == "bands":  # keep where in frequency: (B, 4C * F/8, T')
            e = h.reshape(B, -1, h.shape[3])
        else:
            e = h.mean(dim=2)  # (B, 4C, T')
        t_out = e.shape[2]
        s = self.cfg.time_stride
        valid = torch.clamp((lengths + 4 * s - 1) // (4 * s), 1, t_out)  # after stride and pools
        m = torch.arange(t_out, device=x.device)[None, :] < valid[:, None]  # (B, T')
        mean = (e * m[:, None, :]).sum(2) / valid[:, None].to(e.dtype)
        mx = e.masked_fill(~m[:, None, :], float("-inf")).amax(2)
        return self.head(self.drop(torch.cat([mean, mx], dim=1)))
