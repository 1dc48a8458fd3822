"""The candidate head's mAP through pycocotools' COCOeval, checked against the VOC all-point
AP that avg computed by hand before (kept here as the reference) on a simulated test split."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avgcli.annotations.cocoeval import coco_map
from avgcli.grounding.data import load_scenes
from avgcli.grounding.synthetic import write_toy_scenes
from avgcli.grounding.tables import build_scene_tables
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest
from avgcli.manifest.schema import SplitCounts

pytest.importorskip("pycocotools", reason="install pycocotools (a core dependency of avg)")


# -- the reference: avg's former hand-written AP (avgcli/grounding/evaluate.py:_map50) -------
def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area_a = np.clip(a[:, 2:] - a[:, :2], 0, None).prod(-1)
    area_b = np.clip(b[:, 2:] - b[:, :2], 0, None).prod(-1)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def _voc_ap(scores: np.ndarray, correct: np.ndarray, n_true: int) -> float:
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(correct[order])
    fp = np.cumsum(~correct[order])
    recall = tp / n_true
    precision = tp / np.maximum(tp + fp, 1e-9)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[1.0], precision, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def voc_map50(truth: list, dets: list) -> float:
    """VOC all-point AP at IoU 0.5 per class, averaged over the classes with true boxes."""
    classes = sorted({int(c) for _, cl in truth for c in cl})
    aps = []
    for c in classes:
        scores, correct, n_true = [], [], 0
        for (gb, gc), (db, ds, dc) in zip(truth, dets, strict=True):
            gt = gb[gc == c]
            n_true += len(gt)
            sel = np.nonzero(dc == c)[0]
            if len(sel) == 0:
                continue
            iou = _iou(db[sel], gt) if len(gt) else np.zeros((len(sel), 0))
            taken: set[int] = set()
            for j in np.argsort(-ds[sel], kind="stable"):
                ok = False
                if iou.shape[1]:
                    best = int(iou[j].argmax())
                    if iou[j, best] >= 0.5 and best not in taken:
                        taken.add(best)
                        ok = True
                scores.append(float(ds[sel][j]))
                correct.append(ok)
        if n_true:
            aps.append(_voc_ap(np.array(scores), np.array(correct, bool), n_true))
    return float(np.mean(aps))


def synthetic_detections(truth: list, seed: int, n_classes: int) -> list:
    """A detector's output: jittered true boxes (some too far off), some missed, plus false
    alarms, scores loosely tied to quality."""
    rng = np.random.default_rng(seed)
    out = []
    for gb, gc in truth:
        boxes, scores, classes = [], [], []
        for b, c in zip(gb, gc, strict=True):
            if rng.random() < 0.1:
                continue  # missed
            w, h = b[2] - b[0], b[3] - b[1]
            jitter = rng.normal(0, rng.choice([0.05, 0.3]), 4) * np.array([w, h, w, h])
            boxes.append(b + jitter)
            scores.append(float(np.clip(0.9 - np.abs(jitter).mean() / w + rng.normal(0, 0.1),
                                        0.01, 1.0)))  # fmt: skip
            classes.append(int(c))
        for _ in range(int(rng.integers(0, 3))):
            x, y = rng.uniform(0, 100, 2)
            boxes.append(np.array([x, y, x + rng.uniform(8, 28), y + rng.uniform(8, 28)]))
            scores.append(float(rng.uniform(0.05, 0.7)))
            classes.append(int(rng.integers(n_classes)))
        out.append((np.array(boxes).reshape(-1, 4), np.array(scores), np.array(classes, int)))
    return out


@pytest.fixture(scope="module")
def toy_test(tmp_path_factory: pytest.TempPathFactory) -> list:
    folder: Path = tmp_path_factory.mktemp("toy_eval")
    ds = Dataset(folder, paper_manifest(seed=5))
    assert ds.manifest.instructions is not None
    for k in ds.manifest.instructions.counts:
        ds.manifest.instructions.counts[k] = SplitCounts(train=6, val=6, test=6)
    write_toy_scenes(ds, {"train": 1, "val": 1, "test": 4})
    build_scene_tables(ds)
    ds.save()
    classes = ["bottle", "bowl", "apple", "banana", "book", "box", "cup"]
    sc = load_scenes(ds, ("test",), classes)
    return [
        (sc.boxes[s][sc.mask[s]].numpy().astype(float), sc.classes[s][sc.mask[s]].numpy())
        for s in range(len(sc.scene_ids))
    ]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cocoeval_agrees_with_voc_at_iou_05(toy_test: list, seed: int) -> None:
    dets = synthetic_detections(toy_test, seed, 7)
    voc = voc_map50(toy_test, dets)
    coco = coco_map(toy_test, dets)
    assert coco["map50"] is not None and coco["map"] is not None
    assert 0.3 < voc < 1.0  # a detector that is neither hopeless nor perfect
    assert abs(coco["map50"] - voc) <= 0.01, (coco, voc)
    assert coco["map"] <= coco["map50"]


def test_perfect_and_empty(toy_test: list) -> None:
    perfect = [(b, np.ones(len(b)), c) for b, c in toy_test]
    assert coco_map(toy_test, perfect) == {"map": 1.0, "map50": 1.0}
    none = [(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)) for _ in toy_test]
    assert coco_map(toy_test, none) == {"map": 0.0, "map50": 0.0}
    assert coco_map([(np.zeros((0, 4)), np.zeros(0, int))], none[:1]) == {
        "map": None, "map50": None}  # fmt: skip
