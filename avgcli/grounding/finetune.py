"""Starting the grounding network from a trained one (``avg train-grounding --init-from``).

A lab that brings avg to its own table labels a few of its own pictures and fine-tunes the
simulator's network (or its own earlier one) on them. The starting model must fit the data
set: the same input size, and bottle and bowl as its first candidate classes; anything else
is refused in one line that names what differs. The clutter classes may differ (a lab's own
objects; a few labelled scenes may lack one): :func:`remap_classes`. The vocabulary may
grow: a word of the data set's instructions that the model never saw gets a new input
column in the language model, and the three phrase vectors ``q_subj, q_loc, q_rel`` (each of
vocabulary length, :mod:`avgcli.grounding.language`) get a new entry each, with zero weights
where they enter the GRU, the fusion and the attention, so that before the first step the
network computes exactly what it computed before on every old instruction.

The schedule made for few examples (:data:`FINETUNE`) counts *steps*, not epochs: a few
labelled scenes are one step per epoch, so the default runs ``steps`` optimiser steps at a
lower learning rate after a short warm-up, whatever the number of scenes; ``--epochs`` and
``--lr`` still override. The numbers were chosen by measurement (docs/annotate.md).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch

from avgcli.errors import UsageError
from avgcli.grounding.model import GroundingConfig
from avgcli.grounding.vocab import Vocab

#: The fine-tuning schedule: optimiser steps, learning rate, warm-up steps, and what is frozen.
FINETUNE: dict[str, Any] = {"steps": 400, "lr": 1e-3, "warmup_steps": 10, "freeze": "none"}
FREEZE = ("none", "backbone")

#: Parameters whose input dimension is the vocabulary (the GRU's one-hot input) ...
_WORD_INPUT = ("language.gru.weight_ih_l0", "language.gru.weight_ih_l0_reverse")
#: ... and those that read f_t = [q_subj, q_loc, q_rel] (three blocks of vocabulary length).
_PHRASE_INPUT = ("fusion.levels.", "attention.W_q.", "attention.W_d.")


def read_start(folder: Path) -> tuple[GroundingConfig, Vocab, dict[str, torch.Tensor]]:
    """The config, vocabulary and weights of the model to start from.

    Raises:
        UsageError: the folder is no model, a model of the other kind (audio), or damaged.
    """
    from avgcli.grounding.model_files import CONFIG, VOCAB, WEIGHTS
    from avgcli.weights import load_torch_file

    folder = Path(folder)
    if not (folder / CONFIG).is_file() or not (folder / WEIGHTS).is_file():
        raise UsageError(
            f"--init-from {folder}: not a model folder (no {CONFIG} / {WEIGHTS}); pass a "
            "folder written by `avg train-grounding`"
        )
    try:
        raw = json.loads((folder / CONFIG).read_text())
    except (OSError, ValueError) as e:
        raise UsageError(f"--init-from {folder}: unreadable {CONFIG} ({e})") from None
    if isinstance(raw, dict) and raw.get("kind") == "audio":
        raise UsageError(
            f"--init-from {folder}: an audio model; train-grounding starts from a grounding "
            "model (train-audio --init-from takes audio models)"
        )
    if not (folder / VOCAB).is_file():
        raise UsageError(f"--init-from {folder}: no {VOCAB}, so not a grounding model")
    try:
        cfg = GroundingConfig.from_json(raw)
        vocab = Vocab.from_json(json.loads((folder / VOCAB).read_text()))
    except (OSError, ValueError, TypeError, KeyError) as e:
        raise UsageError(f"--init-from {folder}: not a grounding model ({e})") from None
    state = load_torch_file(folder / WEIGHTS)
    return cfg, vocab, state


def check_fits(cfg: GroundingConfig, classes: list[str], image_size: int, folder: Path) -> None:
    """Refuse a start model that cannot ground on the data set's pictures: another input size,
    or candidate classes without bottle and bowl first (the two the task needs). Clutter
    classes may differ (:func:`remap_classes`)."""
    diffs = []
    if list(cfg.classes[:2]) != ["bottle", "bowl"] or list(classes[:2]) != ["bottle", "bowl"]:
        diffs.append(f"its candidate classes {cfg.classes[:2]} are not bottle and bowl")
    if int(cfg.image_size) != int(image_size):
        diffs.append(f"input size {cfg.image_size} px vs the data set's {image_size} px")
    if diffs:
        raise UsageError(
            f"--init-from {folder} does not fit this data set: {'; '.join(diffs)}; start from a "
            "model trained at the same camera size (avg init --image-width), or train from scratch"
        )


def remap_classes(
    cfg: GroundingConfig, state: dict[str, torch.Tensor], classes: list[str]
) -> tuple[GroundingConfig, dict[str, torch.Tensor], dict[str, list[str]]]:
    """The start model with the data set's candidate classes: a class both know keeps its
    weights; a clutter class the model never saw (a lab's own objects, the shifted look's
    cans) starts as the mean of the model's clutter classes; one the data set lacks is
    dropped. Touches the candidate head's class outputs and the region attention's class
    one-hot input. Returns the new config, weights and ``{"added", "dropped"}``."""
    old = list(cfg.classes)
    if old == list(classes):
        return cfg, state, {"added": [], "dropped": []}
    clutter = [i for i, c in enumerate(old) if c not in ("bottle", "bowl")]

    def pick(rows: torch.Tensor) -> torch.Tensor:  # rows: (C_old, ...) -> (C_new, ...)
        generic = rows[clutter].mean(0) if clutter else torch.zeros_like(rows[0])
        return torch.stack([rows[old.index(c)] if c in old else generic for c in classes])

    out = dict(state)
    n_anchors = len(cfg.anchors)
    for name in ("head.out.weight", "head.out.bias"):  # (A (5 + C), ...) per anchor
        w = state[name].reshape(n_anchors, 5 + len(old), *state[name].shape[1:])
        cls = torch.stack([pick(w[a, 5:]) for a in range(n_anchors)])
        out[name] = torch.cat([w[:, :5], cls], dim=1).reshape(-1, *state[name].shape[1:])
    w = state["attention.r_loc.0.weight"]  # (dim, vis + dim + 5 + C): the one-hot last
    keep = w[:, : w.shape[1] - len(old)]
    out["attention.r_loc.0.weight"] = torch.cat([keep, pick(w[:, -len(old) :].T).T], dim=1)
    grown = GroundingConfig.from_json({**cfg.to_json(), "classes": list(classes)})
    added = [c for c in classes if c not in old]
    return grown, out, {"added": added, "dropped": [c for c in old if c not in classes]}


def grow_vocab(
    cfg: GroundingConfig, vocab: Vocab, state: dict[str, torch.Tensor], texts: list[str]
) -> tuple[GroundingConfig, Vocab, dict[str, torch.Tensor], list[str]]:
    """Add the words of ``texts`` the vocabulary lacks (appended, sorted); returns the new
    config, vocabulary and weights, and the words added. New weights are zero (see the
    module docstring), so old instructions score as before."""
    new_words = sorted(Vocab.build(texts).index.keys() - vocab.index.keys())
    if not new_words:
        return cfg, vocab, state, []
    v_old, n = len(vocab), len(new_words)
    out = dict(state)
    for name, w in state.items():
        if name in _WORD_INPUT:  # (3H, V) -> (3H, V + n)
            out[name] = torch.cat([w, w.new_zeros(w.shape[0], n)], dim=1)
        elif name.startswith(_PHRASE_INPUT) and w.ndim == 2 and w.shape[1] == 3 * v_old:
            blocks = w.reshape(w.shape[0], 3, v_old)  # (out, [subj, loc, rel], V)
            pad = w.new_zeros(w.shape[0], 3, n)
            out[name] = torch.cat([blocks, pad], dim=2).reshape(w.shape[0], 3 * (v_old + n))
    grown = GroundingConfig.from_json({**cfg.to_json(), "vocab_size": v_old + n})
    return grown, Vocab([*vocab.words, *new_words]), out, new_words


def finetune_epochs(steps: int, steps_per_epoch: int) -> int:
    """Epochs that give at least ``steps`` optimiser steps."""
    return max(1, math.ceil(steps / max(1, steps_per_epoch)))
