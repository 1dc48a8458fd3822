"""MFCC features (paper, Auditory Model): Hamming window 30 ms, hop 15 ms, 21 coefficients.

Two implementations of the same transform:

* :func:`mfcc_librosa` — the reference, one clip at a time through ``librosa.feature.mfcc``.
* :class:`TorchMfcc` — the fast path: a batch of clips through a framed ``torch.fft.rfft``, the same
  Slaney mel filterbank (``librosa.filters.mel``), ``power_to_db`` with librosa's per-clip
  ``top_db`` clamp and an orthonormal DCT-II. It matches librosa to 1e-4 relative
  (``tests/test_audio_features.py``).

Both return ``(n_mfcc, n_frames)`` per clip with ``n_frames = 1 + n_samples // hop``
(centred frames, zero padding, as librosa does). ``TorchMfcc(..., logmel=True)`` stops
before the DCT and returns the log-mel spectrogram ``(n_mels, n_frames)`` in dB (the ``best``
recipe's input). Window and hop are given in seconds in the
manifest and turned into samples here: at 16 kHz, 30 ms = 480 samples, 15 ms = 240 samples.

:func:`add_deltas` stacks first and second time derivatives (librosa's Savitzky-Golay
``delta`` with width 9), used by the ``best`` recipe.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from avgcli.manifest.schema import MfccSettings

#: librosa's defaults that the paper's description leaves open.
TOP_DB = 80.0
AMIN = 1e-10


@dataclass(frozen=True)
class FrameGeometry:
    """Window and hop in samples for a sample rate (the manifest gives seconds)."""

    n_fft: int
    hop: int

    @classmethod
    def of(cls, settings: MfccSettings, sample_rate: int) -> FrameGeometry:
        n_fft = round(settings.window_s * sample_rate)
        hop = round(settings.hop_s * sample_rate)
        return cls(n_fft=n_fft, hop=max(1, hop))

    def n_frames(self, n_samples: int) -> int:
        """Frames of a centred STFT of ``n_samples`` samples."""
        return 1 + n_samples // self.hop


def mfcc_librosa(y: np.ndarray, sample_rate: int, settings: MfccSettings) -> np.ndarray:
    """Reference MFCC of one mono clip.

    Parameters
    ----------
    y : np.ndarray
        Samples, shape ``(n_samples,)``, float in [-1, 1].
    sample_rate : int
        Hz.
    settings : MfccSettings
        Window/hop in seconds, coefficient and mel band counts.

    Returns
    -------
    np.ndarray
        ``(n_mfcc, n_frames)`` float32.
    """
    import librosa

    g = FrameGeometry.of(settings, sample_rate)
    out = librosa.feature.mfcc(
        y=np.asarray(y, dtype=np.float32),
        sr=sample_rate,
        n_mfcc=settings.n_mfcc,
        n_fft=g.n_fft,
        hop_length=g.hop,
        window=settings.window,
        n_mels=settings.n_mels,
        fmin=settings.fmin,
        fmax=settings.fmax,
        center=True,
        pad_mode="constant",
        power=2.0,
    )
    return out.astype(np.float32)


@lru_cache(maxsize=8)
def _mel_basis(
    sample_rate: int, n_fft: int, n_mels: int, fmin: float, fmax: float | None
) -> np.ndarray:
    import librosa

    return librosa.filters.mel(
        sr=sample_rate, n_fft=n_fft, n_mels=n_mels, fmin=fmin, fmax=fmax
    ).astype(np.float32)


def _dct_matrix(n_mfcc: int, n_mels: int) -> np.ndarray:
    """Orthonormal DCT-II as a matrix ``(n_mfcc, n_mels)`` (scipy ``dct(type=2, norm='ortho')``)."""
    n = np.arange(n_mels)
    k = np.arange(n_mfcc)[:, None]
    basis = np.cos(np.pi / n_mels * (n + 0.5) * k) * np.sqrt(2.0 / n_mels)
    basis[0] *= 1.0 / np.sqrt(2.0)
    return basis.astype(np.float64)


class TorchMfcc:
    """Batched MFCC in torch, numerically librosa's transform.

    Call with a batch ``(batch, n_samples)`` of equal-length clips (pad shorter ones and cut
    the frames with :meth:`FrameGeometry.n_frames`); returns ``(batch, n_mfcc, n_frames)``,
    or ``(batch, n_mels, n_frames)`` dB with ``logmel=True``.
    """

    def __init__(
        self, settings: MfccSettings, sample_rate: int, device: str = "cpu", logmel: bool = False
    ) -> None:
        self.settings = settings
        #: True: stop before the DCT and return the log-mel ``(n_mels, n_frames)`` in dB
        self.logmel = logmel
        self.sample_rate = sample_rate
        self.geometry = FrameGeometry.of(settings, sample_rate)
        g = self.geometry
        self.device = torch.device(device)
        if settings.window == "hamming":
            win = torch.hamming_window(g.n_fft, periodic=True, dtype=torch.float32)
        else:
            win = torch.hann_window(g.n_fft, periodic=True, dtype=torch.float32)
        self.window = win.to(self.device)
        mel = _mel_basis(sample_rate, g.n_fft, settings.n_mels, settings.fmin, settings.fmax)
        self.mel_t = torch.from_numpy(mel.T.copy()).to(self.device)  # (n_fft // 2 + 1, n_mels)
        self.mel_ri = self.mel_t.repeat_interleave(2, dim=0).contiguous()  # (n_fft + 2, n_mels)
        dct = _dct_matrix(settings.n_mfcc, settings.n_mels)  # (n_mfcc, n_mels)
        self.dct_t = torch.from_numpy(dct.T.copy()).to(self.device, torch.float32)

    #: Rows transformed at a time on the CPU: 16 two-second clips keep the framed signal
    #: (16 x 134 x 480 floats, 4 MB) in cache; one 256-row pass was 2x slower on 2 cores.
    cpu_chunk = 16

    @torch.no_grad()
    def __call__(self, batch: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(batch, dtype=torch.float32, device=self.device)
        if x.ndim == 1:
            x = x[None]
        # librosa's centred STFT: zero-pad n_fft // 2 each side, frames every hop samples.
        half = self.geometry.n_fft // 2
        n_frames = self.geometry.n_frames(x.shape[1])
        step = self.cpu_chunk if self.device.type == "cpu" else x.shape[0]
        out = [
            self._mfcc_padded(torch.nn.functional.pad(c, (half, half)), n_frames)
            for c in torch.split(x, max(1, step))
        ]
        return out[0] if len(out) == 1 else torch.cat(out)

    def _mfcc_padded(self, xp: torch.Tensor, n_frames: int) -> torch.Tensor:
        """Padded signal ``(B, n_samples + n_fft)`` -> ``(B, n_mfcc, n_frames)``.

        Written as unfold + rfft (what ``torch.stft`` does) with frequency as the last axis, so
        the power and mel steps run on contiguous memory and in one matrix product; the DCT is
        applied from the left so the result comes out ``(B, n_mfcc, T)`` contiguous.
        """
        g = self.geometry
        frames = xp.unfold(1, g.n_fft, g.hop)[:, :n_frames] * self.window  # (B, T, n_fft)
        spec = torch.view_as_real(torch.fft.rfft(frames, dim=-1))  # (B, T, n_fft // 2 + 1, 2)
        # |X|^2 mel-weighted in one product: square re and im in place, and let the filterbank
        # (each row repeated for re and im) do the sum re^2 + im^2.
        mel = torch.matmul(spec.square_().flatten(-2), self.mel_ri)  # (B, T, n_mels)
        db = mel.clamp_(min=AMIN).log10_().mul_(10.0)  # power_to_db
        peak = db.amax(dim=(1, 2), keepdim=True)
        db = torch.maximum(db, peak - TOP_DB)  # librosa's per-clip top_db clamp
        if self.logmel:
            return db.transpose(1, 2)  # (B, n_mels, T)
        return torch.matmul(self.dct_t.T, db.transpose(1, 2))  # (B, n_mfcc, T)

    def clips(self, clips: list[np.ndarray], batch_size: int | None = None) -> list[np.ndarray]:
        """MFCC of clips of any lengths: ``[(n_mfcc, n_frames_i)]`` float32.

        Clips are sorted by length and taken ``batch_size`` at a time (default
        :attr:`cpu_chunk` on the CPU, 256 on a GPU), each batch
        zero-padded to its longest clip plus librosa's ``n_fft // 2`` on both sides. The padding
        is the same zeros librosa's centred STFT pads with, it never raises the per-clip
        ``top_db`` peak, and frames past a clip's end are cut off, so each result equals
        :func:`mfcc_librosa` of that clip.
        """
        g = self.geometry
        half = g.n_fft // 2
        step = batch_size or (self.cpu_chunk if self.device.type == "cpu" else 256)
        order = sorted(range(len(clips)), key=lambda i: len(clips[i]))
        result: list[np.ndarray] = [np.empty(0)] * len(clips)
        with torch.no_grad():
            for start in range(0, len(order), step):
                idx = order[start : start + step]
                n = max(len(clips[i]) for i in idx)
                buf = np.zeros((len(idx), n + 2 * half), dtype=np.float32)
                for row, i in enumerate(idx):
                    buf[row, half : half + len(clips[i])] = clips[i]
                xp = torch.from_numpy(buf).to(self.device)
                feats = self._mfcc_padded(xp, g.n_frames(n)).cpu().numpy()
                for row, i in enumerate(idx):
                    result[i] = feats[row, :, : g.n_frames(len(clips[i]))].copy()
        return result


def add_floor_map(logmel: np.ndarray) -> np.ndarray:
    """Stack a log-mel spectrogram with its height above each band's noise floor.

    ``logmel`` is ``(n_mels, n_frames)`` in dB; returns ``(2 * n_mels, n_frames)``: the input,
    then the input minus each band's median over the clip's frames (dB above the band's
    typical level). Stationary noise sits near 0 in the second map whatever its level, so a
    faint burst stands out there (a per-clip spectral-subtraction view, as in PCEN-style
    front ends).
    """
    floor = np.median(logmel, axis=1, keepdims=True)
    return np.concatenate([logmel, logmel - floor], axis=0).astype(np.float32)


def add_deltas(feats: np.ndarray, width: int = 9) -> np.ndarray:
    """Stack MFCC with its first and second derivatives over time.

    Parameters
    ----------
    feats : np.ndarray
        ``(n_mfcc, n_frames)``.
    width : int
        Savitzky-Golay window, frames (odd, librosa's default 9); clips shorter than that use
        the largest odd width that fits (at least 3), a single frame gets zero deltas.

    Returns
    -------
    np.ndarray
        ``(3 * n_mfcc, n_frames)`` float32.
    """
    from scipy.signal import savgol_filter

    n = feats.shape[1]
    w = min(width, n if n % 2 == 1 else n - 1)
    if w < 3:
        zeros = np.zeros_like(feats)
        return np.concatenate([feats, zeros, zeros]).astype(np.float32)
    d1 = savgol_filter(feats, w, polyorder=2, deriv=1, axis=-1, mode="interp")
    d2 = savgol_filter(feats, w, polyorder=2, deriv=2, axis=-1, mode="interp")
    return np.concatenate([feats, d1, d2]).astype(np.float32)
