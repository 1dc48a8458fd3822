"""Training recipes: ``paper`` (exactly the paper's method) and ``best`` (ours).

``paper`` (Auditory Model section): MFCC (Hamming 30 ms, hop 15 ms, 21 coefficients), the
envelope-threshold noise gate, a Bi-GRU and a softmax classifier; a bottle is decided by the
majority vote of its four action clips. What the paper leaves open (hidden size, optimiser,
epochs) takes common defaults: one layer of 64 units, Adam 1e-3, batches of 32, early
stopping on the validation split.

``best`` keeps the data and the splits and changes the method (chosen on the validation
split; docs/audio.md): the log-mel spectrogram (64 bands) over *all* frames (no gate: under
loud ego-noise the gate throws away the quiet sounds that tell cicada slough, alcohol and
empty apart) plus a second map of each cell's height above its band's median (the noise
floor), a small 2-D CNN (:mod:`avgcli.audio.cnn`) with mean+max pooling over time,
spectrogram augmentation (time shift, band masking, gain), a one-cycle learning rate over 60
epochs, an ensemble of three seeds (mean posterior), and posterior fusion (sum of
log-probabilities) of the four clips.

``best-bands`` is ``best`` with the network's last block kept per frequency band
(``freq_pool="bands"``) instead of averaged over frequency: where in the spectrum a sound
lies reaches the output layer. Measured, not adopted (docs/audio.md).

``best-gru`` is the earlier best recipe, kept for comparison: MFCC + deltas, a 1-D CNN front
end before the Bi-GRU, feature-space augmentation, two copies of every training clip with the
arm's ego-noise mixed in (:mod:`avgcli.audio.augment`), early stopping.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

from avgcli.errors import unknown


@dataclass(frozen=True)
class Recipe:
    name: str
    deltas: bool = False
    n_mfcc: int | None = None  # None: the manifest's MFCC settings
    n_mels: int | None = None
    features: Literal["mfcc", "logmel"] = "mfcc"
    floor: bool = False  # logmel: add the height-above-noise-floor map
    gate: bool = True
    hidden: int = 64
    layers: int = 1
    dropout: float = 0.0
    model: Literal["bigru", "cnn2d"] = "bigru"
    channels: int = 16  # cnn2d: width of the first conv block
    time_stride: int = 1  # cnn2d: stride over frames of the first convolution
    freq_pool: Literal["mean", "bands"] = "mean"  # cnn2d: pooling of the last block over frequency
    frontend: Literal["none", "cnn"] = "none"
    pooling: Literal["last", "meanmax"] = "last"
    lr: float = 1e-3
    schedule: Literal["constant", "onecycle"] = "constant"
    weight_decay: float = 0.0
    batch_size: int = 32
    epochs: int = 40
    patience: int = 8
    label_smoothing: float = 0.0
    augment: bool = False
    noise_mix: int = 0  # noisy copies per training clip (ego-noise from empty-bottle clips)
    decision: Literal["vote", "fusion"] = "vote"
    members: int = 1  # an ensemble of this many networks (different seeds)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


_BEST = Recipe(
    name="best",
    features="logmel",
    n_mels=64,
    floor=True,
    gate=False,
    model="cnn2d",
    channels=16,
    time_stride=2,
    dropout=0.3,
    lr=2e-3,
    schedule="onecycle",
    weight_decay=1e-3,
    epochs=60,
    patience=60,  # no early stop: keep the best validation epoch of the whole cycle
    label_smoothing=0.05,
    augment=True,
    decision="fusion",
    members=3,
)

RECIPES: dict[str, Recipe] = {
    "paper": Recipe(name="paper"),
    "best": _BEST,
    # ``best`` with the last block's frequency bands kept instead of averaged (docs/audio.md)
    "best-bands": replace(_BEST, name="best-bands", freq_pool="bands"),
    "best-gru": Recipe(
        name="best-gru",
        deltas=True,
        dropout=0.2,
        frontend="cnn",
        pooling="meanmax",
        lr=2e-3,
        weight_decay=1e-3,
        epochs=40,
        patience=10,
        label_smoothing=0.05,
        augment=True,
        noise_mix=2,
        gate=False,
        decision="fusion",
        members=3,
    ),
}


def get_recipe(name: str, epochs: int | None = None, members: int | None = None) -> Recipe:
    """The named recipe, with ``epochs`` and ensemble ``members`` overridden when given."""
    if name not in RECIPES:
        raise unknown("recipe", name, list(RECIPES), "--recipe")
    r = RECIPES[name]
    if epochs is not None:
        r = replace(r, epochs=epochs)
    if members is not None:
        if members < 1:
            from avgcli.errors import UsageError

            raise UsageError(f"--members {members} must be at least 1")
        r = replace(r, members=members)
    return r
