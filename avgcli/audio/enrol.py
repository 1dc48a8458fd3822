"""Starting a sound classifier from a trained one (``avg train-audio --init-from MODEL``).

The lab's case: a model knows N contents; the data set now lists one more, recorded with a few
takes (``avg record --object NAME --new-object``). Training starts from the model's weights
and its normalisation, with its recipe and feature settings, for :data:`ENROL` epochs at a
lower peak rate. A known contents keeps its output row; a new one gets a zero row and the
mean of the known biases (its logit starts at the average of the others), so before the first
step the known contents are told apart exactly as before.

The start model must fit the data set: the same feature settings (sample rate, mel bands,
windows, gate), and every contents it knows still listed; otherwise one line says what
differs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from avgcli.audio.classifier import AudioClassifier
from avgcli.audio.frontend import FeatureSpec
from avgcli.audio.recipes import Recipe
from avgcli.errors import UsageError

#: Enrolment schedule: epochs, and the peak learning rate as a share of the recipe's.
ENROL: dict[str, Any] = {"epochs": 15, "lr_factor": 0.5}


def load_start(folder: Path) -> AudioClassifier:
    """The audio model to start from; refuses a grounding model or a folder that is none."""
    import json

    folder = Path(folder)
    cfg_file = folder / "config.json"
    if cfg_file.is_file():
        try:
            raw = json.loads(cfg_file.read_text())
        except ValueError:
            raw = {}
        if isinstance(raw, dict) and raw.get("kind") != "audio" and "vocab_size" in raw:
            raise UsageError(
                f"--init-from {folder}: a grounding model; train-audio starts from an audio "
                "model (train-grounding --init-from takes grounding models)"
            )
    try:
        return AudioClassifier.load(folder)
    except UsageError as e:
        raise UsageError(f"--init-from: {e}") from None


def start_recipe(start: AudioClassifier, epochs: int | None) -> Recipe:
    """The start model's recipe with the enrolment schedule (``epochs`` overrides)."""
    d = dict(start.info.get("recipe") or {})
    if not d:
        raise UsageError("--init-from: the model records no recipe (trained by an older avg)")
    r = Recipe(**d)
    return dataclasses.replace(
        r,
        epochs=epochs if epochs is not None else int(ENROL["epochs"]),
        lr=r.lr * float(ENROL["lr_factor"]),
        patience=max(r.patience, int(ENROL["epochs"])),
    )


def check_start(
    start: AudioClassifier, spec: FeatureSpec, classes: list[str], folder: Path
) -> None:
    """Refuse a start model whose features differ or whose contents the data set lacks."""
    a, b = start.spec.to_json(), spec.to_json()
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if diff:
        raise UsageError(
            f"--init-from {folder}: its feature settings differ from the data set's "
            f"({', '.join(diff)}); start from a model trained with the same audio settings"
        )
    gone = [c for c in start.classes if c not in classes]
    if gone:
        raise UsageError(
            f"--init-from {folder}: it knows {gone}, which the data set no longer lists; "
            "start from a model of this data set's contents"
        )


def start_weights(start: AudioClassifier, classes: list[str]) -> list[dict[str, torch.Tensor]]:
    """One state dict per ensemble member, its output layer grown to ``classes``."""
    state = start.model.state_dict()
    members = sorted({k.split(".")[1] for k in state if k.startswith("members.")}, key=int)
    parts = (
        [{k.split(".", 2)[2]: v for k, v in state.items() if k.split(".")[1] == m}
         for m in members]
        if members
        else [dict(state)]
    )  # fmt: skip
    old = start.classes
    out = []
    for sd in parts:
        w, b = sd["head.weight"], sd["head.bias"]
        rows = [w[old.index(c)] if c in old else torch.zeros_like(w[0]) for c in classes]
        bias = [b[old.index(c)] if c in old else b.mean() for c in classes]
        out.append({**sd, "head.weight": torch.stack(rows), "head.bias": torch.stack(bias)})
    return out
