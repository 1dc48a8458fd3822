"""Saying "I don't know this sound": an open-set score for a bottle and its threshold.

A closed-set classifier always names one of the contents it was trained on. A bottle whose
filling it never heard still gets a name, often with a confident posterior, and the task would
place it. This module gives a bottle an *agreement score* and calls it ``unknown`` when the
score falls below a threshold fitted on the validation split of the known contents.

The score of a bottle heard through clips ``k = 1..K`` (one per action), with clip posteriors
``p_k(c)`` and the bottle's decision ``ĉ`` (the model's own decision method):

    s = (1/K) Σ_k log p_k(ĉ)                                      (nats, ≤ 0)

i.e. how sure, on average, each clip is of the class the bottle was given. A known filling
makes every action's clip agree with confidence; an unheard one scatters the clips over the
known contents it resembles, or is heard by some actions only. Other rules were compared
(the fused posterior's maximum, the least sure clip): see docs/lab.md.

The threshold ``τ`` is the ``rate`` quantile of the known validation bottles' scores (default
3 %, so about that share of known bottles is called unknown), stored with the model in
``config.json`` under ``"unknown"``. A bottle is unknown when ``s < τ``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from avgcli.audio.decision import decide

_EPS = 1e-12
#: The share of known validation bottles the fitted threshold calls unknown.
DEFAULT_RATE = 0.03
SCORES = ("agreement", "fused_max", "min_clip")


def bottle_score(probs: np.ndarray, method: str, score: str = "agreement") -> float:
    """The open-set score of one bottle from its clips' posteriors ``(n_clips, n_classes)``.

    ``agreement`` (the default, see the module docstring): mean log-probability, in nats, the
    clips give the bottle's decided class. ``fused_max``: log of the decision posterior's
    maximum. ``min_clip``: log-probability of the decided class in the least sure clip.
    Larger is more like a known contents.
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim == 1:
        p = p[None]
    c, post = decide(p, method)
    if score == "agreement":
        return float(np.mean(np.log(np.clip(p[:, c], _EPS, 1.0))))
    if score == "fused_max":
        return float(np.log(max(float(post[c]), _EPS)))
    if score == "min_clip":
        return float(np.log(max(float(p[:, c].min()), _EPS)))
    raise ValueError(f"unknown open-set score {score!r}; use one of {', '.join(SCORES)}")


def bottle_scores(
    probs: np.ndarray, groups: np.ndarray, method: str, score: str = "agreement"
) -> dict[int, float]:
    """Score every bottle: ``probs (n_clips, n_classes)``, ``groups (n_clips,)`` -> {g: s}."""
    return {int(g): bottle_score(probs[groups == g], method, score) for g in np.unique(groups)}


@dataclass(frozen=True)
class UnknownRule:
    """``unknown`` when a bottle's ``score`` is below ``threshold`` (fitted on ``n_val`` known
    validation bottles at ``rate``; ``val_called_unknown`` is the share it calls unknown)."""

    threshold: float
    rate: float = DEFAULT_RATE
    score: str = "agreement"
    n_val: int = 0
    val_called_unknown: float = 0.0

    def is_unknown(self, probs: np.ndarray, method: str) -> bool:
        """Whether the bottle heard through ``probs (n_clips, n_classes)`` is unknown."""
        return bottle_score(probs, method, self.score) < self.threshold

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> UnknownRule:
        return cls(
            threshold=float(d["threshold"]),
            rate=float(d.get("rate", DEFAULT_RATE)),
            score=str(d.get("score", "agreement")),
            n_val=int(d.get("n_val", 0)),
            val_called_unknown=float(d.get("val_called_unknown", 0.0)),
        )


def fit_rule(
    known_scores: np.ndarray | list[float], rate: float = DEFAULT_RATE, score: str = "agreement"
) -> UnknownRule:
    """The rule whose threshold is the ``rate`` quantile of known bottles' scores.

    The threshold sits halfway between the two scores around the quantile (so a bottle at
    exactly a validation score is not on the edge); with no scores it accepts everything.
    """
    s = np.sort(np.asarray(known_scores, dtype=np.float64))
    if len(s) == 0:
        return UnknownRule(threshold=-np.inf, rate=rate, score=score)
    k = int(np.floor(rate * len(s)))  # this many known bottles fall below
    thr = float(s[0] - 1.0) if k == 0 else float(0.5 * (s[k - 1] + s[k]))
    return UnknownRule(
        threshold=thr,
        rate=rate,
        score=score,
        n_val=len(s),
        val_called_unknown=float(np.mean(s < thr)),
    )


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
