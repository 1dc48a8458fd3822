"""A trained sound classifier as later steps use it: ``AudioClassifier.load(model_dir)``.

A model folder holds::

    weights.pt          torch.save(state_dict) — loaded with weights_only=True, never unpickled
    config.json         recipe, model shape, feature spec, classes, decision method, data hash,
                        the unknown-sound rule (``"unknown"``, :mod:`avgcli.audio.unknown`)
    normalisation.json  per-feature mean and std of the training frames
    metrics.json        validation (and cross-validation) accuracies, training time
    MODEL_CARD.md       what it is, what it was trained on (the audio table's hash)
    unknown.pt          the training clips' features for the unknown-sound rule (tensors)

``predict_proba(clips, sample_rate)`` runs the model's whole chain (resample, windows, MFCC,
deltas, gate, normalisation, network) and returns ``(n_clips, n_classes)`` probabilities;
:func:`avgcli.audio.decision.decide` turns a bottle's clips into one decision.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avgcli import compute
from avgcli.audio.decision import decide
from avgcli.audio.frontend import FeatureExtractor, FeatureSpec, Normaliser
from avgcli.audio.netconfig import ModelConfig
from avgcli.audio.networks import build_model, config_of, pad_batch
from avgcli.audio.unknown import BANK, Bank, UnknownRule, penultimate
from avgcli.errors import UsageError
from avgcli.fsio import atomic_path, atomic_write_json, atomic_write_text
from avgcli.weights import load_weights_into

WEIGHTS = "weights.pt"
CONFIG = "config.json"
NORMALISATION = "normalisation.json"
METRICS = "metrics.json"
CARD = "MODEL_CARD.md"


#: Clips per inference batch on a CPU, by network: the 2-D CNN runs fastest in small batches
#: (its activations stay in cache: 16 clips a batch took half the time per clip of 128 on this
#: project's 2-core CPU, one thread), the Bi-GRU in large ones (its per-frame steps are shared;
#: 16 a batch was a third slower than 32 or 128). Eval-mode batch norm: clips of one length
#: (the protocol's) get the same answers in any batch; a clip padded to a longer one's length
#: may move by ~1e-4 (its padded frames pass the batch norms). On a GPU, large batches.
CPU_BATCH = {"cnn2d": 16, "bigru": 128}
GPU_BATCH = 256


def inference_batch(model: torch.nn.Module, device: torch.device | str) -> int:
    """The batch size :func:`unit_probabilities` uses for ``model`` on ``device``."""
    if torch.device(device).type != "cpu":
        return GPU_BATCH
    return CPU_BATCH.get(config_of(model).arch, 128)


@torch.no_grad()
def _over_units(
    fn: Any,
    model: torch.nn.Module,
    units: list[np.ndarray],
    norm: Normaliser,
    device: torch.device | str | None,
    batch_size: int | None,
) -> np.ndarray:
    """``fn(x, lengths) -> (batch, k)`` of ``model`` (put in eval mode) over feature units in
    batches of similar lengths, returned in the units' order as ``(n_units, k)`` float64
    (``(0, 0)`` for no units). The batches go to ``device`` (default: where the model's
    weights are), ``batch_size`` at a time (default :func:`inference_batch`); the results come
    back to the CPU."""
    model.eval()
    if device is None:
        p = next(model.parameters(), None)
        device = p.device if p is not None else torch.device("cpu")
    batch_size = batch_size or inference_batch(model, device)
    out: np.ndarray | None = None
    order = np.argsort([len(u) for u in units], kind="stable")
    for s in range(0, len(order), batch_size):
        idx = order[s : s + batch_size]
        x, lengths = pad_batch([norm(units[i]) for i in idx])
        y = fn(x.to(device), lengths).double().cpu().numpy()
        if out is None:
            out = np.zeros((len(units), y.shape[1]))
        out[idx] = y
    return out if out is not None else np.zeros((0, 0))


def unit_probabilities(
    model: torch.nn.Module,
    units: list[np.ndarray],
    norm: Normaliser,
    device: torch.device | str | None = None,
    batch_size: int | None = None,
) -> np.ndarray:
    """Softmax outputs ``(n_units, n_classes)`` of feature units ``[(n_frames, n_features)]``
    (``device``, ``batch_size``: see :func:`_over_units`)."""
    if not units:
        return np.zeros((0, config_of(model).n_classes))
    return _over_units(lambda x, n: torch.softmax(model(x, n).double(), dim=1), model, units,
                       norm, device, batch_size)  # fmt: skip


def unit_embeddings(
    model: torch.nn.Module,
    units: list[np.ndarray],
    norm: Normaliser,
    device: torch.device | str | None = None,
    batch_size: int | None = None,
) -> np.ndarray:
    """Penultimate features ``(n_units, D)``, unit length (see ``unknown.penultimate``)."""
    return _over_units(lambda x, n: penultimate(model, x, n), model, units, norm, device,
                       batch_size)  # fmt: skip


def per_clip_mean(values: np.ndarray, owner: np.ndarray, n_clips: int) -> np.ndarray:
    """The mean of unit values ``(n_units,)`` per clip (``owner[i]`` = clip of unit i)."""
    total = np.bincount(owner, weights=values, minlength=n_clips)
    count = np.bincount(owner, minlength=n_clips)
    return total / np.maximum(count, 1)


def clip_probabilities(
    unit_probs: np.ndarray, owner: np.ndarray, n_clips: int, method: str
) -> np.ndarray:
    """Combine the windows of each clip (``owner[i]`` = clip of unit i) with ``method``."""
    if len(owner) == n_clips and np.array_equal(owner, np.arange(n_clips)):
        return unit_probs
    out = np.zeros((n_clips, unit_probs.shape[1]))
    for c in range(n_clips):
        rows = unit_probs[owner == c]
        post = decide(rows, method)[1]
        if method == "vote":  # keep the vote's tie-break visible in the arg-max
            post = post + 1e-3 * rows.mean(axis=0)
            post /= post.sum()
        out[c] = post
    return out


@dataclass
class AudioClassifier:
    model: torch.nn.Module  # BiGRUClassifier, SpecCNN or Ensemble
    spec: FeatureSpec
    norm: Normaliser
    classes: list[str]
    decision: str = "vote"
    info: dict[str, Any] = field(default_factory=dict)
    bank: Bank | None = None  # training clips' features for the unknown-sound rule
    #: Posteriors of clips seen before, by a hash of their samples (the model is fixed and in
    #: eval mode, so a clip's answer never changes). Table III's replay driver draws the same
    #: held-out clips again and again; this made it several times faster.
    _seen: dict[bytes, np.ndarray] = field(default_factory=dict, repr=False)
    SEEN_MAX = 8192

    # -- inference ---------------------------------------------------------------------------
    def predict_proba(self, clips: list[np.ndarray], sample_rate: int) -> np.ndarray:
        """Class probabilities ``(n_clips, n_classes)`` of mono clips ``[(n_samples,)]``."""
        if not clips:
            return np.zeros((0, len(self.classes)))
        waves = [np.asarray(c, dtype=np.float32).reshape(-1) for c in clips]
        if any(len(w) == 0 for w in waves):
            raise UsageError("predict_proba: a clip holds no samples")
        keys = [
            hashlib.blake2b(w.tobytes(), digest_size=16, salt=sample_rate.to_bytes(8)).digest()
            for w in waves
        ]
        new = [i for i, k in enumerate(keys) if k not in self._seen]
        if new:
            todo = [waves[i] for i in new]
            if sample_rate != self.spec.sample_rate:
                from avgcli.audio.importer import resample

                todo = [resample(w, sample_rate, self.spec.sample_rate) for w in todo]
            units, owner = FeatureExtractor(self.spec).clips(todo)
            probs = unit_probabilities(self.model, units, self.norm)
            fresh = clip_probabilities(probs, owner, len(todo), self.decision)
            for i, p in zip(new, fresh, strict=True):
                if len(self._seen) >= self.SEEN_MAX:
                    self._seen.pop(next(iter(self._seen)))  # the oldest
                self._seen[keys[i]] = p
        return np.stack([self._seen[k] for k in keys])

    @property
    def unknown_rule(self) -> UnknownRule | None:
        """The unknown-sound rule stored with the model (None: a model from before it)."""
        d = self.info.get("unknown")
        return UnknownRule.from_json(d) if isinstance(d, dict) and self.bank is not None else None

    def unit_nearness(self, units: list[np.ndarray], actions: np.ndarray) -> np.ndarray:
        """Per feature unit ``(n,)``: similarity to the nearest training clip of its action
        (``actions (n,)``: indices into the rule's actions)."""
        assert self.bank is not None
        return self.bank.similarity(unit_embeddings(self.model, units, self.norm), actions)

    def nearness(self, clips: list[np.ndarray], actions: list[str], sample_rate: int) -> np.ndarray:
        """Per clip ``(n,)``: the unknown-sound score of mono clips heard by ``actions``."""
        rule = self.unknown_rule
        if rule is None or not clips:
            return np.zeros(len(clips))
        waves = [np.asarray(c, dtype=np.float32).reshape(-1) for c in clips]
        if sample_rate != self.spec.sample_rate:
            from avgcli.audio.importer import resample

            waves = [resample(w, sample_rate, self.spec.sample_rate) for w in waves]
        units, owner = FeatureExtractor(self.spec).clips(waves)
        act = np.array([rule.actions.index(a) if a in rule.actions else -1 for a in actions])
        return per_clip_mean(self.unit_nearness(units, act[owner]), owner, len(clips))

    def sounds_unknown(self, clips: list[np.ndarray], actions: list[str], sample_rate: int) -> bool:
        """Whether the clips of one bottle fit none of the known contents (False without a rule)."""
        rule = self.unknown_rule
        return rule is not None and rule.is_unknown(self.nearness(clips, actions, sample_rate))

    # -- files -------------------------------------------------------------------------------
    def save(self, folder: Path, metrics: dict[str, Any], card: str) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(folder / WEIGHTS) as tmp:
            torch.save(self.model.state_dict(), tmp)
        atomic_write_json(folder / NORMALISATION, self.norm.to_json())
        atomic_write_json(folder / METRICS, metrics)
        atomic_write_text(folder / CARD, card)
        if self.bank is not None:
            with atomic_path(folder / BANK) as tmp:
                torch.save(self.bank.to_tensors(), tmp)
        atomic_write_json(  # last: a folder with config.json is a finished model
            folder / CONFIG,
            {
                "kind": "audio",
                "classes": self.classes,
                "decision": self.decision,
                "model": config_of(self.model).to_json(),
                "features": self.spec.to_json(),
                **self.info,
            },
        )

    @classmethod
    def load(cls, folder: Path | str) -> AudioClassifier:
        """Load a model folder. Raises UsageError (one line) when it is not one."""
        folder = Path(folder)
        if not (folder / CONFIG).is_file() or not (folder / WEIGHTS).is_file():
            raise UsageError(
                f"{folder} is not an audio model folder (no {CONFIG} / {WEIGHTS}); "
                "train one with `avg train-audio`"
            )
        try:
            cfg = json.loads((folder / CONFIG).read_text())
            norm = Normaliser.from_json(json.loads((folder / NORMALISATION).read_text()))
            model = build_model(ModelConfig.from_json(cfg["model"]))
            load_weights_into(model, folder / WEIGHTS)  # a bad file: one-line refusal
            spec = FeatureSpec.from_json(cfg["features"])
        except (OSError, ValueError, KeyError, TypeError, RuntimeError) as e:
            raise UsageError(
                f"model folder {folder} is damaged ({type(e).__name__}: {e})"
            ) from None
        model.to(compute.current()).eval()
        bank = None
        if (folder / BANK).is_file():
            from avgcli.weights import load_torch_file

            bank = Bank.from_tensors(load_torch_file(folder / BANK))
        info = {
            k: v for k, v in cfg.items() if k not in ("classes", "decision", "model", "features")
        }
        return cls(model, spec, norm, list(cfg["classes"]), str(cfg["decision"]), info, bank=bank)
