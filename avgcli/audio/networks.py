"""Building a sound classifier from its config: one network or an ensemble of them.

``arch="bigru"`` is :class:`avgcli.audio.model.BiGRUClassifier` (the paper's), ``arch="cnn2d"``
is :class:`avgcli.audio.cnn.SpecCNN` (``best``); ``members > 1`` averages N of them.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from avgcli.audio.cnn import SpecCNN
from avgcli.audio.model import BiGRUClassifier
from avgcli.audio.netconfig import ModelConfig


class Ensemble(nn.Module):
    """N classifiers; ``forward`` returns ``log(mean_i softmax_i)``, so a softmax of it is the
    members' mean posterior."""

    cfg: ModelConfig

    def __init__(self, members: list[nn.Module]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)
        self.cfg = config_of(members[0])

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        probs = torch.stack([torch.softmax(m(x, lengths), dim=1) for m in self.members])
        return torch.log(probs.mean(0).clamp(min=1e-12))


def config_of(model: nn.Module) -> ModelConfig:
    """The :class:`ModelConfig` a classifier (one network or an ensemble) was built from."""
    cfg = model.__dict__.get("cfg")  # a plain attribute, not a parameter or buffer
    if not isinstance(cfg, ModelConfig):
        raise TypeError(f"{type(model).__name__} is not an avg sound classifier (no cfg)")
    return cfg


def build_one(cfg: ModelConfig) -> nn.Module:
    """One network of the architecture ``cfg.arch`` (never an ensemble)."""
    if cfg.arch == "cnn2d":
        return SpecCNN(cfg)
    return BiGRUClassifier(cfg)


def build_model(cfg: ModelConfig) -> nn.Module:
    """The network a config describes (an :class:`Ensemble` when ``members > 1``)."""
    if cfg.members > 1:
        return Ensemble([build_one(cfg) for _ in range(cfg.members)])
    return build_one(cfg)


def pad_batch(
    seqs: list[torch.Tensor] | list[Any],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack ``[(n_frames_i, n_features)]`` into ``(batch, max_frames, n_features)`` + lengths."""
    tensors = [torch.as_tensor(s, dtype=torch.float32) for s in seqs]
    lengths = torch.tensor([len(s) for s in tensors], dtype=torch.int64)
    x = nn.utils.rnn.pad_sequence(tensors, batch_first=True)
    return x, lengths
