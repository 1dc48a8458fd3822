"""COCOeval's mAP@0.5 against avg's former hand-written VOC AP on a data set's test split.

    .venv/bin/python benchmarks/coco_ap_agreement.py -d DATASET [--grounding-model DIR]

The candidate head's detections of the grounding model (default: the data set's active one)
on every test scene, scored both ways; plus three synthetic detectors (jittered true boxes,
misses, false alarms) on the same scenes. The VOC reference is the code avg used before
it moved to pycocotools, kept in tests/test_cocoeval.py. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from avgcli.annotations.cocoeval import coco_map
from avgcli.grounding.data import load_scenes
from avgcli.grounding.scores import score_scenes
from avgcli.grounding.train import load_model
from avgcli.manifest.io import Dataset
from avgcli.pipeline.models import model_dir
from tests.test_cocoeval import synthetic_detections, voc_map50


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--grounding-model", type=Path, default=None)
    ap.add_argument("--split", default="test")
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = Dataset.open(args.dataset)
    net, vocab = load_model(model_dir(ds, "grounding", args.grounding_model, "--grounding-model"))
    classes = net.cfg.classes
    sc = load_scenes(ds, (args.split,), classes)
    truth = [(sc.boxes[s][sc.mask[s]].double().numpy(), sc.classes[s][sc.mask[s]].numpy())
             for s in range(len(sc.scene_ids))]  # fmt: skip
    dets = []
    for k in range(0, len(sc.scene_ids), 16):
        imgs = sc.images[k : k + 16]
        for d in score_scenes(net, vocab, imgs, [[] for _ in range(len(imgs))]):
            dets.append((d.boxes.double().numpy(), d.det_scores.double().numpy(),
                         d.classes.numpy()))  # fmt: skip
    rows = {"model": {"voc_map50": voc_map50(truth, dets), **coco_map(truth, dets)}}
    for seed in (0, 1, 2):
        syn = synthetic_detections(truth, seed, len(classes))
        rows[f"synthetic_{seed}"] = {"voc_map50": voc_map50(truth, syn), **coco_map(truth, syn)}
    for r in rows.values():
        r["abs_diff_at_05"] = abs(r["map50"] - r["voc_map50"])
    print(json.dumps({"dataset": str(ds.root), "split": args.split,
                      "scenes": len(sc.scene_ids), "rows": rows}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
