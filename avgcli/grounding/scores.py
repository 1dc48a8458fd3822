"""One batched pass of the grounding network over scenes: every candidate box the head
detects, and per instruction each box's target and destination probabilities.

    scores = score_scenes(net, vocab, images (B, 3, H, W) uint8, [[text, ...], ...])
    scores[b].probs[j]   # (N, 2): [target, destination] of box i for instruction j of scene b

What the selection (:func:`avgcli.grounding.infer.select`), the threshold choice and the
offline evaluation read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from avgcli.grounding.data import encode_texts, to_float
from avgcli.grounding.head import SCORE_THRESHOLD, Detections, above, detect
from avgcli.grounding.model import GroundingNet
from avgcli.grounding.vocab import Vocab


@dataclass
class SceneScores:
    """Raw outputs for one image: candidates and, per expression, (N, 2) probabilities."""

    boxes: torch.Tensor  # (N, 4)
    det_scores: torch.Tensor  # (N,)
    classes: torch.Tensor  # (N,)
    probs: list[torch.Tensor]  # per expression (N, 2): [target, destination]
    attention: list[torch.Tensor] | None = None  # per expression (N, heads, h, w), or None
    # faint detections (score >= FAINT) as (boxes, scores, classes), when asked for: what
    # "I see no banana" is judged on (a landmark under a bottle is often detected faintly)
    faint: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
    #: (N,) metres above the table of each box's object (:mod:`avgcli.grounding.height`;
    #: NaN where unmeasured), when the scene's depth was given; None without depth
    heights: torch.Tensor | None = None


#: Lowest detection score that still counts as "something like a <landmark> is there". On the
#: test scenes of a weakly trained model (mAP@0.5 0.29), 1.2 % of the present landmarks had no
#: detection this strong, and 51 % of the absent ones had none (docs/grounding.md).
FAINT = 0.01


def _on_cpu(dets: list[Detections]) -> list[Detections]:
    return [tuple(t.cpu() for t in d) for d in dets]  # type: ignore[misc]


@torch.no_grad()
def score_scenes(
    net: GroundingNet,
    vocab: Vocab,
    images: torch.Tensor,
    texts: list[list[str]],
    faint: bool = False,
    depths: list[np.ndarray | None] | None = None,
) -> list[SceneScores]:
    """Detect candidates in ``images`` (B, 3, H, W) uint8 and score them for ``texts[b]``;
    ``faint``: also keep the detections scoring at least :data:`FAINT`; ``depths[b]``: the
    scene's ``(H, W)`` depth in metres (or None), from which each candidate's height above the
    table is measured (:func:`avgcli.grounding.height.object_heights`)."""
    dev = next(net.parameters()).device  # the inputs go where the weights are (compute.py)
    vis = net.visual(to_float(images.to(dev)))
    faints: list[Detections | None]
    if faint:
        # one pass at the faint threshold: a greedy NMS keeps a box by the boxes above it
        # only, so the default candidates are the faint ones that clear the default score
        low = _on_cpu(detect(net.head, vis.raw, score_threshold=FAINT))
        dets, faints = [above(d, SCORE_THRESHOLD) for d in low], list(low)
    else:
        dets = _on_cpu(detect(net.head, vis.raw, score_threshold=SCORE_THRESHOLD))
        faints = [None] * len(dets)
    n_max = max(1, max(len(d[0]) for d in dets))
    B = len(images)
    boxes = torch.zeros(B, n_max, 4)
    classes = torch.zeros(B, n_max, dtype=torch.long)
    for b, (bx, _, cl) in enumerate(dets):
        boxes[b, : len(bx)] = bx
        classes[b, : len(bx)] = cl
    flat = [t for ts in texts for t in ts]
    img_index = torch.tensor([b for b, ts in enumerate(texts) for _ in ts], dtype=torch.long)
    probs_all = torch.zeros(0, n_max, 2)
    beta: torch.Tensor | None = None
    if flat:
        tok, lengths = encode_texts(vocab, flat)
        f_t = net.text(tok.to(dev), lengths)
        scores, beta = net.ground(vis, f_t, img_index.to(dev), boxes.to(dev), classes.to(dev))
        probs_all = scores.sigmoid().cpu()
        beta = beta.cpu() if beta is not None else None
    h, w = images.shape[-2] // 16, images.shape[-1] // 16  # beta's grid: stride 16
    out, k = [], 0
    for b, (bx, sc, cl) in enumerate(dets):
        n = len(bx)
        probs = [probs_all[k + j, :n] for j in range(len(texts[b]))]
        att = None
        if beta is not None and beta.shape[-1] == h * w:
            heads = beta.shape[2]
            att = [beta[k + j, :n].reshape(n, heads, h, w) for j in range(len(texts[b]))]
        k += len(texts[b])
        heights = None
        depth = depths[b] if depths is not None else None
        if depth is not None:
            from avgcli.grounding.height import object_heights

            heights = torch.from_numpy(object_heights(depth, bx.numpy())).float()
        out.append(
            SceneScores(
                boxes=bx,
                det_scores=sc,
                classes=cl,
                probs=probs,
                attention=att,
                faint=faints[b],
                heights=heights,
            )
        )
    return out
