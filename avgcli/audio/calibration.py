"""Calibrating an audio model's posteriors: temperature scaling, reliability, ECE.

A classifier trained with cross-entropy is often over-confident: of the clips it labels with
probability 0.95, fewer than 95 % are right. Active listening stops on a posterior, so an
over-confident model stops too early. Temperature scaling (Guo et al., "On calibration of
modern neural networks", ICML 2017) divides the logits by one scalar ``T`` fitted on held-out
clips by minimising the negative log-likelihood:

    p_T(c | x) = softmax(z(x) / T)_c  =  p(c | x)^(1/T) / sum_k p(k | x)^(1/T)

(the second form needs only the posteriors, so it also calibrates an ensemble's averaged
probabilities). ``T > 1`` softens, ``T < 1`` sharpens; the arg-max, and so the accuracy of
every single clip, is unchanged.

The reliability diagram bins clips by confidence (their largest posterior) into ``bins``
equal-width bins on [0, 1]; the expected calibration error is the clip-weighted mean gap

    ECE = sum_b (n_b / n) |acc_b - conf_b|
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The search range of log T (T from 1/20 to 20).
_LOG_T_RANGE = (-3.0, 3.0)


def apply_temperature(posteriors: np.ndarray, temperature: float) -> np.ndarray:
    """Posteriors ``(n, n_classes)`` (rows summing to 1) scaled by ``1 / temperature`` in log
    space and renormalised; same shape."""
    logp = np.log(np.clip(np.asarray(posteriors, dtype=np.float64), 1e-12, None))
    z = logp / float(temperature)
    z -= z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def nll(posteriors: np.ndarray, labels: np.ndarray, temperature: float = 1.0) -> float:
    """Mean negative log-likelihood (nats per clip) of ``labels`` ``(n,)`` under the scaled
    posteriors."""
    p = apply_temperature(posteriors, temperature)
    return float(-np.log(np.clip(p[np.arange(len(labels)), labels], 1e-12, None)).mean())


def fit_temperature(posteriors: np.ndarray, labels: np.ndarray) -> float:
    """The ``T`` minimising :func:`nll` on these clips (golden-section search over log T in
    [-3, 3]: the NLL is unimodal in T). Fewer than two clips: 1.0 (nothing to fit)."""
    labels = np.asarray(labels, dtype=int)
    if len(labels) < 2:
        return 1.0
    lo, hi = _LOG_T_RANGE
    g = (np.sqrt(5.0) - 1) / 2

    def f(log_t: float) -> float:
        return nll(posteriors, labels, float(np.exp(log_t)))

    a, b = lo + (1 - g) * (hi - lo), lo + g * (hi - lo)
    fa, fb = f(a), f(b)
    for _ in range(60):  # the bracket shrinks by 0.618 each step: 6 * 0.618^60 ~ 1e-12
        if fa < fb:
            hi, b, fb = b, a, fa
            a = lo + (1 - g) * (hi - lo)
            fa = f(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = f(b)
    return round(float(np.exp((lo + hi) / 2)), 4)


@dataclass
class Reliability:
    """A reliability diagram: per confidence bin its clip count, mean confidence and accuracy
    (``nan`` in empty bins), and the expected calibration error (a fraction)."""

    edges: list[float]
    count: list[int]
    confidence: list[float]
    accuracy: list[float]
    ece: float

    def to_json(self) -> dict[str, object]:
        def clean(xs: list[float]) -> list[float | None]:
            return [None if np.isnan(x) else round(float(x), 4) for x in xs]

        return {
            "edges": [round(e, 4) for e in self.edges],
            "count": self.count,
            "confidence": clean(self.confidence),
            "accuracy": clean(self.accuracy),
            "ece": round(self.ece, 4),
        }


def reliability(posteriors: np.ndarray, labels: np.ndarray, bins: int = 10) -> Reliability:
    """Reliability diagram and ECE of posteriors ``(n, n_classes)`` against ``labels`` ``(n,)``."""
    p = np.asarray(posteriors, dtype=np.float64)
    labels = np.asarray(labels, dtype=int)
    conf = p.max(axis=1)
    right = (p.argmax(axis=1) == labels).astype(float)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, bins - 1)
    count, mean_conf, acc = [], [], []
    ece = 0.0
    for b in range(bins):
        m = which == b
        count.append(int(m.sum()))
        if m.any():
            mean_conf.append(float(conf[m].mean()))
            acc.append(float(right[m].mean()))
            ece += m.sum() / max(len(labels), 1) * abs(acc[-1] - mean_conf[-1])
        else:
            mean_conf.append(float("nan"))
            acc.append(float("nan"))
    return Reliability(edges.tolist(), count, mean_conf, acc, float(ece))
