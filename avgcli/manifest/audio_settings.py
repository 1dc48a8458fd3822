"""The audio part of the manifest: how clips are stored and featurised (MFCC front end, noise
gate), how a bottle is decided from its clips, and how ``avg record --all`` sweeps the contents
and actions (takes, fill range)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from avgcli.manifest.base import StrictModel


class MfccSettings(StrictModel):
    """MFCC front end (paper: Hamming window 30 ms, hop 15 ms, 21 coefficients)."""

    window: Literal["hamming", "hann"] = "hamming"
    """Analysis window shape."""
    window_s: float = Field(0.030, gt=0, description="Analysis window length, s.")
    hop_s: float = Field(0.015, gt=0, description="Hop between frames, s.")
    n_mfcc: int = Field(21, ge=1)
    """Cepstral coefficients kept per frame."""
    n_mels: int = Field(40, ge=1)
    """Mel bands before the DCT."""
    fmin: float = Field(0.0, ge=0, description="Lowest mel band edge, Hz.")
    fmax: float | None = Field(None, description="Highest mel band edge, Hz; null = Nyquist.")

    @model_validator(mode="after")
    def _hop_fits(self) -> MfccSettings:
        if self.hop_s > self.window_s:
            raise ValueError("hop_s must not exceed window_s")
        if self.n_mfcc > self.n_mels:
            raise ValueError("n_mfcc must not exceed n_mels")
        return self


class NoiseGate(StrictModel):
    """Envelope-threshold noise gate applied before the MFCC frames reach the classifier."""

    enabled: bool = True
    """Whether quiet frames are dropped before classification."""
    envelope: Literal["rms", "hilbert"] = "rms"
    """Envelope: frame RMS or the smoothed Hilbert magnitude."""
    frame_s: float = Field(0.015, gt=0, description="Envelope frame (use the MFCC hop), s.")
    noise_percentile: float = Field(
        10.0, gt=0, lt=100, description="Percentile of the envelope taken as the noise floor."
    )
    threshold_db: float = Field(6.0, ge=0, description="Open when this far above the floor, dB.")
    hysteresis_db: float = Field(3.0, ge=0, description="Close this far below the open level, dB.")
    min_event_s: float = Field(0.045, ge=0, description="Shorter open runs are dropped, s.")


class AudioSettings(StrictModel):
    sample_rate: int = Field(16000, ge=1000, description="Hz; every clip is stored at this rate.")
    channels: int = Field(1, ge=1)
    """Channels stored (recordings are mixed to mono on import)."""
    format: Literal["flac"] = "flac"
    """Container and codec of stored clips."""
    mfcc: MfccSettings = Field(default_factory=MfccSettings)
    """MFCC front end."""
    noise_gate: NoiseGate = Field(default_factory=NoiseGate)
    """Envelope-threshold noise gate."""
    decision: Literal["vote", "fusion"] = Field(
        "fusion",
        description="How a bottle is decided from its clips: majority vote (paper) or the sum "
        "of log-probabilities (posterior fusion).",
    )
    active_threshold: float = Field(
        0.995,
        gt=0.5,
        lt=1.0,
        description="Active listening stops once P(target) or P(not target) reaches this "
        "(run-task and eval-offline: --confidence).",
    )
    active_max_actions: int = Field(
        8,
        ge=1,
        le=32,
        description="Active listening performs at most this many sound-making actions per "
        "bottle, no action more than ceil(N / 4) times (--max-actions).",
    )
    active_calibrate: bool = Field(
        True,
        description="Active listening scales the model's posteriors by the temperature fitted "
        "on the validation split before they enter the belief.",
    )
    active_scene_rules: bool = Field(
        True,
        description="Active listening uses what the instruction implies about the table: at "
        "least one holder for a classification, an even prior for a yes/no question, the most "
        "likely bottle placed when every one was rejected (docs/task.md).",
    )
    unknown_check: bool = Field(
        False,
        description="Active listening puts back a bottle it would take whose clips fit none of "
        "the known contents (the model's unknown-sound threshold; docs/lab.md) and says so "
        "(run-task and eval-offline: --unknown/--no-unknown). Off by default: on a table of "
        "known contents it turns away a share of true targets (docs/lab.md).",
    )


class FillRange(StrictModel):
    low: float = Field(ge=0, le=1)
    """Lowest fill fraction of the bottle, 0..1."""
    high: float = Field(ge=0, le=1)
    """Highest fill fraction, 0..1, >= low."""

    @model_validator(mode="after")
    def _ordered(self) -> FillRange:
        if self.high < self.low:
            raise ValueError(f"high ({self.high}) is below low ({self.low})")
        return self


class AudioProtocol(StrictModel):
    """How `avg record --all` sweeps the contents and actions."""

    takes: int = Field(20, ge=1, description="Takes per content x action.")
    fill: FillRange = Field(default_factory=lambda: FillRange(low=0.2, high=0.8))
    """Fill fractions drawn uniformly per take (paper: 20-80 %)."""
