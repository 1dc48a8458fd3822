"""The envelope-threshold noise gate (paper, Auditory Model).

"We set a threshold that is determined by some common signal envelope method to remove the
signal that is under the threshold." Here:

1. An envelope per frame on the MFCC frame grid (centred frames of ``frame_s``, hop = the
   MFCC hop, so a gate decision is one MFCC frame): the frame RMS (``rms``), or the mean
   magnitude of the analytic signal ``|hilbert(x)|`` (``hilbert``). In dB.
2. The clip's own noise floor: the ``noise_percentile``-th percentile of that envelope.
3. Hysteresis: the gate opens where the envelope rises ``threshold_db`` above the floor and
   closes only where it falls below ``threshold_db - hysteresis_db`` above it.
4. Open runs shorter than ``min_event_s`` are dropped.

Frames where the gate is closed are dropped before the classifier. A clip in which nothing
passes (all below threshold, e.g. an empty bottle in a quiet room) is kept whole, and the
result says so (``warning``) — a clip is never emptied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avgcli.manifest.schema import NoiseGate

_EPS = 1e-12


@dataclass(frozen=True)
class GateResult:
    """What the gate decided for one clip.

    Attributes
    ----------
    mask : np.ndarray
        ``(n_frames,)`` bool, True = keep the frame.
    envelope_db : np.ndarray
        ``(n_frames,)`` the envelope, dB re full scale.
    floor_db, open_db, close_db : float
        Noise floor and the two hysteresis levels, dB.
    warning : str | None
        Set when nothing passed and the clip was kept whole.
    """

    mask: np.ndarray
    envelope_db: np.ndarray
    floor_db: float
    open_db: float
    close_db: float
    warning: str | None = None

    @property
    def kept_fraction(self) -> float:
        return float(self.mask.mean()) if self.mask.size else 1.0


def frame_envelope(y: np.ndarray, hop: int, frame: int, method: str = "rms") -> np.ndarray:
    """Envelope per centred frame, linear amplitude.

    Parameters
    ----------
    y : np.ndarray
        ``(n_samples,)`` mono samples.
    hop : int
        Hop between frame centres, samples (frame ``i`` is centred on sample ``i * hop``).
    frame : int
        Frame length, samples.
    method : {"rms", "hilbert"}
        Frame RMS, or mean of ``|hilbert(y)|`` over the frame.

    Returns
    -------
    np.ndarray
        ``(1 + n_samples // hop,)`` float64, the same frame count as the MFCC.
    """
    y = np.asarray(y, dtype=np.float64)
    n_frames = 1 + len(y) // hop
    if method == "hilbert":
        from scipy.signal import hilbert

        sig = np.abs(hilbert(y)) if len(y) else y
    elif method == "rms":
        sig = y * y
    else:
        raise ValueError(f"unknown envelope {method!r}; use rms or hilbert")
    half = frame // 2
    padded = np.concatenate([np.zeros(half), sig, np.zeros(frame)])
    csum = np.concatenate([[0.0], np.cumsum(padded)])
    starts = np.arange(n_frames) * hop
    ends = starts + frame
    means = (csum[ends] - csum[starts]) / frame
    return np.sqrt(np.maximum(means, 0.0)) if method == "rms" else means


def _drop_short_runs(mask: np.ndarray, min_frames: int) -> np.ndarray:
    if min_frames <= 1 or not mask.any():
        return mask
    out = mask.copy()
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    for s, e in zip(starts, ends, strict=True):
        if e - s < min_frames:
            out[s:e] = False
    return out


def noise_gate(
    y: np.ndarray, sample_rate: int, settings: NoiseGate, hop: int | None = None
) -> GateResult:
    """Gate one clip on the frame grid of hop ``hop`` samples (default ``frame_s``).

    Parameters
    ----------
    y : np.ndarray
        ``(n_samples,)`` mono samples.
    sample_rate : int
        Hz.
    settings : NoiseGate
        Envelope, percentile, thresholds (dB), minimum event length (s).
    hop : int, optional
        Frame hop, samples; pass the MFCC hop so the mask lines up with MFCC frames.

    Returns
    -------
    GateResult
        ``mask`` has ``1 + n_samples // hop`` entries.
    """
    frame = max(1, round(settings.frame_s * sample_rate))
    hop = hop or frame
    env = frame_envelope(y, hop=hop, frame=max(frame, hop), method=settings.envelope)
    env_db = 20.0 * np.log10(env + _EPS)
    floor = float(np.percentile(env_db, settings.noise_percentile))
    open_db = floor + settings.threshold_db
    close_db = open_db - settings.hysteresis_db
    mask = np.zeros(len(env_db), dtype=bool)
    state = False
    for i, level in enumerate(env_db):  # a hysteresis is a tiny state machine
        state = level >= open_db if not state else level >= close_db
        mask[i] = state
    min_frames = int(np.ceil(settings.min_event_s * sample_rate / hop - 1e-9))
    mask = _drop_short_runs(mask, min_frames)
    warning = None
    if not mask.any():
        mask = np.ones_like(mask)
        warning = (
            f"nothing rose {settings.threshold_db:g} dB above the clip's noise floor "
            f"({floor:.1f} dB); the clip is kept whole"
        )
    return GateResult(mask, env_db, floor, open_db, close_db, warning)


def gate_frames(feats: np.ndarray, result: GateResult) -> np.ndarray:
    """Keep the MFCC frames the gate passed: ``(n_coef, n_frames)`` -> ``(n_coef, n_kept)``."""
    n = min(feats.shape[1], len(result.mask))
    return np.ascontiguousarray(feats[:, :n][:, result.mask[:n]])
