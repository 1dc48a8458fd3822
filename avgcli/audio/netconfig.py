"""The shape of a sound classifier: one config for both networks.

:mod:`avgcli.audio.model` (Bi-GRU, the paper's) and :mod:`avgcli.audio.cnn` (2-D CNN, ``best``)
both read it; :mod:`avgcli.audio.networks` builds whichever ``arch`` names.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal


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
    #: ``bigru`` (this file) or ``cnn2d`` (:class:`avgcli.audio.cnn.SpecCNN`, ``best``)
    arch: Literal["bigru", "cnn2d"] = "bigru"
    n_maps: int = 1  # cnn2d: spectrogram maps side by side in a frame
    channels: int = 16  # cnn2d: width of the first conv block
    time_stride: int = 1  # cnn2d: stride over frames of the first convolution (1 or 2)
    #: cnn2d: ``mean`` averages the last block over frequency; ``bands`` keeps its bands
    freq_pool: Literal["mean", "bands"] = "mean"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ModelConfig:
        return cls(**d)
