"""Deterministic train/val/test splits and K folds, grouped by take and stratified.

A *group* is everything recorded from one filling of a bottle: the clips of one (content,
take), all actions. A group never straddles two splits (or two folds), so a model is never
tested on a bottle whose other clips it trained on. The *stratum* of a group is its content
and the set of actions it holds, so every split gets the same mix of content x action.

Within a stratum the groups are shuffled with a seeded generator keyed by the stratum's name
(adding a content does not reshuffle the others) and cut by the fractions, with the counts
rounded so that every split gets at least one group wherever a stratum has three or more.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Hashable, Sequence

import numpy as np

from avgcli.seeding import stable_seed


def _strata(
    groups: Sequence[Hashable], strata: Sequence[Hashable]
) -> dict[Hashable, list[Hashable]]:
    """stratum -> its distinct groups in first-seen order (a group must have one stratum)."""
    seen: dict[Hashable, Hashable] = {}
    out: dict[Hashable, list[Hashable]] = defaultdict(list)
    for g, s in zip(groups, strata, strict=True):
        if g in seen:
            if seen[g] != s:
                raise ValueError(f"group {g!r} has two strata ({seen[g]!r}, {s!r})")
            continue
        seen[g] = s
        out[s].append(g)
    return out


def _counts(n: int, fractions: tuple[float, float, float]) -> tuple[int, int, int]:
    """Largest-remainder rounding of ``n * fractions``.

    With three or more groups every split with a non-zero fraction gets at least one (taken
    from the largest), and the training split always gets one.
    """
    raw = np.array(fractions, dtype=np.float64) * n
    base = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - base), kind="stable")[: n - base.sum()]:
        base[i] += 1
    if n >= 3:
        for i in (2, 1):
            if base[i] == 0 and fractions[i] > 0:
                base[int(np.argmax(base))] -= 1
                base[i] += 1
    if n >= 1 and base[0] == 0:
        base[int(np.argmax(base))] -= 1
        base[0] += 1
    return int(base[0]), int(base[1]), int(base[2])


def _shuffled(items: list[Hashable], seed: int, stratum: Hashable) -> list[Hashable]:
    rng = np.random.default_rng(stable_seed(seed, "split", repr(stratum)))
    ordered = sorted(items, key=repr)
    return [ordered[i] for i in rng.permutation(len(ordered))]


def assign_splits(
    groups: Sequence[Hashable],
    strata: Sequence[Hashable],
    fractions: tuple[float, float, float] = (0.6, 0.2, 0.2),
    seed: int = 0,
) -> list[str]:
    """Split name per item (``groups[i]`` / ``strata[i]`` describe item ``i``)."""
    where: dict[Hashable, str] = {}
    for stratum, gs in _strata(groups, strata).items():
        order = _shuffled(gs, seed, stratum)
        n_train, n_val, _ = _counts(len(order), fractions)
        for i, g in enumerate(order):
            where[g] = "train" if i < n_train else "val" if i < n_train + n_val else "test"
    return [where[g] for g in groups]


def assign_folds(
    groups: Sequence[Hashable], strata: Sequence[Hashable], k: int, seed: int = 0
) -> np.ndarray:
    """Fold index ``0..k-1`` per item: each stratum's shuffled groups dealt round-robin.

    The deal starts where the previous stratum stopped, so the folds stay balanced in size
    when strata hold fewer groups than folds.
    """
    if k < 2:
        raise ValueError(f"folds must be at least 2, got {k}")
    fold_of: dict[Hashable, int] = {}
    offset = 0
    for stratum, gs in sorted(_strata(groups, strata).items(), key=lambda kv: repr(kv[0])):
        for i, g in enumerate(_shuffled(gs, seed, ("fold", stratum))):
            fold_of[g] = (offset + i) % k
        offset += len(gs)
    return np.array([fold_of[g] for g in groups], dtype=np.int64)
