"""The grounding network: language model + Darknet-53/FPN + fusion + candidate head + region
attention (the paper's Method section; see docs/grounding.md for the equation-to-code map).

``GroundingNet`` is used in three steps so that one image serves many instructions:
``visual(images)`` once per image, ``text(tokens, lengths)`` once per instruction, and
``ground(visual, f_t, img_index, boxes, classes)`` per (image, instruction) pair.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, TypedDict

import torch
from torch import nn

from avgcli.grounding.attention import RegionAttention
from avgcli.grounding.darknet import Darknet53, FeaturePyramid
from avgcli.grounding.fusion import PyramidFusion
from avgcli.grounding.head import CandidateHead
from avgcli.grounding.language import PhraseAttentionEncoder


class Arch(TypedDict):
    """The backbone's size: channel width multiplier, residual blocks per stage, neck depth."""

    width: float
    blocks: list[int]
    neck_depth: int


FULL: Arch = {"width": 1.0, "blocks": [1, 2, 8, 8, 4], "neck_depth": 3}
SMALL: Arch = {"width": 0.125, "blocks": [1, 1, 2, 2, 1], "neck_depth": 1}


@dataclass
class GroundingConfig:
    """Everything needed to rebuild the network (stored as ``config.json``).

    Attributes:
        vocab_size: words incl. ``<pad>`` and ``<unk>``.
        classes: candidate classes (``"bottle"``, ``"bowl"``, landmarks, clutter).
        anchors: ``(A, 2)`` anchor sizes in pixels (k-means on the training boxes).
        image_size: input side in pixels (a multiple of 32).
        width, blocks, neck_depth: Darknet-53/FPN multipliers (see :mod:`darknet`).
        stem_stride: 2: the backbone's stem runs at stride 2 (new models), 1: as Darknet-53
            (folders from before the field).
        hidden: Bi-GRU hidden size per direction; dim: fusion width D; heads: attention maps.
        attention_text: the sentence also enters the region attention's query and scorer.
        min_detection: lowest detection score (objectness x class probability) of a box that
            takes part in the selection; target_threshold: lowest target probability of a
            candidate bottle. Both are set on the validation split after training
            (:mod:`avgcli.grounding.thresholds`); 0.5 in folders from before that.
        min_height: the least height above the table, metres, of a candidate bottle
            (:mod:`avgcli.grounding.height`), set on the validation split with the thresholds;
            None (no height check) in folders from before it or without depth;
            bottle_height: the true bottles' median height there, metres, which tells a
            bottle standing on a landmark (the relation check).
        network_min_detection, network_target_threshold: the same two thresholds chosen for
            the network alone, without our checks (the paper's system); None in folders from
            before them, which use ``min_detection`` / ``target_threshold`` for both rules.
    """

    vocab_size: int
    classes: list[str]
    anchors: list[list[float]]
    image_size: int = 256
    width: float = SMALL["width"]
    blocks: list[int] = field(default_factory=lambda: list(SMALL["blocks"]))
    neck_depth: int = SMALL["neck_depth"]
    stem_stride: int = 2
    hidden: int = 64
    dim: int = 64
    heads: int = 4
    attention_text: bool = True
    min_detection: float = 0.5
    target_threshold: float = 0.5
    min_height: float | None = None
    bottle_height: float | None = None
    network_min_detection: float | None = None
    network_target_threshold: float | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> GroundingConfig:
        # folders from before these fields
        return cls(**{"attention_text": False, "stem_stride": 1, **d})


@dataclass
class Visual:
    """Per-image outputs: pyramid ``f_v`` [(B, C_i, h_i, w_i)] and raw head output."""

    f_v: list[torch.Tensor]
    raw: torch.Tensor


class GroundingNet(nn.Module):
    def __init__(self, cfg: GroundingConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = Darknet53(cfg.width, tuple(cfg.blocks), cfg.stem_stride)
        self.pyramid = FeaturePyramid(self.backbone.channels, cfg.width, cfg.neck_depth)
        self.language = PhraseAttentionEncoder(cfg.vocab_size, cfg.hidden)
        c1, c2, c3 = self.pyramid.out_channels
        self.fusion = PyramidFusion(self.language.out_dim, [c1, c2, c3], cfg.dim)
        self.head = CandidateHead(c3, cfg.anchors, len(cfg.classes), stride=8)
        text_dim = self.language.out_dim if cfg.attention_text else 0
        self.attention = RegionAttention(cfg.dim, c3, len(cfg.classes), cfg.heads, text_dim)
        # ~1.4x faster convolutions on CPU; torch's stubs omit Module.to(memory_format=...)
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    @property
    def size(self) -> tuple[int, int]:
        return (self.cfg.image_size, self.cfg.image_size)

    def visual(self, images: torch.Tensor) -> Visual:
        """``images`` (B, 3, H, W) float in [0, 1] -> pyramid and candidate-head output."""
        f_v = self.pyramid(self.backbone(images.contiguous(memory_format=torch.channels_last)))
        return Visual(f_v=f_v, raw=self.head(f_v[2]))

    def text(self, tokens: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """``tokens`` (E, T), ``lengths`` (E,) -> f_t (E, 3V)."""
        return self.language(tokens, lengths)[0]

    def ground(
        self,
        vis: Visual,
        f_t: torch.Tensor,
        img_index: torch.Tensor,
        boxes: torch.Tensor,
        classes: torch.Tensor,
        size: tuple[int, int] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Scores (E, N, 2) logits [target, destination] of candidates ``boxes`` (B, N, 4)
        with ``classes`` (B, N) for expressions ``f_t`` (E, 3V) on images ``img_index`` (E,),
        and the region attention beta (E, N, heads, h*w) over the stride-16 positions.
        ``size`` (W, H) of the pictures, pixels: the model's own size unless given (training
        at another scale)."""
        f_m = self.fusion(vis.f_v, f_t, img_index)
        size = size or self.size
        return self.attention(f_m, vis.f_v[2], img_index, boxes, classes, size, f_t)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
