"""avgcli.stats against textbook values (Newcombe 1998, Table I, method 3: Wilson, no
continuity correction) and the clustered interval against its two limits."""

from __future__ import annotations

import json
import math

import pytest

from avgcli.fsio import finite as strict
from avgcli.stats import clustered_ci, effective_n, fmt, proportion_ci, wilson


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [(81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611),
     (1, 29, 0.0061, 0.1718)],
)
def test_wilson_matches_newcombe(k: int, n: int, low: float, high: float) -> None:
    assert wilson(k, n) == pytest.approx([low, high], abs=1e-4)


def test_wilson_edges() -> None:
    assert wilson(0, 0) is None
    lo, hi = wilson(48, 48)  # type: ignore[misc]
    assert hi == 1.0 and lo == pytest.approx(0.9259, abs=1e-4)
    with pytest.raises(ValueError):
        wilson(5, 4)
    assert proportion_ci([True, False, True, True]) == wilson(3, 4)
    assert proportion_ci([]) is None


def test_clustered_ci_limits() -> None:
    # One item per cluster: exactly Wilson.
    vals = [1.0] * 7 + [0.0] * 3
    assert effective_n(vals, list(range(10))) == 10
    assert clustered_ci(vals, list(range(10))) == wilson(7, 10)
    # Clusters of five identical items: about one trial per cluster, not five.
    vals = [float(c % 2) for c in range(20) for _ in range(5)]
    clusters = [c for c in range(20) for _ in range(5)]
    n_eff = effective_n(vals, clusters)
    assert 20 <= n_eff <= 24
    lo, hi = clustered_ci(vals, clusters)  # type: ignore[misc]
    wide = wilson(10, 20)
    assert wide is not None and lo == pytest.approx(wide[0], abs=0.03)
    assert hi == pytest.approx(wide[1], abs=0.03)
    # Independent items inside clusters: close to the item count.
    vals = [float((3 * i) % 7 < 4) for i in range(200)]
    assert effective_n(vals, [i // 4 for i in range(200)]) > 100
    # Everything right: the number of clusters, never a zero-width interval.
    assert clustered_ci([1.0] * 30, [i // 3 for i in range(30)]) == wilson(10, 10)
    assert clustered_ci([], []) is None


def test_helpers_keep_json_strict() -> None:
    text = json.dumps(strict({"a": math.nan, "b": [1.0, math.inf], "c": {"d": 0.5}}),
                      allow_nan=False)
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": {"d": 0.5}}
    assert fmt(0.5, [0.25, 0.75]) == "50.0 % [25.0, 75.0]"
    assert fmt(math.nan) == "-" and fmt(None) == "-"


def test_newcombe_paired_matches_textbook() -> None:
    """Fagerland, Lydersen & Laake, Statistical Analysis of Contingency Tables (2017), Ch. 8:
    complete response before/after consolidation therapy (Cavo et al. 2012),
    [[59, 6], [16, 80]] -> -0.0621 (95 % CI -0.1186 to -0.0046)."""
    from avgcli.stats import newcombe_paired, paired_difference

    assert newcombe_paired(59, 6, 16, 80) == pytest.approx([-0.1186, -0.0046], abs=1e-4)
    first = [1] * 59 + [1] * 6 + [0] * 16 + [0] * 80
    second = [1] * 59 + [0] * 6 + [1] * 16 + [0] * 80
    d, ci = paired_difference(first, second)
    assert d == pytest.approx(-0.0621, abs=1e-4) and ci == newcombe_paired(59, 6, 16, 80)
    assert newcombe_paired(0, 0, 0, 0) is None


def test_paired_difference_clusters_and_agreement() -> None:
    from avgcli.stats import fmt_points, paired_difference

    a = [1.0] * 30 + [0.0] * 10
    b = [1.0] * 20 + [0.0] * 20
    d, (low, high) = paired_difference(a, b)  # type: ignore[misc]
    assert d == 0.25 and low < 0.25 < high
    # Two systems that agree everywhere: no difference seen, but not a zero-width interval.
    d0, (l0, h0) = paired_difference([1, 0, 1] * 10, [1, 0, 1] * 10)  # type: ignore[misc]
    assert d0 == 0.0 and l0 < 0 < h0
    assert paired_difference([], []) == (None, None)
    # Clusters of three copies: about as wide as the 40 distinct items, not as 120.
    _, one = paired_difference(a, b)
    _, copies = paired_difference(a * 3, b * 3, clusters=list(range(40)) * 3)
    _, naive = paired_difference(a * 3, b * 3)
    assert one is not None and copies is not None and naive is not None
    assert copies[1] - copies[0] == pytest.approx(one[1] - one[0], abs=0.03)
    assert naive[1] - naive[0] < copies[1] - copies[0] - 0.05
    with pytest.raises(ValueError):
        paired_difference([1, 0], [1])
    assert fmt_points(0.083, [-0.021, 0.18]) == "+8.3 pts [-2.1, +18.0]"
