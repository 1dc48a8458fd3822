"""Box operations in torch (torchvision does not import beside this torch build).

Boxes are ``(x0, y0, x1, y1)`` in pixels, float tensors of shape ``(..., 4)``.
"""

from __future__ import annotations

import numpy as np
import torch


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of ``a`` ``(N, 4)`` and ``b`` ``(M, 4)`` -> ``(N, M)``."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter).clamp(min=1e-9)


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression. Returns kept indices ``(K,)``, highest score first."""
    order = scores.argsort(descending=True)
    if order.numel() == 0:
        return order
    iou = box_iou(boxes[order], boxes[order])
    keep = torch.ones(order.numel(), dtype=torch.bool)
    for i in range(order.numel()):
        if keep[i]:
            later = torch.arange(order.numel()) > i
            keep &= ~(later & (iou[i] > iou_threshold))
    return order[keep]


def batched_nms(
    boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou_threshold: float
) -> torch.Tensor:
    """NMS within each class (boxes of different classes never suppress each other)."""
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long)
    offset = classes.to(boxes.dtype)[:, None] * (boxes.max() + 1.0)
    return nms(boxes + offset, scores, iou_threshold)


def centre_inside(pred: torch.Tensor, true: torch.Tensor) -> torch.Tensor:
    """Whether each predicted box's centre lies inside each true box: ``(N, M)`` bool."""
    c = (pred[:, :2] + pred[:, 2:]) / 2
    return (
        (c[:, None, 0] >= true[None, :, 0])
        & (c[:, None, 0] < true[None, :, 2])
        & (c[:, None, 1] >= true[None, :, 1])
        & (c[:, None, 1] < true[None, :, 3])
    )


def box_right(pred: torch.Tensor, true: torch.Tensor, iou_threshold: float = 0.5) -> torch.Tensor:
    """The TRA box test: centre inside the true box and IoU >= 0.5. ``(N, M)`` bool."""
    return centre_inside(pred, true) & (box_iou(pred, true) >= iou_threshold)


def kmeans_anchors(wh: np.ndarray, k: int, seed: int = 0, iters: int = 100) -> np.ndarray:
    """YOLOv2 anchors: k-means on box sizes ``(N, 2)`` pixels with ``1 - IoU`` as distance.

    Returns ``(k, 2)`` anchor sizes in pixels, sorted by area.
    """
    wh = np.asarray(wh, dtype=np.float64)
    rng = np.random.default_rng(seed)
    k = min(k, len(np.unique(wh, axis=0)))
    centres = wh[rng.choice(len(wh), k, replace=False)]
    for _ in range(iters):
        inter = np.minimum(wh[:, None, 0], centres[None, :, 0]) * np.minimum(
            wh[:, None, 1], centres[None, :, 1]
        )
        union = wh.prod(1)[:, None] + centres.prod(1)[None] - inter
        assign = (inter / union).argmax(1)
        new = np.array(
            [np.median(wh[assign == j], 0) if (assign == j).any() else centres[j] for j in range(k)]
        )
        if np.allclose(new, centres):
            break
        centres = new
    return centres[np.argsort(centres.prod(1))]
