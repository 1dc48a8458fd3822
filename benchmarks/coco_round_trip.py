"""The annotation round trip of a whole data set, as CVAT would return it.

    .venv/bin/python benchmarks/coco_round_trip.py -d DATASET --grounding-model NAME --work DIR

`avg export` of every scene, the file turned into CVAT's "COCO 1.0" form (tests/test_coco.py:
image keys dropped, file names without folder, CVAT's ids, attributes as CVAT writes them),
`avg build-dataset --import-annotations` into a fresh data set with the same settings, then
the instruction tables compared row by row and `eval-offline --grounding-only`'s metrics of
the same model on both. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from avgcli.grounding.evaluate import evaluate_grounding
from avgcli.manifest.io import Dataset
from avgcli.pipeline.build_dataset import BuildDatasetConfig, run_build_dataset
from avgcli.pipeline.export import ExportConfig, run_export
from avgcli.pipeline.init import run_init
from avgcli.pipeline.models import model_dir
from tests.test_coco import cvat_form


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--grounding-model", default=None)
    ap.add_argument("--work", type=Path, required=True, help="Scratch folder (replaced).")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    shutil.rmtree(args.work, ignore_errors=True)
    out, fresh = args.work / "export", args.work / "fresh"
    exported = run_export(ExportConfig(dataset=args.dataset, out=out))
    doc = cvat_form(json.loads((out / "annotations.json").read_text()))
    (out / "cvat.json").write_text(json.dumps(doc))
    run_init(fresh, args.dataset)
    built = run_build_dataset(
        BuildDatasetConfig(dataset=fresh, import_annotations=out / "cvat.json",
                           images=out / "images"), note=lambda s: None)  # fmt: skip
    a, b = Dataset.open(args.dataset), Dataset.open(fresh)
    rows = [pq.read_table(d.path(d.manifest.tables["instructions"].path)).to_pylist()
            for d in (a, b)]  # fmt: skip
    model = model_dir(a, "grounding", args.grounding_model, "--grounding-model")
    ea, eb = evaluate_grounding(a, model), evaluate_grounding(b, model)
    keys = ("tra", "tra_all", "tra_heldout_phrasings", "map", "map50", "n")
    print(json.dumps({
        "scenes": exported["images"], "annotations": exported["annotations"],
        "unsupported": built["annotations"]["unsupported"],
        "instruction_rows": len(rows[0]), "instruction_rows_identical": rows[0] == rows[1],
        "original": {k: ea[k] for k in keys}, "reimported": {k: eb[k] for k in keys},
        "metrics_identical": all(ea[k] == eb[k] for k in keys),
        "seconds": round(time.perf_counter() - t0, 1),
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
