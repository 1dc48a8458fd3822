"""Starting a sound classifier from a trained one (``avg train-audio --init-from MODEL``).

The lab's case: a model knows N contents; the data set now lists one more, recorded with a few
takes (``avg record --object NAME --new-object``). Training starts from the model's weights
and its normalisation, with its recipe and feature settings, for :data:`ENROL` epochs at a
lower peak rate. A known contents keeps its output row; a new one gets a zero row and the
mean of the known biases (its logit starts at the average of the others), so before the first
step the known contents are told apart exactly as before. The new contents' few training
units are repeated until it weighs in like a known one (:func:`balance`), and the last epoch
is kept (the validation split may hold none of the new contents, and its best epoch for the
known ones was often one that had not learnt the new one yet: 0 of 40 bottles enrolled).

The start model must fit the data set: the same feature settings (sample rate, mel bands,
windows, gate), and every contents it knows still listed; otherwise one line says what
differs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avgcli.audio.classifier import AudioClassifier
from avgcli.audio.frontend import FeatureSpec
from avgcli.audio.recipes import Recipe
from avgcli.audio.training import FitJob, Units
from avgcli.errors import UsageError

#: Enrolment schedule: epochs, the peak learning rate as a share of the recipe's, and the
#: share of that rate for every layer below the output layer.
ENROL: dict[str, Any] = {"epochs": 15, "lr_factor": 0.5, "body_lr_factor": 1.0}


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


def balance(train: Units, new: list[int]) -> Units:
    """The training units with those of the new classes ``new`` repeated until each new class
    has about as many units as the known classes have on average (a few takes among many
    would otherwise barely move the new output row)."""
    counts = np.bincount(train.labels)
    known = [c for c in range(len(counts)) if c not in new and counts[c] > 0]
    if not known or not new:
        return train
    target = float(np.mean(counts[known]))
    feats, owner, labels = list(train.feats), [train.owner], [train.labels]
    for c in new:
        idx = np.flatnonzero(train.labels == c)
        if len(idx) == 0:
            continue
        extra = np.resize(idx, max(0, round(target) - len(idx)))
        feats += [train.feats[i] for i in extra]
        owner.append(train.owner[extra])
        labels.append(train.labels[extra])
    return Units(feats, np.concatenate(owner), np.concatenate(labels))


def enrolment_job(job: FitJob, new: list[int]) -> FitJob:
    """``job`` as ``train-audio --init-from`` runs it: the new classes ``new`` balanced in
    (:func:`balance`), the last epoch kept, the layers below the output at the schedule's
    share of the rate. Changes ``job`` in place and returns it."""
    job.train = balance(job.train, new)
    job.keep_last = True
    job.body_lr = float(ENROL["body_lr_factor"])
    return job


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
