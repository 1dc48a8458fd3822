"""Scene and instruction tables as tensors for training and evaluation.

Images are kept as uint8 ``(S, 3, H, W)``; objects as padded ``(S, N, 4)`` pixel boxes with
class indices and a validity mask; instructions as word indices with the scene they belong
to, a ``(N,)`` target mask over that scene's objects and the destination's object index.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from avgcli.grounding.vocab import Vocab
from avgcli.manifest.io import Dataset
from avgcli.tables import read_table


def decode_png(data: bytes, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """PNG bytes -> array (RGB for colour images, raw for 16-bit depth)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise ValueError("not a readable PNG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img


@dataclass
class SceneSet:
    """Scenes of some splits. ``ids[s][n]`` is the object id behind ``boxes[s, n]``."""

    scene_ids: list[str]
    scene_types: list[int]
    splits: list[str]
    images: torch.Tensor  # (S, 3, H, W) uint8
    boxes: torch.Tensor  # (S, N, 4) float32 pixels
    classes: torch.Tensor  # (S, N) long
    mask: torch.Tensor  # (S, N) bool
    ids: list[list[str]]
    depth_png: list[bytes]


@dataclass
class InstructionSet:
    texts: list[str]
    scene: torch.Tensor  # (I,) index into the SceneSet
    target: torch.Tensor  # (I, N) bool
    dest: torch.Tensor  # (I,) long, -1 = none
    types: list[str]
    heldout: list[bool]
    template_ids: list[str]
    landmark: torch.Tensor | None = None  # (I,) long index of the relation's landmark, -1 none


def load_scenes(
    ds: Dataset, splits: tuple[str, ...], classes: list[str] | None = None, depth: bool = False
) -> SceneSet:
    """Decode the scenes of ``splits``; ``classes`` maps class names (unknown ones to the
    last class)."""
    cols = ["scene_id", "scene_type", "image", "objects", "split"] + (["depth"] if depth else [])
    rows = [r for r in read_table(ds, "scenes", cols).to_pylist() if r["split"] in splits]
    n_max = max((len(r["objects"]) for r in rows), default=1)
    S = len(rows)
    first = decode_png(rows[0]["image"]["bytes"]) if rows else np.zeros((1, 1, 3), np.uint8)
    H, W = first.shape[:2]
    images = torch.zeros(S, 3, H, W, dtype=torch.uint8)
    boxes = torch.zeros(S, n_max, 4)
    cls = torch.zeros(S, n_max, dtype=torch.long)
    mask = torch.zeros(S, n_max, dtype=torch.bool)
    index = {c: i for i, c in enumerate(classes or [])}
    ids = []
    for s, r in enumerate(rows):
        images[s] = torch.from_numpy(decode_png(r["image"]["bytes"])).permute(2, 0, 1)
        objs = r["objects"]
        ids.append([o["id"] for o in objs])
        for n, o in enumerate(objs):
            boxes[s, n] = torch.tensor(o["box"])
            cls[s, n] = index.get(o["cls"], len(index) - 1) if index else 0
            mask[s, n] = True
    return SceneSet(
        scene_ids=[r["scene_id"] for r in rows],
        scene_types=[int(r["scene_type"]) for r in rows],
        splits=[r["split"] for r in rows],
        images=images,
        boxes=boxes,
        classes=cls,
        mask=mask,
        ids=ids,
        depth_png=[r["depth"]["bytes"] for r in rows] if depth else [],
    )


def scene_depths(ds: Dataset, scenes: SceneSet, idx: list[int]) -> list[np.ndarray | None]:
    """The depth images of scenes ``idx``, ``(H, W)`` float32 metres (0 = hole), decoded from
    a set loaded with ``depth=True``; None for each without one (or without a camera)."""
    cam = ds.manifest.camera
    if not scenes.depth_png or cam is None:
        return [None] * len(idx)
    out: list[np.ndarray | None] = []
    for s in idx:
        raw = cv2.imdecode(np.frombuffer(scenes.depth_png[s], np.uint8), cv2.IMREAD_UNCHANGED)
        out.append(None if raw is None else raw.astype(np.float32) * np.float32(cam.depth_scale))
    return out


def scene_classes(ds: Dataset) -> list[str]:
    """Candidate classes of the training scenes: bottle, bowl, then the rest sorted."""
    rows = read_table(ds, "scenes", ["objects", "split"]).to_pylist()
    seen = {o["cls"] for r in rows if r["split"] == "train" for o in r["objects"]}
    rest = sorted(seen - {"bottle", "bowl"})
    return ["bottle", "bowl", *rest]


def load_instructions(
    ds: Dataset, scenes: SceneSet, rewrite: Callable[[dict[str, Any]], str | None] | None = None
) -> InstructionSet:
    """Instructions whose scene is in ``scenes``, with targets as masks over its objects.

    ``rewrite``: row -> the sentence to use instead of ``row["text"]`` (``None``: leave the
    instruction out); the re-worded ones all count as held-out phrasings."""
    where = {sid: i for i, sid in enumerate(scenes.scene_ids)}
    rows = [r for r in read_table(ds, "instructions").to_pylist() if r["scene_id"] in where]
    if rewrite is not None:
        texts = [rewrite(r) for r in rows]
        rows = [{**r, "text": t, "heldout": True} for r, t in zip(rows, texts, strict=True) if t]
    n_max = scenes.boxes.shape[1]
    target = torch.zeros(len(rows), n_max, dtype=torch.bool)
    dest = torch.full((len(rows),), -1, dtype=torch.long)
    landmark = torch.full((len(rows),), -1, dtype=torch.long)
    for i, r in enumerate(rows):
        ids = scenes.ids[where[r["scene_id"]]]
        for t in r["target_ids"]:
            target[i, ids.index(t)] = True
        if r["destination_id"] is not None:
            dest[i] = ids.index(r["destination_id"])
        if r.get("landmark_id") is not None and r["landmark_id"] in ids:
            landmark[i] = ids.index(r["landmark_id"])
    return InstructionSet(
        texts=[r["text"] for r in rows],
        scene=torch.tensor([where[r["scene_id"]] for r in rows], dtype=torch.long),
        target=target,
        dest=dest,
        types=[r["type"] for r in rows],
        heldout=[bool(r["heldout"]) for r in rows],
        template_ids=[r["template_id"] for r in rows],
        landmark=landmark,
    )


def encode_texts(vocab: Vocab, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
    """Padded word indices (E, T) and lengths (E,)."""
    enc = [vocab.encode(t) or [1] for t in texts]
    T = max(len(e) for e in enc)
    tokens = torch.zeros(len(enc), T, dtype=torch.long)
    for i, e in enumerate(enc):
        tokens[i, : len(e)] = torch.tensor(e)
    return tokens, torch.tensor([len(e) for e in enc])


def to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B, 3, H, W) -> float32 in [0, 1]."""
    return images.float().div_(255.0)


def json_dump(obj: object) -> str:
    buf = io.StringIO()
    json.dump(obj, buf, indent=2)
    return buf.getvalue()
