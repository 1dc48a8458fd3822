"""The sound classifier (paper, Auditory Model): MFCC frames -> Bi-GRU -> softmax.

One readable file. A clip arrives as a padded batch of normalised feature frames
``x: (batch, n_frames, n_features)`` with its true lengths ``lengths: (batch,)`` (frames that
the noise gate kept), and leaves as logits ``(batch, n_classes)``.

``paper`` configuration: the GRU runs forward and backward over the frames; the last hidden
state of each direction (forward at the clip's last real frame, backward at its first) is
concatenated and mapped to the classes by one linear layer; the softmax is in the loss.

The bidirectional GRU (:class:`BiGRU`) runs on the padded batch and reads each clip backwards
*within its own length*, so padding never enters a state: the numbers of a packed sequence,
at about a third of its cost on the CPU (a packed backward pass was 3.5x slower).

Options used by the ``best`` recipe (all off in ``paper``):

* ``frontend="cnn"``: two 1-D convolutions over time (kernel 5, GELU, batch norm) in front of
  the GRU — a local spectro-temporal detector for impact transients;
* ``pooling="meanmax"``: masked mean and max of the GRU outputs over time instead of the last
  states, so every frame votes, not only the ends;
* ``members=N``: an ensemble of N such networks trained from different seeds; its output is
  the log of their mean softmax (:class:`Ensemble`).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from avgcli.audio.netconfig import ModelConfig


class ConvFrontEnd(nn.Module):
    """Two same-length 1-D convolutions over time: ``(B, T, F) -> (B, T, C)``."""

    def __init__(self, n_in: int, channels: int, dropout: float) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(n_in, channels, kernel_size=5, padding=2)
        self.bn1 = nn.BatchNorm1d(channels)
        self.conv2 = nn.Conv1d(channels, channels, kernel_size=5, padding=2)
        self.bn2 = nn.BatchNorm1d(channels)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        m = mask[:, None, :].to(x.dtype)  # (B, 1, T): keep padding at zero between layers
        h = x.transpose(1, 2) * m  # (B, F, T)
        h = F.gelu(self.bn1(self.conv1(h))) * m
        h = F.gelu(self.bn2(self.conv2(h))) * m
        return self.drop(h.transpose(1, 2))


class BiGRU(nn.Module):
    """Bidirectional, multi-layer GRU over a padded batch, exact for each clip's length.

    Per layer k, with ``rev`` reversing each clip within its length (frames past the length
    stay where they are):

        h_fwd = GRU_fwd_k(x)                      forward in time
        h_bwd = rev(GRU_bwd_k(rev(x)))            backward in time, padding read last
        x     = [h_fwd, h_bwd]                    (dropout between layers when training)

    Returns the top layer's outputs ``(B, T, 2H)`` (zero past each length) and its final
    states ``(B, 2H)``: forward at the last real frame, backward at the first. Parameters are
    stored as ``fwd.k.*`` / ``bwd.k.*``; a state dict of ``nn.GRU(bidirectional=True)`` (older
    model folders) is renamed on load.
    """

    def __init__(self, n_in: int, hidden: int, layers: int, dropout: float) -> None:
        super().__init__()
        sizes = [n_in] + [2 * hidden] * (layers - 1)
        self.fwd = nn.ModuleList(nn.GRU(n, hidden, batch_first=True) for n in sizes)
        self.bwd = nn.ModuleList(nn.GRU(n, hidden, batch_first=True) for n in sizes)
        self.dropout = dropout
        self._register_load_state_dict_pre_hook(_rename_packed_gru_keys)

    def forward(
        self, x: torch.Tensor, lengths: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        B, T, _ = x.shape
        t = torch.arange(T, device=x.device)[None, :]
        L = lengths.to(x.device)[:, None]
        rev = torch.where(t < L, L - 1 - t, t)  # (B, T), its own inverse
        keep = mask[:, :, None].to(x.dtype)
        h = x
        for k, (gf, gb) in enumerate(zip(self.fwd, self.bwd, strict=True)):
            if k > 0:
                h = F.dropout(h, self.dropout, self.training)
            of, _ = gf(h)
            idx = rev[:, :, None].expand(-1, -1, h.shape[2])
            ob, _ = gb(h.gather(1, idx))
            ob = ob.gather(1, rev[:, :, None].expand(-1, -1, ob.shape[2]))
            h = torch.cat([of, ob], dim=2) * keep
        H = h.shape[2] // 2
        last_f = h[torch.arange(B, device=x.device), lengths.to(x.device) - 1, :H]
        return h, torch.cat([last_f, h[:, 0, H:]], dim=1)


def _rename_packed_gru_keys(state: dict[str, Any], prefix: str, *args: Any) -> None:
    """``gru.weight_ih_l1_reverse`` (nn.GRU, bidirectional) -> ``gru.bwd.1.weight_ih_l0``."""
    for key in [k for k in state if k.startswith(prefix)]:
        name = key[len(prefix) :]
        if "." in name or "_l" not in name:
            continue
        base, _, rest = name.partition("_l")
        layer, _, reverse = rest.partition("_")
        side = "bwd" if reverse == "reverse" else "fwd"
        state[f"{prefix}{side}.{layer}.{base}_l0"] = state.pop(key)


class BiGRUClassifier(nn.Module):
    """MFCC frames -> (optional CNN) -> Bi-GRU -> pooling -> linear -> logits."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        n_in = cfg.n_features
        self.frontend: ConvFrontEnd | None = None
        if cfg.frontend == "cnn":
            self.frontend = ConvFrontEnd(n_in, cfg.frontend_channels, cfg.dropout)
            n_in = cfg.frontend_channels
        self.gru = BiGRU(n_in, cfg.hidden, cfg.layers, cfg.dropout if cfg.layers > 1 else 0.0)
        n_out = 2 * cfg.hidden * (2 if cfg.pooling == "meanmax" else 1)
        self.drop = nn.Dropout(cfg.dropout)
        self.head = nn.Linear(n_out, cfg.n_classes)

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Logits for a padded batch.

        Parameters
        ----------
        x : torch.Tensor
            ``(batch, n_frames, n_features)`` normalised features, zero past each length.
        lengths : torch.Tensor
            ``(batch,)`` int64, frames per clip (>= 1), on the CPU or x's device.

        Returns
        -------
        torch.Tensor
            ``(batch, n_classes)`` logits.
        """
        t = x.shape[1]
        lengths = lengths.to(x.device, torch.int64)
        mask = torch.arange(t, device=x.device)[None, :] < lengths[:, None]
        if self.frontend is not None:
            x = self.frontend(x, mask)
        seq, last = self.gru(x, lengths, mask)  # (B, T, 2H), (B, 2H)
        if self.cfg.pooling == "last":
            feat = last  # the top layer's forward and backward final states
        else:
            m = mask[:, :, None].to(seq.dtype)
            mean = (seq * m).sum(1) / m.sum(1).clamp(min=1.0)
            mx = seq.masked_fill(~mask[:, :, None], float("-inf")).amax(1)
            feat = torch.cat([mean, mx], dim=1)
        return self.head(self.drop(feat))
