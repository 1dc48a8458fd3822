"""``avg export --format coco``: a data set's recorded scenes as a COCO detection folder for
labelling tools (CVAT, Label Studio, FiftyOne). See docs/annotate.md.

Writes under ``--out``::

    images/scene-<type>-<index>-<split>.png   the RGB frames
    depth/scene-<type>-<index>-<split>.png    16-bit depth PNG, millimetres (0 = no reading)
    annotations.json                          COCO detection format (avgcli.annotations.coco)
    predictions.json                          --prelabel: the drafts as COCO results
    cvat_labels.json                          the labels and attributes, for CVAT's constructor
    label_studio.xml                          a Label Studio labelling configuration

Scenes with a layout (simulated, or labelled before) export their true objects; a scene
without one (a real recording nobody labelled yet) exports no annotations, or with
``--prelabel`` the grounding model's candidate detections as drafts (``score`` and the
attribute ``prelabel: true``; bottles without contents, so that an import refuses a draft
nobody finished).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import cv2
import numpy as np

from avgcli import __version__
from avgcli.annotations.coco import (
    ATTRIBUTES,
    BOTTLE,
    BOWL,
    CLUTTER,
    bowl_colours,
    categories,
    layout_annotations,
    prediction_annotations,
    scene_stem,
)
from avgcli.errors import UsageError, on_disk_full
from avgcli.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text
from avgcli.layout import Layout
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import SPLITS, Manifest, Recording

Progress = Callable[[int, int, str], None]
FORMATS = ("coco",)


@dataclass
class ExportConfig:
    dataset: Path = Path("datasets/paper")
    out: Path = Path("export")
    format: str = "coco"
    split: str | None = None
    prelabel: bool = False
    model: Path | None = None  # grounding model folder or key (default: active)
    min_score: float = 0.5
    select: int | None = None  # --prelabel: only the K scenes the model is least sure of


def _scene_records(ds: Dataset, split: str | None) -> list[tuple[Recording, dict[str, Any]]]:
    recs = sorted(
        (r for r in ds.manifest.recordings if r.kind == "scene"),
        key=lambda r: (r.scene_type or 0, r.id),
    )
    out = []
    for r in recs:
        meta = json.loads(ds.path(r.sidecar).read_text())
        if split is None or (r.split or meta.get("split")) == split:
            out.append((r, meta))
    return out


def _depth_mm_png(ds: Dataset, rec: Recording, meta: dict[str, Any]) -> bytes:
    """The scene's depth as a 16-bit PNG in millimetres (recordings store depth_scale units)."""
    rel = meta.get("depth") or str(Path(rec.path).with_name(Path(rec.path).stem + "_depth.png"))
    path = ds.path(rel)
    scale = float(meta.get("depth_scale") or (ds.manifest.camera.depth_scale
                                              if ds.manifest.camera else 0.001))  # fmt: skip
    if abs(scale - 0.001) < 1e-12:
        return path.read_bytes()
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise UsageError(f"depth image {rel} of {rec.id} is unreadable; re-record the scene")
    mm = np.clip(np.round(raw.astype(np.float64) * scale * 1000.0), 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", mm)
    assert ok
    return buf.tobytes()


#: Detections below this score are taken as background by the selection rule.
SELECT_FLOOR = 0.05


def detection_entropy(scores: np.ndarray) -> float:
    """How unsure the candidate head is about one picture: the summed binary entropy (bits)
    of its detection scores ``(n,)`` above :data:`SELECT_FLOOR` (after NMS). A box scored
    0.5 adds a whole bit, a sure object (0.99) or sure background (0.01) almost nothing, so
    pictures with many half-believed boxes (clutter taken for a bottle, a half-hidden bowl)
    come first: the ones a labeller's correction teaches most."""
    p = np.clip(np.asarray(scores, dtype=np.float64), 1e-6, 1 - 1e-6)
    p = p[p >= SELECT_FLOOR]
    return float(-(p * np.log2(p) + (1 - p) * np.log2(1 - p)).sum())


class _Prelabeller:
    """The grounding model's candidate detections for one image (no sentence needed)."""

    def __init__(self, folder: Path) -> None:
        from avgcli.grounding.model_files import load_model

        self.net, self.vocab = load_model(folder)
        self.classes = list(self.net.cfg.classes)

    def uncertainty(self, rgb: np.ndarray) -> float:
        """:func:`detection_entropy` of the picture ``rgb (H, W, 3)`` uint8."""
        return detection_entropy(self(rgb, 0.0)[1])

    def __call__(self, rgb: np.ndarray, min_score: float) -> tuple[np.ndarray, np.ndarray, list]:
        import torch

        from avgcli.grounding.scores import score_scenes

        img = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
        sc = score_scenes(self.net, self.vocab, img, [[]])[0]
        keep = (sc.det_scores >= min_score).numpy()
        return (
            sc.boxes.numpy()[keep].astype(float),
            sc.det_scores.numpy()[keep].astype(float),
            [self.classes[int(c)] for c in sc.classes.numpy()[keep]],
        )


def cvat_labels(m: Manifest) -> list[dict[str, Any]]:
    """CVAT's label constructor ("Raw") JSON: one label per category with avg's attributes."""

    def attr(name: str, kind: str, values: list[str], default: str) -> dict[str, Any]:
        return {"name": name, "input_type": kind, "mutable": False, "values": values,
                "default_value": default}  # fmt: skip

    common = [attr("object_id", "text", [""], ""), attr("on_top_of", "text", [""], ""),
              attr("referable", "checkbox", ["true"], "true"),
              attr("visible_fraction", "number", ["0", "1", "0.01"], "1")]  # fmt: skip
    geometry = [attr(k, "text", [""], "") for k in ATTRIBUTES if k.endswith(
        ("_u", "_v", "_m", "_rad"))]  # fmt: skip
    out = []
    for c in categories(m):
        extra: list[dict[str, Any]] = []
        if c["name"] == BOTTLE:
            extra = [attr("contents", "select", ["", *m.content_names], ""),
                     attr("fill", "number", ["0", "1", "0.01"], "0.5"),
                     attr("in_bowl", "text", [""], "")]  # fmt: skip
        elif c["name"] == BOWL:
            extra = [attr("colour", "select", ["", *bowl_colours(m)], "")]
        elif c["name"] == CLUTTER:
            extra = [attr("class", "text", [""], "")]
        out.append({"name": c["name"], "attributes": extra + common + geometry})
    return out


def label_studio_config(m: Manifest) -> str:
    """A Label Studio labelling configuration whose COCO export avg reads back: Label Studio
    drops attributes from COCO, so contents and bowl colour live in the label name
    (``bottle/<contents>``, ``bowl/<colour>``); the plain ``bottle`` and ``bowl`` are the
    drafts' labels (an import refuses a plain ``bottle``: no contents)."""
    labels = [f"{BOTTLE}/{c}" for c in m.content_names] + [f"{BOWL}/{c}" for c in bowl_colours(m)]
    labels += [c["name"] for c in categories(m)]  # plain bottle/bowl: the drafts' labels
    body = "\n".join(f"    <Label value={quoteattr(v)}/>" for v in labels)
    return (
        '<View>\n  <Image name="image" value="$image"/>\n'
        f'  <RectangleLabels name="label" toName="image">\n{body}\n  </RectangleLabels>\n'
        "</View>\n"
    )


@on_disk_full(  # every file is written anew on each run: nothing to resume
    saved="the data set is untouched",
    rerun="run the same command again: it writes the export again from the start",
)
def run_export(cfg: ExportConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Write the export folder (see the module docstring); returns the ``--json`` object."""
    if cfg.format not in FORMATS:
        raise UsageError(f"--format {cfg.format!r}: avg exports {', '.join(FORMATS)}")
    if cfg.split is not None and cfg.split not in SPLITS:
        raise UsageError(f"--split {cfg.split!r}: use train, val or test")
    if not 0.0 <= cfg.min_score <= 1.0:
        raise UsageError(f"--min-score {cfg.min_score} must lie within 0..1")
    ds = Dataset.open(cfg.dataset)
    m = ds.manifest
    recs = _scene_records(ds, cfg.split)
    if not recs:
        which = f"{cfg.split} scenes" if cfg.split else "scenes"
        raise UsageError(f"data set {ds.root} has no recorded {which}; run `avg record --scene N`")
    out = cfg.out
    if out.resolve() == ds.root.resolve() or ds.root.resolve() in out.resolve().parents:
        raise UsageError(f"--out {out} lies inside the data set {ds.root}; export elsewhere")
    if cfg.select is not None:
        if not cfg.prelabel:
            raise UsageError("--select ranks scenes by the model's drafts; add --prelabel")
        if not 1 <= cfg.select <= len(recs):
            raise UsageError(
                f"--select {cfg.select}: the data set has {len(recs)} recorded scenes"
                f"{f' in {cfg.split}' if cfg.split else ''}; choose 1..{len(recs)}"
            )
    unlabelled = sum(meta.get("layout") is None for _, meta in recs)
    pre = None
    if cfg.prelabel and (unlabelled or cfg.select is not None):
        from avgcli.pipeline.models import model_dir

        pre = _Prelabeller(model_dir(ds, "grounding", cfg.model, "--model"))
    selection: dict[str, Any] | None = None
    if cfg.select is not None and pre is not None:
        recs, selection = _least_sure(ds, recs, pre, cfg.select, progress)
        unlabelled = sum(meta.get("layout") is None for _, meta in recs)
    cats = categories(m)
    images: list[dict[str, Any]] = []
    anns: list[dict[str, Any]] = []
    drafts: list[dict[str, Any]] = []
    n_pre = n_empty = 0
    for i, (rec, meta) in enumerate(recs):
        if progress is not None:
            progress(i, len(recs), rec.id)
        st = int(meta["scene_type"])
        index = int(meta.get("index", int(rec.id.rsplit("/", 1)[-1])))
        split = rec.split or meta.get("split")
        stem = scene_stem(st, index, split)
        rgb_bytes = ds.path(rec.path).read_bytes()
        atomic_write_bytes(out / "images" / f"{stem}.png", rgb_bytes)
        atomic_write_bytes(out / "depth" / f"{stem}.png", _depth_mm_png(ds, rec, meta))
        rgb = cv2.imdecode(np.frombuffer(rgb_bytes, np.uint8), cv2.IMREAD_COLOR)
        if rgb is None:
            raise UsageError(f"image {rec.path} of {rec.id} is unreadable; re-record the scene")
        h, w = rgb.shape[:2]
        image_id = i + 1
        layout = meta.get("layout")
        images.append({
            "id": image_id, "file_name": f"images/{stem}.png", "width": w, "height": h,
            "scene_id": rec.id.removeprefix("scene/"), "scene_type": st, "split": split,
            "seed": meta.get("seed"), "depth_file": f"depth/{stem}.png",
            "labelled": layout is not None, "driver": rec.driver,
        })  # fmt: skip
        if layout is not None:
            anns += layout_annotations(Layout.from_json(layout), image_id, cats, len(anns) + 1)
        elif pre is not None:
            boxes, scores, classes = pre(cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB), cfg.min_score)
            new = prediction_annotations(boxes, scores, classes, image_id, cats, len(anns) + 1)
            anns += new
            drafts += [{k: a[k] for k in ("image_id", "category_id", "bbox", "score")}
                       for a in new]  # fmt: skip
            n_pre += 1
        else:
            n_empty += 1
    doc = {
        "info": {
            "description": f"avg export of {m.name} ({ds.root})",
            "version": __version__,
            "date_created": datetime.now(UTC).isoformat(timespec="seconds"),
            "contributor": "avg export --format coco",
        },
        "licenses": [],
        "images": images,
        "annotations": anns,
        "categories": cats,
    }
    atomic_write_json(out / "annotations.json", doc)
    atomic_write_json(out / "cvat_labels.json", cvat_labels(m))
    atomic_write_text(out / "label_studio.xml", label_studio_config(m))
    if pre is not None and drafts:
        atomic_write_json(out / "predictions.json", drafts)
    if progress is not None:
        progress(len(recs), len(recs), "written")
    return {
        "out": str(out),
        "annotations_file": str(out / "annotations.json"),
        "images": len(images),
        "annotations": len(anns),
        "labelled": len(images) - unlabelled,
        "prelabelled": n_pre,
        "unlabelled": n_empty,
        **({"selection": selection} if selection is not None else {}),
    }


def _least_sure(
    ds: Dataset,
    recs: list[tuple[Recording, dict[str, Any]]],
    pre: _Prelabeller,
    k: int,
    progress: Progress | None,
) -> tuple[list[tuple[Recording, dict[str, Any]]], dict[str, Any]]:
    """The ``k`` scenes of highest :func:`detection_entropy` (ties: recording order), kept in
    recording order, and what the selection saw."""
    scores = []
    for i, (rec, _) in enumerate(recs):
        if progress is not None:
            progress(i, 2 * len(recs), f"ranking {rec.id}")
        rgb = cv2.imdecode(np.frombuffer(ds.path(rec.path).read_bytes(), np.uint8), 1)
        if rgb is None:
            raise UsageError(f"image {rec.path} of {rec.id} is unreadable; re-record the scene")
        scores.append(pre.uncertainty(cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)))
    order = sorted(range(len(recs)), key=lambda i: (-scores[i], i))[:k]
    chosen = sorted(order)
    return [recs[i] for i in chosen], {
        "rule": "detection entropy (bits, summed over the candidate boxes)",
        "selected": k,
        "of": len(recs),
        "selected_mean": round(float(np.mean([scores[i] for i in chosen])), 4),
        "all_mean": round(float(np.mean(scores)), 4),
        "scenes": [recs[i][0].id for i in chosen],
    }
