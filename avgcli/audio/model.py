"""The sound classifier (paper, Auditory Model): MFCC frames -> Bi-GRU -> softmax.

One readable file. A clip arrives as a padded batch of normalised feature frames
``x: (batch, n_frames, n_features)`` with its true lengths ``lengths: (batch,)`` (frames that
the noise gate kept), and leaves as logits ``(batch, n_classes)``.

``paper`` configuration: the GRU runs forward and backward over the frames; the last hidden
state of each direction (forward at the clip's last real frame, backward at its first) is
concatenated and mapped to the classes by one linear layer; the softmax is in the loss.

Options used by the ``best`` recipe (all off in ``paper``):

* ``frontend="cnn"``: two 1-D convolutions over time (kernel 5, GELU, batch norm) in front of
  the GRU — a local spectro-temporal detector for impact transients;
* ``pooling="meanmax"``: masked mean and max of the GRU outputs over time instead of the last
  states, so every frame votes, not only the ends;
* ``members=N``: an ensemble of N such networks trained from different seeds; its output is
  the log of their mean softmax (:class:`Ensemble`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence


@dataclass
class ModelConfig:
    """Shape of the classifier. Stored in the model folder as ``config.json["model"]``."""

    n_features: int
    n_classes: int
    hidden: int = 64
    layers: int = 1
    dropout: float = 0.0
    frontend: Literal["none", "cnn"] = "none"
    frontend_channels: int = 64
    pooling: Literal["last", "meanmax"] = "last"
    members: int = 1

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ModelConfig:
        return cls(**d)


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
        self.gru = nn.GRU(
            input_size=n_in,
            hidden_size=cfg.hidden,
            num_layers=cfg.layers,
            batch_first=True,
            bidirectional=True,
            dropout=cfg.dropout if cfg.layers > 1 else 0.0,
        )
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
        lengths_cpu = lengths.to("cpu", torch.int64)
        mask = torch.arange(t, device=x.device)[None, :] < lengths.to(x.device)[:, None]
        if self.frontend is not None:
            x = self.frontend(x, mask)
        packed = pack_padded_sequence(x, lengths_cpu, batch_first=True, enforce_sorted=False)
        out, h_n = self.gru(packed)
        if self.cfg.pooling == "last":
            # h_n: (layers * 2, batch, hidden); the top layer's forward and backward states.
            feat = torch.cat([h_n[-2], h_n[-1]], dim=1)
        else:
            seq, _ = pad_packed_sequence(out, batch_first=True, total_length=t)  # (B, T, 2H)
            m = mask[:, :, None].to(seq.dtype)
            mean = (seq * m).sum(1) / m.sum(1).clamp(min=1.0)
            mx = seq.masked_fill(~mask[:, :, None], float("-inf")).amax(1)
            feat = torch.cat([mean, mx], dim=1)
        return self.head(self.drop(feat))


class Ensemble(nn.Module):
    """N classifiers; ``forward`` returns ``log(mean_i softmax_i)``, so a softmax of it is the
    members' mean posterior."""

    def __init__(self, members: list[BiGRUClassifier]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)
        self.cfg = members[0].cfg

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        probs = torch.stack([torch.softmax(m(x, lengths), dim=1) for m in self.members])
        return torch.log(probs.mean(0).clamp(min=1e-12))


def build_model(cfg: ModelConfig) -> BiGRUClassifier | Ensemble:
    """The network a config describes (an :class:`Ensemble` when ``members > 1``)."""
    if cfg.members > 1:
        return Ensemble([BiGRUClassifier(cfg) for _ in range(cfg.members)])
    return BiGRUClassifier(cfg)


def pad_batch(
    seqs: list[torch.Tensor] | list[Any],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack ``[(n_frames_i, n_features)]`` into ``(batch, max_frames, n_features)`` + lengths."""
    tensors = [torch.as_tensor(s, dtype=torch.float32) for s in seqs]
    lengths = torch.tensor([len(s) for s in tensors], dtype=torch.int64)
    x = nn.utils.rnn.pad_sequence(tensors, batch_first=True)
    return x, lengths
