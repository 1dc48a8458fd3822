"""95 % intervals for the fractions avg prints (accuracy, TRA, ARA, OTSR).

Two cases, one rule each:

* **independent trials** (Table I's bottles, the online episodes of ``avg run-task``, each on a
  fresh scene): the Wilson score interval of ``k`` successes in ``n`` trials
  (:func:`wilson`);
* **clustered items** (Table III and the grounding TRA: several instructions share one
  recorded scene, an ARA counts several bottles of one instruction): the Wilson interval at the
  *effective* sample size ``n_eff = p (1 - p) / Var*``, where ``Var*`` is the variance of the
  fraction under a bootstrap that resamples whole clusters (scenes) with replacement
  (:func:`clustered_ci`). ``n_eff`` is clamped to ``[clusters, items]``: between one trial per
  scene (items of a scene all agree) and one per item (they are independent). When every item
  agrees (``p`` is 0 or 1, the bootstrap has no spread) ``n_eff`` is the number of clusters, so
  a perfect score on 48 scenes reads [0.926, 1], never [1, 1].

A difference between two systems on the same items (ours minus the paper's, paired) gets
Newcombe's square-and-add interval for paired proportions, at the same effective sample size
where items share clusters (:func:`paired_difference`).

Intervals are ``[low, high]`` lists of fractions rounded to 4 places, or ``None`` where nothing
was measured (``n = 0``), so JSON stays strict. :func:`fmt` writes a figure with its interval,
"72.9 % [59.0, 83.4]" (35 of 48 bottles), for tables.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence

import numpy as np

#: The two-sided 95 % normal quantile, Phi^-1(0.975).
Z95 = 1.959963984540054
BOOTSTRAP_DRAWS = 2000

Interval = list[float] | None


def wilson(k: float, n: float, z: float = Z95) -> Interval:
    """Wilson score interval of ``k`` successes in ``n`` trials (``k`` may be fractional).

    Args:
        k: successes, ``0 <= k <= n``.
        n: trials; ``n <= 0`` gives ``None``.
        z: normal quantile (1.96 for 95 %).

    Returns:
        ``[low, high]`` fractions in [0, 1], rounded to 4 places, or ``None``.
    """
    if n <= 0:
        return None
    if not 0 <= k <= n:
        raise ValueError(f"wilson: k={k} must lie in [0, n={n}]")
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return [round(max(0.0, centre - half), 4), round(min(1.0, centre + half), 4)]


def proportion_ci(values: Sequence[float | bool]) -> Interval:
    """Wilson interval of the mean of independent 0/1 outcomes ``values``."""
    v = np.asarray(values, dtype=np.float64)
    return wilson(float(v.sum()), float(len(v))) if len(v) else None


def _bootstrap_var(v: np.ndarray, inv: np.ndarray, k: int, draws: int, seed: int) -> float:
    """Variance of ``sum(v) / len(v)`` over ``draws`` resamples of the ``k`` clusters
    (``inv[i]``: the cluster of item ``i``), drawn with replacement, seeded."""
    sums = np.bincount(inv, weights=v, minlength=k)
    sizes = np.bincount(inv, minlength=k).astype(np.float64)
    picks = np.random.default_rng(seed).integers(0, k, size=(draws, k))
    w = np.zeros((draws, k))
    np.add.at(w, (np.arange(draws)[:, None], picks), 1.0)  # times each cluster was drawn
    return float(((w @ sums) / (w @ sizes)).var())


def effective_n(
    values: Sequence[float | bool],
    clusters: Sequence[Hashable],
    draws: int = BOOTSTRAP_DRAWS,
    seed: int = 0,
) -> float:
    """Effective number of independent trials of clustered 0/1 ``values``.

    ``n_eff = p (1 - p) / Var*`` with ``Var*`` the variance of ``sum(values) / len(values)``
    over ``draws`` bootstrap resamples of the clusters (seeded, so reruns agree), clamped to
    ``[number of clusters, number of items]``; the number of clusters where ``p`` is 0 or 1.
    """
    v = np.asarray(values, dtype=np.float64)
    if len(v) != len(clusters):
        raise ValueError("effective_n: one cluster label per value")
    if len(v) == 0:
        return 0.0
    _, inv = np.unique(np.asarray([repr(c) for c in clusters]), return_inverse=True)
    n_clusters = int(inv.max()) + 1
    p = float(v.mean())
    if p <= 0.0 or p >= 1.0 or n_clusters == len(v):
        return float(n_clusters if p <= 0.0 or p >= 1.0 else len(v))
    var = _bootstrap_var(v, inv, n_clusters, draws, seed)
    if var <= 0.0:
        return float(n_clusters)
    return float(min(len(v), max(n_clusters, p * (1 - p) / var)))


def clustered_ci(
    values: Sequence[float | bool], clusters: Sequence[Hashable] | None = None
) -> Interval:
    """95 % interval of the mean of 0/1 ``values`` whose items share ``clusters``.

    Without ``clusters`` (or with one item per cluster) this is :func:`proportion_ci`.
    """
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return None
    if clusters is None:
        return proportion_ci(v.tolist())
    n = effective_n(v.tolist(), clusters)
    return wilson(float(v.mean()) * n, n)


def newcombe_paired(a: float, b: float, c: float, d: float, z: float = Z95) -> Interval:
    """Newcombe's square-and-add interval (Newcombe 1998; Fagerland, Lydersen & Laake 2017,
    ch. 8) for ``p1 - p2`` of paired 0/1
    outcomes: ``a`` items where both succeed, ``b`` only the first, ``c`` only the second,
    ``d`` neither (counts may be fractional). ``None`` for no items."""
    n = a + b + c + d
    if n <= 0:
        return None
    p1, p2 = (a + b) / n, (a + c) / n
    w1, w2 = wilson(a + b, n, z), wilson(a + c, n, z)
    assert w1 is not None and w2 is not None
    (l1, u1), (l2, u2) = w1, w2
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    phi = 0.0
    if margins > 0:
        cross = a * d - b * c
        if cross > n / 2:
            phi = (cross - n / 2) / math.sqrt(margins)
        elif cross < 0:
            phi = cross / math.sqrt(margins)
    est = p1 - p2
    down1, up1, down2, up2 = p1 - l1, u1 - p1, p2 - l2, u2 - p2
    low = est - math.sqrt(max(0.0, down1**2 + up2**2 - 2 * phi * down1 * up2))
    high = est + math.sqrt(max(0.0, down2**2 + up1**2 - 2 * phi * down2 * up1))
    return [round(max(-1.0, low), 4), round(min(1.0, high), 4)]


def paired_difference(
    first: Sequence[float | bool],
    second: Sequence[float | bool],
    clusters: Sequence[Hashable] | None = None,
    draws: int = BOOTSTRAP_DRAWS,
    seed: int = 0,
) -> tuple[float | None, Interval]:
    """``mean(first) - mean(second)`` of paired 0/1 outcomes (item ``i`` of both systems on
    the same instruction or episode) and its 95 % interval: :func:`newcombe_paired`, with the
    counts scaled to the effective sample size where items share ``clusters`` (as in
    :func:`clustered_ci`: ``n_eff = Var_iid / Var*`` of the difference, ``Var*`` from a
    bootstrap over whole clusters, clamped to [clusters, items]). ``(None, None)`` for no
    items."""
    x1 = np.asarray(first, dtype=np.float64)
    x2 = np.asarray(second, dtype=np.float64)
    if len(x1) != len(x2):
        raise ValueError("paired_difference: both systems need the same items")
    n = len(x1)
    if n == 0:
        return None, None
    a = float(np.sum((x1 == 1) & (x2 == 1)))
    b = float(np.sum((x1 == 1) & (x2 == 0)))
    c = float(np.sum((x1 == 0) & (x2 == 1)))
    d = n - a - b - c
    scale = 1.0
    if clusters is not None:
        _, inv = np.unique(np.asarray([repr(k) for k in clusters]), return_inverse=True)
        k = int(inv.max()) + 1
        n_eff = float(k)
        diff = x1 - x2
        theta = float(diff.mean())
        var_iid = (float(np.mean(diff != 0)) - theta**2) / n
        if k < n and var_iid > 0:
            var = _bootstrap_var(diff, inv, k, draws, seed)
            n_eff = n if var <= 0 else min(n, max(k, var_iid * n / var))
        elif k == n:
            n_eff = float(n)
        scale = n_eff / n
    ci = newcombe_paired(a * scale, b * scale, c * scale, d * scale)
    return round(float(x1.mean() - x2.mean()), 4), ci


def fmt_points(d: float | None, ci: Interval = None) -> str:
    """A difference of fractions in percentage points: ``"+8.3 pts [-2.1, +18.0]"``."""
    if d is None or d != d:
        return "-"
    s = f"{100 * d:+.1f} pts"
    if ci is not None:
        s += f" [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]"
    return s


def fmt(x: float | None, ci: Interval = None, digits: int = 1) -> str:
    """``x`` as a percentage with its interval, ``"72.9 % [59.0, 83.4]"``; ``"-"`` for none."""
    if x is None or x != x:
        return "-"
    s = f"{100 * x:.{digits}f} %"
    if ci is not None:
        s += f" [{100 * ci[0]:.{digits}f}, {100 * ci[1]:.{digits}f}]"
    return s
