"""Pictures for the viewer, in plain numpy (no Rerun here): waveform strips, log-mel
spectrogram images, attention overlays. Units: seconds, pixels, samples in [-1, 1]."""

from __future__ import annotations

import cv2
import numpy as np

from avgcli.view.paths import X_PER_S, Y_PER_UNIT


def peak(samples: np.ndarray) -> float:
    """The largest |sample| (0 for an empty clip)."""
    y = np.asarray(samples, dtype=np.float32).reshape(-1)
    return float(np.abs(y).max()) if y.size else 0.0


def waveform_strip(
    samples: np.ndarray, sample_rate: int, columns: int = 1000, scale: float | None = None
) -> np.ndarray:
    """A min/max envelope of ``samples`` (n,) as a zig-zag line ``(2 * k, 2)`` in plot units:
    x = ``X_PER_S`` per second from the clip start, y = ``-Y_PER_UNIT`` x amplitude / ``scale``
    (y down; ``scale`` 1 = full scale, :func:`peak` to fill the plot)."""
    y = np.asarray(samples, dtype=np.float32).reshape(-1)
    if y.size == 0:
        return np.zeros((0, 2), np.float32)
    y = y / (scale if scale else 1.0)
    k = max(1, min(columns, y.size))
    edges = np.linspace(0, y.size, k + 1).astype(int)
    lo = np.minimum.reduceat(y, edges[:-1])
    hi = np.maximum.reduceat(y, edges[:-1])
    t = edges[:-1] / sample_rate * X_PER_S
    pts = np.empty((2 * k, 2), np.float32)
    pts[0::2, 0], pts[0::2, 1] = t, -hi * Y_PER_UNIT
    pts[1::2, 0], pts[1::2, 1] = t, -lo * Y_PER_UNIT
    return pts


def series_strip(pairs: list[list[float]] | np.ndarray, peak: float | None = None) -> np.ndarray:
    """``[t_s, value]`` pairs as a line in plot units, y = ``-Y_PER_UNIT`` x value / peak
    (``peak``: the largest |value| unless given), so it lines up with :func:`waveform_strip`."""
    a = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
    if len(a) == 0:
        return np.zeros((0, 2), np.float32)
    scale = peak if peak else float(np.max(np.abs(a[:, 1]))) or 1.0
    return np.stack([a[:, 0] * X_PER_S, -a[:, 1] / scale * Y_PER_UNIT], 1).astype(np.float32)


def marker(t_s: float) -> np.ndarray:
    """A vertical line at ``t_s`` seconds spanning the waveform plot: (2, 2)."""
    x = t_s * X_PER_S
    return np.array([[x, -Y_PER_UNIT * 1.1], [x, Y_PER_UNIT * 1.1]], np.float32)


def spectrogram_image(samples: np.ndarray, sample_rate: int, n_mels: int = 64) -> np.ndarray:
    """Log-mel power spectrogram as an RGB image ``(n_mels, frames, 3)`` uint8 (magma), low
    frequencies at the bottom; 80 dB of range below the clip's peak, hop 256 samples."""
    import librosa

    y = np.asarray(samples, dtype=np.float32).reshape(-1)
    if y.size < 512:
        y = np.pad(y, (0, 512 - y.size))
    mel = librosa.feature.melspectrogram(
        y=y, sr=sample_rate, n_fft=1024, hop_length=256, n_mels=n_mels, power=2.0
    )
    db = librosa.power_to_db(mel, ref=np.max, top_db=80.0)  # (n_mels, frames), <= 0
    u8 = np.clip((db + 80.0) / 80.0 * 255.0, 0, 255).astype(np.uint8)[::-1]
    return cv2.cvtColor(
        cv2.applyColorMap(np.ascontiguousarray(u8), cv2.COLORMAP_MAGMA), cv2.COLOR_BGR2RGB
    )


def attention_overlay(
    attention: np.ndarray, size: tuple[int, int], alpha: float = 0.6
) -> np.ndarray:
    """Attention ``(h, w)`` (any non-negative weights) as an RGBA image of ``size`` (W, H):
    jet colours, opacity growing with the weight (0 where there is none)."""
    a = np.asarray(attention, dtype=np.float32)
    a = a / a.max() if a.size and a.max() > 0 else np.zeros_like(a)
    up = cv2.resize(a, size, interpolation=cv2.INTER_LINEAR)
    u8 = np.clip(up * 255, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(u8, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
    return np.dstack([rgb, (up * alpha * 255).clip(0, 255).astype(np.uint8)])
