"""Deciding a bottle from its clips (one per action).

* ``vote`` — the paper's majority vote over the clips' arg-max classes. Ties (2-2, 1-1-1-1 with
  four clips) go to the tied class with the largest summed probability.
* ``fusion`` — posterior fusion: the sum of the clips' log-probabilities (independent clips,
  flat prior), renormalised.

Both return the chosen class and a posterior over the classes; for ``vote`` the posterior is
the vote share (what the vote knows), for ``fusion`` the normalised product of the clips'
posteriors.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Method = Literal["vote", "fusion"]
METHODS: tuple[str, ...] = ("vote", "fusion")
_EPS = 1e-12


def decide(probs: np.ndarray, method: str = "vote") -> tuple[int, np.ndarray]:
    """Decide one bottle.

    Parameters
    ----------
    probs : np.ndarray
        ``(n_clips, n_classes)`` per-clip class probabilities (rows sum to 1).
    method : {"vote", "fusion"}

    Returns
    -------
    tuple[int, np.ndarray]
        The class index and a posterior ``(n_classes,)`` that sums to 1.
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[0] == 0:
        raise ValueError(f"probs must be (n_clips, n_classes) with n_clips >= 1, got {p.shape}")
    if method == "fusion":
        logp = np.log(np.clip(p, _EPS, 1.0)).sum(axis=0)
        post = np.exp(logp - logp.max())
        post /= post.sum()
        return int(np.argmax(post)), post
    if method == "vote":
        n_classes = p.shape[1]
        votes = np.bincount(p.argmax(axis=1), minlength=n_classes).astype(np.float64)
        tied = np.flatnonzero(votes == votes.max())
        winner = int(tied[np.argmax(p[:, tied].sum(axis=0))])
        return winner, votes / votes.sum()
    raise ValueError(f"unknown decision method {method!r}; use vote or fusion")


def decide_many(probs: np.ndarray, groups: np.ndarray, method: str) -> dict[int, int]:
    """Decide every group: ``probs (n_clips, n_classes)``, ``groups (n_clips,)`` -> {g: class}."""
    out: dict[int, int] = {}
    for g in np.unique(groups):
        out[int(g)] = decide(probs[groups == g], method)[0]
    return out
