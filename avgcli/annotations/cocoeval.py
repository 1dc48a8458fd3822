"""COCO detection metrics through ``pycocotools`` (``COCOeval``), for the candidate head.

    m = coco_map(truth, detections)   # {"map": mAP@[.5:.95], "map50": mAP@0.5}

``truth[s]`` is ``(boxes (N, 4), classes (N,))`` of image ``s``; ``detections[s]`` is
``(boxes (K, 4), scores (K,), classes (K,))``. Boxes are ``(x0, y0, x1, y1)`` pixels, classes
integer indices. The averages run over the classes that have at least one true box (COCOeval
leaves the others out), all box sizes, at most 100 detections per image. ``None`` where there
is no true box at all.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np

Truth = tuple[np.ndarray, np.ndarray]
Detections = tuple[np.ndarray, np.ndarray, np.ndarray]


def _xywh(b: np.ndarray) -> list[float]:
    x0, y0, x1, y1 = (float(v) for v in b)
    return [x0, y0, x1 - x0, y1 - y0]


def coco_documents(
    truth: list[Truth], detections: list[Detections]
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The ground-truth COCO document and the detection results list ``COCOeval`` reads."""
    classes = sorted({int(c) for _, cl in truth for c in cl} | {
        int(c) for _, _, cl in detections for c in cl})  # fmt: skip
    images: list[dict[str, Any]] = []
    anns: list[dict[str, Any]] = []
    for s, (boxes, cl) in enumerate(truth):
        images.append({"id": s})
        for b, c in zip(boxes, cl, strict=True):
            xywh = _xywh(b)
            anns.append({"id": len(anns) + 1, "image_id": s, "category_id": int(c) + 1,
                         "bbox": xywh, "area": xywh[2] * xywh[3], "iscrowd": 0})  # fmt: skip
    gt = {"info": {}, "images": images, "annotations": anns,
          "categories": [{"id": c + 1, "name": str(c)} for c in classes]}  # fmt: skip
    res = [
        {"image_id": s, "category_id": int(c) + 1, "bbox": _xywh(b), "score": float(sc)}
        for s, (boxes, scores, cl) in enumerate(detections)
        for b, sc, c in zip(boxes, scores, cl, strict=True)
    ]
    return gt, res


def coco_map(truth: list[Truth], detections: list[Detections]) -> dict[str, float | None]:
    """``{"map": mAP@[.5:.95], "map50": mAP@0.5}`` (fractions in [0, 1], ``None`` without
    true boxes). pycocotools' progress prints are swallowed, so ``--json`` output stays clean."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gt_doc, res = coco_documents(truth, detections)
    if not gt_doc["annotations"]:
        return {"map": None, "map50": None}
    if not res:
        return {"map": 0.0, "map50": 0.0}
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = gt_doc
        gt.createIndex()
        dt = gt.loadRes(res)
        ev = COCOeval(gt, dt, iouType="bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    stats = [float(v) for v in ev.stats[:2]]
    return {k: (v if v >= 0 else None) for k, v in zip(("map", "map50"), stats, strict=True)}
