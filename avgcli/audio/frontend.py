"""From waveforms to the frames the classifier sees: windows -> MFCC -> deltas -> noise gate.

One :class:`FeatureSpec` (stored with every model) fixes the whole chain, so training,
evaluation and the closed loop compute exactly the same features:

1. optional windows (``window_s``): a long recording is cut into windows of ``window_s``
   seconds with 50 % overlap; each window is a training example and a voter at test time.
   Clips shorter than one window stay whole.
2. MFCC ``(n_mfcc, n_frames)`` with the manifest's settings (:class:`TorchMfcc`, batched),
   or with ``kind="logmel"`` the log-mel spectrogram ``(n_mels, n_frames)`` in dB;
3. optional deltas: ``(3 * n_mfcc, n_frames)``; for log-mel the optional ``floor`` map
   (:func:`add_floor_map`): ``(2 * n_mels, n_frames)``.
4. the noise gate drops the frames below the clip's threshold (:mod:`avgcli.audio.gate`).

The output per unit is ``(n_kept_frames, n_features)``, time first, float32.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from avgcli.audio.features import FrameGeometry, TorchMfcc, add_deltas, add_floor_map
from avgcli.audio.gate import gate_frames, noise_gate
from avgcli.manifest.schema import MfccSettings, NoiseGate

FEATURE_VERSION = 1


def n_maps(kind: str, floor: bool) -> int:
    """Maps per frame: 2 for log-mel with the noise-floor map, else 1."""
    return 2 if kind == "logmel" and floor else 1


@dataclass(frozen=True)
class FeatureSpec:
    """Everything that determines the features (part of the cache key and the model)."""

    sample_rate: int
    mfcc: MfccSettings
    gate: NoiseGate
    deltas: bool = False
    window_s: float | None = None
    kind: Literal["mfcc", "logmel"] = "mfcc"
    floor: bool = False  # logmel: add the height-above-floor map

    def __post_init__(self) -> None:
        # A setting the kind cannot honour is refused, not ignored: a model card must say
        # what the features really were.
        if self.kind not in ("mfcc", "logmel"):
            raise ValueError(f"feature kind {self.kind!r}; choose mfcc or logmel")
        if self.deltas and self.kind != "mfcc":
            raise ValueError(f"deltas are MFCC deltas; feature kind {self.kind!r} has none")
        if self.floor and self.kind != "logmel":
            raise ValueError(f"the noise-floor map is a log-mel map; kind {self.kind!r} has none")
        if self.window_s is not None and self.window_s <= 0:
            raise ValueError(f"window_s={self.window_s} must be a positive number of seconds")

    @property
    def n_maps(self) -> int:
        """Spectrogram maps side by side in a log-mel frame (1 for MFCC)."""
        return n_maps(self.kind, self.floor)

    @property
    def n_features(self) -> int:
        if self.kind == "logmel":
            return self.mfcc.n_mels * self.n_maps
        return self.mfcc.n_mfcc * (3 if self.deltas else 1)

    def to_json(self) -> dict[str, Any]:
        return {
            "version": FEATURE_VERSION,
            "sample_rate": self.sample_rate,
            "mfcc": self.mfcc.model_dump(),
            "gate": self.gate.model_dump(),
            "deltas": self.deltas,
            "window_s": self.window_s,
            "kind": self.kind,
            "floor": self.floor,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FeatureSpec:
        return cls(
            sample_rate=int(d["sample_rate"]),
            mfcc=MfccSettings.model_validate(d["mfcc"]),
            gate=NoiseGate.model_validate(d["gate"]),
            deltas=bool(d["deltas"]),
            window_s=d.get("window_s"),
            kind=d.get("kind", "mfcc"),
            floor=bool(d.get("floor", False)),
        )


def cut_windows(
    waves: list[np.ndarray], sample_rate: int, window_s: float | None
) -> tuple[list[np.ndarray], np.ndarray]:
    """Cut clips into windows with 50 % overlap. Returns (segments, clip index per segment)."""
    if not window_s:
        return list(waves), np.arange(len(waves), dtype=np.int64)
    n = max(1, round(window_s * sample_rate))
    hop = max(1, n // 2)
    segs: list[np.ndarray] = []
    owner: list[int] = []
    for i, y in enumerate(waves):
        if len(y) <= n:
            segs.append(y)
            owner.append(i)
            continue
        for start in range(0, len(y) - n + 1, hop):
            segs.append(y[start : start + n])
            owner.append(i)
    return segs, np.asarray(owner, dtype=np.int64)


class FeatureExtractor:
    """Computes :class:`FeatureSpec` features for lists of clips (torch fast path)."""

    def __init__(self, spec: FeatureSpec) -> None:
        self.spec = spec
        self.mfcc = TorchMfcc(spec.mfcc, spec.sample_rate, logmel=spec.kind == "logmel")
        self.geometry: FrameGeometry = self.mfcc.geometry
        self.gate_warnings = 0

    def units(self, segments: list[np.ndarray]) -> list[np.ndarray]:
        """Features of already-windowed segments: ``[(n_kept_frames, n_features)]``."""
        spec = self.spec
        feats = self.mfcc.clips(segments)
        out: list[np.ndarray] = []
        for y, f in zip(segments, feats, strict=True):
            if spec.kind == "logmel" and spec.floor:
                f = add_floor_map(f)
            elif spec.deltas:
                f = add_deltas(f)
            if spec.gate.enabled:
                res = noise_gate(y, spec.sample_rate, spec.gate, hop=self.geometry.hop)
                if res.warning:
                    self.gate_warnings += 1
                f = gate_frames(f, res)
            out.append(np.ascontiguousarray(f.T, dtype=np.float32))
        return out

    def clips(self, waves: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        """Window (if the spec says so) and featurise. Returns (units, clip index per unit)."""
        segs, owner = cut_windows(waves, self.spec.sample_rate, self.spec.window_s)
        return self.units(segs), owner


@dataclass
class Normaliser:
    """Per-feature mean and standard deviation over the training frames."""

    mean: np.ndarray  # (n_features,)
    std: np.ndarray  # (n_features,)

    @classmethod
    def fit(cls, units: list[np.ndarray]) -> Normaliser:
        allf = np.concatenate(units, axis=0).astype(np.float64)
        std = allf.std(axis=0)
        return cls(allf.mean(axis=0).astype(np.float32), np.maximum(std, 1e-6).astype(np.float32))

    def __call__(self, unit: np.ndarray) -> np.ndarray:
        return ((unit - self.mean) / self.std).astype(np.float32)

    def to_json(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_json(cls, d: dict[str, list[float]]) -> Normaliser:
        return cls(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32))


def quiet_warnings() -> None:
    """librosa warns on clips shorter than the window; the gate result says it instead."""
    warnings.filterwarnings("ignore", message="n_fft=.*too large", category=UserWarning)
