"""Target recognition accuracy (TRA) and the candidate head's COCO mAP.

The TRA rule is :mod:`avgcli.grounding.tra` (the same for layouts in :mod:`avgcli.task.score`).
The candidate head's mAP@[.5:.95] and mAP@0.5 come from pycocotools' ``COCOeval`` (all box
sizes, up to 100 detections per image), averaged over the classes present in the split's true
boxes; ``None`` when the split has no true box.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from avgcli.annotations.cocoeval import coco_map
from avgcli.grounding.data import (
    InstructionSet,
    SceneSet,
    load_instructions,
    load_scenes,
    scene_depths,
)
from avgcli.grounding.infer import select_parsed
from avgcli.grounding.model import GroundingNet
from avgcli.grounding.parse import InstructionRefused, bowl_colours, parse_instruction
from avgcli.grounding.scores import SceneScores, score_scenes
from avgcli.grounding.tra import reference_right
from avgcli.grounding.vocab import Vocab
from avgcli.manifest.io import Dataset
from avgcli.stats import clustered_ci, fmt


def instruction_correct(
    scores: SceneScores,
    cands: list[int],
    dest: int | None,
    gt_boxes: torch.Tensor,
    target: torch.Tensor,
    gt_dest: int,
) -> bool:
    """The TRA test (:func:`avgcli.grounding.tra.reference_right`) on the scene table's tensors:
    ``target`` is the ``(T,)`` mask of referred bottles, ``gt_dest`` the bowl index or -1."""
    referred = target.nonzero().flatten().tolist()
    return reference_right(
        scores.boxes, cands, dest, gt_boxes, referred, gt_dest if gt_dest >= 0 else None
    )


def candidate_map(dets: list[SceneScores], scenes: SceneSet) -> dict[str, float | None]:
    """The candidate head's COCO mAP@[.5:.95] (``map``) and mAP@0.5 (``map50``) through
    pycocotools' ``COCOeval`` (:func:`avgcli.annotations.cocoeval.coco_map`)."""
    keep = scenes.mask
    truth = [
        (scenes.boxes[s][keep[s]].double().numpy(), scenes.classes[s][keep[s]].numpy())
        for s in range(len(dets))
    ]
    found = [(d.boxes.double().numpy(), d.det_scores.double().numpy(), d.classes.numpy())
             for d in dets]  # fmt: skip
    return coco_map(truth, found)


def evaluate_split(
    ds: Dataset,
    net: GroundingNet,
    vocab: Vocab,
    split: str = "test",
    batch: int = 16,
    keep_examples: int = 0,
    scored: dict[tuple[str, str], tuple[SceneScores, int]] | None = None,
    observer: Any = None,
    rewrite: Callable[[dict[str, Any]], str | None] | None = None,
    relations: bool = True,
) -> dict[str, Any]:
    """TRA per scene type, per instruction type and on held-out phrasings, and mAP@0.5.

    ``scored``, when given, receives every instruction's scores keyed by (scene id, text):
    ``(the scene's SceneScores, the expression's index in it)``, for Table III to reuse.
    ``observer.on_instruction(scenes, s, instr, i, scores, cands, dest, correct)``, if given,
    sees every instruction as it is scored (``eval-offline --rrd``).
    ``rewrite``: re-words the instructions (``--phrasings``, :func:`load_instructions`); a
    sentence the parse refuses counts as a miss (the robot would not start on it).
    ``relations``: a relational reference is checked by geometry on the detected boxes
    (:mod:`avgcli.grounding.relations`), as :class:`~avgcli.grounding.infer.Grounder` does.

    Returns ``{"tra": {"1": x, ...}, "tra_by_type": {...}, "tra_heldout_phrasings": x,
    "tra_all": x, "map": x, "map50": x, "n": {...}, "examples": [...]}`` (fractions in [0, 1]), and
    beside each TRA ``x`` its 95 % interval ``x_ci`` (``[low, high]``, bootstrap over scenes).
    """
    classes = net.cfg.classes
    scenes = load_scenes(ds, (split,), classes, depth=True)  # depth: the height check
    instr = load_instructions(ds, scenes, rewrite)
    per_scene: dict[int, list[int]] = defaultdict(list)
    for i, s in enumerate(instr.scene.tolist()):
        per_scene[s].append(i)
    dets: list[SceneScores] = []
    ok = np.zeros(len(instr.texts), bool)
    picked: dict[int, tuple[list[int], int | None]] = {}
    parsed = [_parse_or_none(t, ds) for t in instr.texts]
    colours = bowl_colours(ds.manifest)
    S = len(scenes.scene_ids)
    for k in range(0, S, batch):
        idx = list(range(k, min(S, k + batch)))
        texts = [[instr.texts[i] for i in per_scene[s]] for s in idx]
        out = score_scenes(net, vocab, scenes.images[idx], texts, faint=scored is not None,
                           depths=scene_depths(ds, scenes, idx))  # fmt: skip
        for s, sc in zip(idx, out, strict=True):
            dets.append(sc)
            for j, i in enumerate(per_scene[s]):
                p = parsed[i]
                if scored is not None:
                    scored[(scenes.scene_ids[s], instr.texts[i])] = (sc, j)
                if p is None:  # refused: nothing grounded, a miss
                    picked[i] = ([], None)
                    continue
                rgb = scenes.images[s].permute(1, 2, 0).numpy()
                cands, dest = select_parsed(sc, j, p, net.cfg, rgb, colours, relations)
                picked[i] = (cands, dest)
                ok[i] = instruction_correct(
                    sc,
                    cands,
                    dest,
                    scenes.boxes[s][: len(scenes.ids[s])],
                    instr.target[i][: len(scenes.ids[s])],
                    int(instr.dest[i]),
                )
                if observer is not None:
                    observer.on_instruction(scenes, s, instr, i, sc, cands, dest, bool(ok[i]))
    stype = np.array([scenes.scene_types[s] for s in instr.scene.tolist()])
    itype = np.array(instr.types)
    held = np.array(instr.heldout, bool)
    scene_of = instr.scene.numpy()

    def frac(m: np.ndarray) -> float:
        return float(ok[m].mean()) if m.any() else float("nan")

    def ci(m: np.ndarray) -> list[float] | None:
        # Instructions of one scene share its picture: a bootstrap over scenes (avgcli.stats).
        return clustered_ci(ok[m].tolist(), scene_of[m].tolist()) if m.any() else None

    result: dict[str, Any] = {
        "tra": {str(t): frac(stype == t) for t in sorted(set(stype.tolist()))},
        "tra_by_type": {t: frac(itype == t) for t in sorted(set(instr.types))},
        "tra_heldout_phrasings": frac(held),
        "tra_seen_phrasings": frac(~held),
        "tra_all": frac(np.ones_like(ok)),
        **candidate_map(dets, scenes),
        "tra_ci": {str(t): ci(stype == t) for t in sorted(set(stype.tolist()))},
        "tra_by_type_ci": {t: ci(itype == t) for t in sorted(set(instr.types))},
        "tra_heldout_phrasings_ci": ci(held),
        "tra_seen_phrasings_ci": ci(~held),
        "tra_all_ci": ci(np.ones_like(ok)),
        "n": {str(t): int((stype == t).sum()) for t in sorted(set(stype.tolist()))},
        "n_heldout": int(held.sum()),
        "split": split,
    }
    if keep_examples:
        result["examples"] = _examples(scenes, instr, dets, picked, ok, keep_examples, classes)
    return result


def _parse_or_none(text: str, ds: Dataset) -> Any:
    try:
        return parse_instruction(text, ds.manifest)
    except InstructionRefused:
        return None


def _examples(
    scenes: SceneSet,
    instr: InstructionSet,
    dets: list[SceneScores],
    picked: dict[int, tuple[list[int], int | None]],
    ok: np.ndarray,
    n: int,
    classes: list[str],
) -> list[dict[str, Any]]:
    """A few instructions per scene type (failures first) with what to draw."""
    out = []
    by_type: dict[int, list[int]] = defaultdict(list)
    for i, s in enumerate(instr.scene.tolist()):
        by_type[scenes.scene_types[s]].append(i)
    for _t, items in sorted(by_type.items()):
        items = sorted(items, key=lambda i: bool(ok[i]))[:n]
        for i in items:
            s = int(instr.scene[i])
            cands, dest = picked[i]
            d = dets[s]
            out.append(
                {
                    "scene": s,
                    "scene_id": scenes.scene_ids[s],
                    "text": instr.texts[i],
                    "correct": bool(ok[i]),
                    "candidates": [d.boxes[c].tolist() for c in cands],
                    "destination": None if dest is None else d.boxes[dest].tolist(),
                    "detections": [
                        (d.boxes[j].tolist(), classes[int(d.classes[j])])
                        for j in range(len(d.boxes))
                    ],
                }
            )
    return out


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def draw_example(image: np.ndarray, ex: dict[str, Any]) -> np.ndarray:
    """RGB image with detections (thin grey), candidates (green) and destination (blue)."""
    img = cv2.resize(
        image, (image.shape[1] * 2, image.shape[0] * 2), interpolation=cv2.INTER_NEAREST
    )

    def rect(b: list[float], col: tuple[int, int, int], t: int) -> None:
        x0, y0, x1, y1 = (round(v * 2) for v in b)
        cv2.rectangle(img, (x0, y0), (x1, y1), col, t)

    for b, _ in ex["detections"]:
        rect(b, (160, 160, 160), 1)
    for b in ex["candidates"]:
        rect(b, (0, 220, 0), 2)
    if ex["destination"] is not None:
        rect(ex["destination"], (30, 90, 255), 2)
    return img


def report_markdown(
    ds: Dataset, result: dict[str, Any], folder: Path, prefix: str = "grounding"
) -> str:
    """The grounding section (tables and example images, PNGs ``<prefix>_example_NN.png``
    written into ``folder``: each section of a report its own, so none overwrites another's)."""
    folder.mkdir(parents=True, exist_ok=True)
    scenes = load_scenes(ds, (result["split"],))
    by_type = result.get("tra_by_type", {})
    cis, by_type_ci = result.get("tra_ci", {}), result.get("tra_by_type_ci", {})
    lines = ["| scene type | TRA [95 % CI] | n |", "|---|---|---|"]
    for t, v in result["tra"].items():
        lines.append(f"| {t} | {fmt(v, cis.get(t))} | {result['n'][t]} |")
    held = fmt(result["tra_heldout_phrasings"], result.get("tra_heldout_phrasings_ci"))
    lines.append(f"| held-out phrasings | {held} | {result['n_heldout']} |")
    lines += ["", "| instruction type | TRA [95 % CI] |", "|---|---|"]
    lines += [f"| {t} | {fmt(v, by_type_ci.get(t))} |" for t, v in by_type.items()]
    lines += ["", "95 % CI: Wilson at the effective size of a bootstrap over scenes."]
    lines += ["", f"Candidate head (COCOeval): mAP@[.5:.95] {_pct(result.get('map'))}, "
              f"mAP@0.5 {_pct(result.get('map50'))}", ""]  # fmt: skip
    lines += ["Green: candidate bottles; blue: destination; grey: all candidates of the head.", ""]
    for k, ex in enumerate(result.get("examples", [])):
        img = scenes.images[ex["scene"]].permute(1, 2, 0).numpy()
        name = f"{prefix}_example_{k:02d}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(draw_example(img, ex), cv2.COLOR_RGB2BGR))
        mark = "right" if ex["correct"] else "WRONG"
        lines += [
            f"![{ex['scene_id']}]({name})",
            "",
            f"{ex['scene_id']}: *{ex['text']}* ({mark})",
            "",
        ]
    return "\n".join(lines) + "\n"


def evaluate_grounding(
    ds: Dataset,
    model_dir: Path,
    report: Any = None,
    scored: dict[tuple[str, str], tuple[SceneScores, int]] | None = None,
    observer: Any = None,
    rewrite: Callable[[dict[str, Any]], str | None] | None = None,
    section: str = "Grounding",
    key: str = "grounding",
) -> dict[str, Any]:
    """Evaluate the model in ``model_dir`` on the test split.

    ``report``: an :class:`avgcli.report.Report` (gets a ``section`` titled "Grounding",
    example PNGs and ``<key>.*`` values; the caller writes it), a folder (gets
    ``grounding.md``, ``grounding.json`` and the PNGs), or ``None``. Re-worded instructions
    (``rewrite``) get their own ``section`` and ``key``, so that one report holds both.

    Returns ``{"tra": {"1": x, ...}, "tra_heldout_phrasings": x, "map50": x, ...}``.
    """
    from avgcli.grounding.model_files import load_model

    net, vocab = load_model(Path(model_dir))
    keep = 2 if report is not None else 0
    result = evaluate_split(
        ds,
        net,
        vocab,
        "test",
        keep_examples=keep,
        scored=scored,
        observer=observer,
        rewrite=rewrite,
    )
    if report is not None:
        folder = Path(report) if isinstance(report, str | Path) else Path(report.folder)
        md = report_markdown(ds, result, folder, key.replace(".", "_"))
        plain = {k: v for k, v in result.items() if k != "examples"}
        if isinstance(report, str | Path):
            (folder / "grounding.md").write_text("## Grounding\n\n" + md)
            (folder / "grounding.json").write_text(json.dumps(plain, indent=2) + "\n")
        else:
            report.add_section(section, md)
            for k, v in plain.items():
                report.set(f"{key}.{k}", v)
    result.pop("examples", None)
    return result
