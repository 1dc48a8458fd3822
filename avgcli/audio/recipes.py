"""Training recipes: ``paper`` (exactly the paper's method) and ``best`` (ours).

``paper`` (Auditory Model section): MFCC (Hamming 30 ms, hop 15 ms, 21 coefficients), the
envelope-threshold noise gate, a Bi-GRU and a softmax classifier; a bottle is decided by the
majority vote of its four action clips. What the paper leaves open (hidden size, optimiser,
epochs) takes common defaults: one layer of 64 units, Adam 1e-3, batches of 32, early
stopping on the validation split.

``best`` keeps the data and the splits and changes the method: MFCC + deltas over *all*
frames (no gate: under loud ego-noise the gate throws away the quiet grain sounds that tell
cicada slough and empty apart), a small CNN front end, mean+max pooling over time, dropout
and weight decay, crop/gain/noise augmentation in feature space, two extra copies of every
training clip with the arm's ego-noise (an empty-bottle recording of the same action) added
(:mod:`avgcli.audio.augment`), an ensemble of three seeds (mean posterior), and posterior
fusion (sum of log-probabilities) of the four clips.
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
    gate: bool = True
    hidden: int = 64
    layers: int = 1
    dropout: float = 0.0
    frontend: Literal["none", "cnn"] = "none"
    pooling: Literal["last", "meanmax"] = "last"
    lr: float = 1e-3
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


RECIPES: dict[str, Recipe] = {
    "paper": Recipe(name="paper"),
    "best": Recipe(
        name="best",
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
