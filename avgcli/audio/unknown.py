"""Saying "I don't know this sound": an open-set score for a bottle and its threshold.

A closed-set classifier always names one of the contents it was trained on. A bottle whose
filling it never heard still gets a name, often with a confident posterior, and the task would
place it. This module gives a bottle a *nearness score* and calls it ``unknown`` when the score
falls below a threshold fitted on the validation split of the known contents.

Each clip is mapped to the network's penultimate features ``z`` (the input of its output
layer; an ensemble's members side by side), unit length. The model keeps a *bank*: the ``z``
of every training clip with its action. A clip's score is its cosine similarity to the nearest
training clip of the same action, and a bottle heard through clips ``k = 1..K``::

    s = (1/K) Σ_k max_{j in bank, action_j = action_k} z_k · z_j            (in [-1, 1])

A filling the model learnt lies near some training take of it; an unheard one falls between
the known ones even when the output layer names one of them with confidence. (Chosen on the
demo's validation split over eight hold-outs, mean AUROC 0.88, against 0.54 for the clips'
agreement with the decided class and 0.67 for 20 neighbours; docs/lab.md.)

The threshold ``τ`` is the ``rate`` quantile of the known validation bottles' scores (default
5 %), stored with the model in ``config.json`` under ``"unknown"``; the bank is
``unknown.pt`` (tensors only). A bottle is unknown when ``s < τ``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from avgcli.audio.decision import decide

_EPS = 1e-12
#: The share of known validation bottles the fitted threshold calls unknown.
DEFAULT_RATE = 0.05
BANK = "unknown.pt"


@torch.no_grad()
def penultimate(model: torch.nn.Module, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """The input of every ``head`` layer of ``model`` (one network or an ensemble's members,
    concatenated) for a padded batch: ``(batch, n_features)``, unit length."""
    heads = [m.head for m in getattr(model, "members", [model])]
    got: list[torch.Tensor] = []
    hooks = [h.register_forward_pre_hook(lambda _m, inp: got.append(inp[0])) for h in heads]
    try:
        model(x, lengths)
    finally:
        for h in hooks:
            h.remove()
    z = torch.cat(got, dim=1).double()
    return z / z.norm(dim=1, keepdim=True).clamp(min=_EPS)


@dataclass
class Bank:
    """Training clips' features ``z (n, D)`` (unit length) and their action indices ``(n,)``."""

    z: np.ndarray
    actions: np.ndarray

    def similarity(self, z: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Per clip ``(m,)``: cosine similarity of ``z (m, D)`` to the nearest bank clip of
        the same action (-1 where the bank holds none of that action)."""
        out = np.full(len(z), -1.0)
        for a in np.unique(actions):
            mine = actions == a
            ref = self.z[self.actions == a]
            if len(ref):
                out[mine] = (z[mine] @ ref.T).max(axis=1)
        return out

    def to_tensors(self) -> dict[str, torch.Tensor]:
        return {
            "z": torch.from_numpy(self.z.astype(np.float32)),
            "actions": torch.from_numpy(self.actions.astype(np.int64)),
        }

    @classmethod
    def from_tensors(cls, d: dict[str, Any]) -> Bank:
        return cls(np.asarray(d["z"], dtype=np.float64), np.asarray(d["actions"], dtype=np.int64))


@dataclass(frozen=True)
class UnknownRule:
    """``unknown`` when a bottle's mean clip score is below ``threshold`` (fitted on ``n_val``
    known validation bottles at ``rate``; ``val_called_unknown`` is the share it calls)."""

    threshold: float
    rate: float = DEFAULT_RATE
    score: str = "nearest"
    n_val: int = 0
    val_called_unknown: float = 0.0
    actions: tuple[str, ...] = ()  # the bank's action indices name these

    def is_unknown(self, clip_scores: np.ndarray | list[float]) -> bool:
        """Whether the bottle heard through clips scoring ``clip_scores (K,)`` is unknown."""
        return float(np.mean(clip_scores)) < self.threshold

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "actions": list(self.actions)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> UnknownRule:
        return cls(
            threshold=float(d["threshold"]),
            rate=float(d.get("rate", DEFAULT_RATE)),
            score=str(d.get("score", "nearest")),
            n_val=int(d.get("n_val", 0)),
            val_called_unknown=float(d.get("val_called_unknown", 0.0)),
            actions=tuple(d.get("actions", ())),
        )


def bottle_means(clip_scores: np.ndarray, groups: np.ndarray) -> dict[int, float]:
    """Mean clip score per bottle: ``clip_scores (n,)``, ``groups (n,)`` -> {g: s}."""
    return {int(g): float(np.mean(clip_scores[groups == g])) for g in np.unique(groups)}


def fit_rule(
    known_scores: np.ndarray | list[float],
    rate: float = DEFAULT_RATE,
    actions: tuple[str, ...] = (),
) -> UnknownRule:
    """The rule whose threshold is the ``rate`` quantile of known bottles' scores.

    The threshold sits halfway between the two scores around the quantile (so a bottle at
    exactly a validation score is not on the edge); with no scores it accepts everything.
    """
    s = np.sort(np.asarray(known_scores, dtype=np.float64))
    if len(s) == 0:
        return UnknownRule(threshold=-np.inf, rate=rate, actions=actions)
    k = int(np.floor(rate * len(s)))  # this many known bottles fall below
    thr = float(s[0] - 1e-6) if k == 0 else float(0.5 * (s[k - 1] + s[k]))
    return UnknownRule(
        threshold=thr,
        rate=rate,
        n_val=len(s),
        val_called_unknown=float(np.mean(s < thr)),
        actions=actions,
    )


def agreement(probs: np.ndarray, method: str) -> float:
    """The alternative the nearness score was chosen over: the mean log-probability (nats)
    the clips ``(K, n_classes)`` give the bottle's decided class."""
    p = np.asarray(probs, dtype=np.float64)
    c, _ = decide(p, method)
    return float(np.mean(np.log(np.clip(p[:, c], _EPS, 1.0))))


def auroc(known: np.ndarray | list[float], unknown: np.ndarray | list[float]) -> float | None:
    """Area under the ROC curve of telling unknown bottles (lower score) from known ones:
    the probability that an unknown bottle scores below a known one (ties count half)."""
    k = np.asarray(known, dtype=np.float64)
    u = np.asarray(unknown, dtype=np.float64)
    if len(k) == 0 or len(u) == 0:
        return None
    below = (u[:, None] < k[None, :]).mean()
    ties = (u[:, None] == k[None, :]).mean()
    return float(below + 0.5 * ties)
