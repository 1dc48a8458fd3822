"""What active listening knows of its audio model, from the validation split.

* Per-action confusion matrices, the likelihoods of the expected information gain:
  ``C_a[c, j]`` counts validation clips of true contents ``c`` and action ``a`` that the model
  labelled ``j``.
* The calibration temperature ``T`` of the model's posteriors (:mod:`avgcli.audio.calibration`),
  fitted on the same clips, and their reliability before and after.

Both come from one pass over the data set's validation split, cached as ``confusions.json``
in the model folder (keyed by the audio table's hash, with the per-clip posteriors so that a
report can redraw the reliability diagram without the model).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avgcli.audio.calibration import Reliability, apply_temperature, fit_temperature, reliability
from avgcli.errors import UsageError
from avgcli.fsio import atomic_write_json
from avgcli.manifest.io import Dataset

CACHE = "confusions.json"


@dataclass
class ValidationView:
    """An audio model seen on the validation split: per action the clips' true contents
    ``(n_a,)`` and posteriors ``(n_a, n_classes)``."""

    labels: dict[str, np.ndarray]
    posteriors: dict[str, np.ndarray]

    @property
    def confusions(self) -> dict[str, np.ndarray]:
        """Confusion counts ``(n_classes, n_classes)`` per action."""
        out = {}
        for a, post in self.posteriors.items():
            n = post.shape[1]
            conf = np.zeros((n, n))
            np.add.at(conf, (self.labels[a], post.argmax(axis=1)), 1.0)
            out[a] = conf
        return out

    def pooled(self) -> tuple[np.ndarray, np.ndarray]:
        """Every action's clips together: posteriors ``(n, n_classes)``, labels ``(n,)``."""
        acts = sorted(self.posteriors)
        return (
            np.concatenate([self.posteriors[a] for a in acts]),
            np.concatenate([self.labels[a] for a in acts]),
        )

    def temperature(self) -> float:
        """The calibration temperature fitted on all the clips."""
        return fit_temperature(*self.pooled())

    def reliability(self, temperature: float = 1.0, bins: int = 10) -> Reliability:
        post, labels = self.pooled()
        return reliability(apply_temperature(post, temperature), labels, bins)


def compute_validation(ds: Dataset, audio_dir: Path, split: str = "val") -> ValidationView:
    """The model's posteriors on every ``split`` clip, per action."""
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.audio.table import load_audio

    clf = AudioClassifier.load(audio_dir)
    data = load_audio(ds)
    labels, posts = {}, {}
    for a_idx, action in enumerate(data.action_names):
        rows = np.flatnonzero((data.splits == split) & (data.actions == a_idx))
        if rows.size == 0:
            raise UsageError(
                f"no {split!r} clips of action {action!r} to calibrate active listening"
            )
        posts[action] = clf.predict_proba([data.waves[i] for i in rows], data.sample_rate)
        labels[action] = data.objects[rows].astype(int)
    return ValidationView(labels, posts)


def compute_confusions(ds: Dataset, audio_dir: Path, split: str = "val") -> dict[str, np.ndarray]:
    """Confusion counts ``(n_classes, n_classes)`` per action on ``split``."""
    return compute_validation(ds, audio_dir, split).confusions


def load_validation(audio_dir: Path, ds: Dataset | None = None) -> ValidationView:
    """The cached validation view, computed from ``ds`` when the cache is missing, stale or
    from an older release (confusions without posteriors)."""
    path = audio_dir / CACHE
    key = (
        ds.manifest.tables["audio"].sha256
        if ds is not None and "audio" in ds.manifest.tables
        else None
    )
    if path.is_file():
        cached = json.loads(path.read_text())
        fresh = key is None or cached.get("table_sha256") == key
        if fresh and "posteriors" in cached:
            return ValidationView(
                {a: np.asarray(v, dtype=int) for a, v in cached["labels"].items()},
                {a: np.asarray(v, dtype=float) for a, v in cached["posteriors"].items()},
            )
    if ds is None:
        raise UsageError(f"{audio_dir} has no {CACHE}; active listening needs the data set")
    view = compute_validation(ds, audio_dir)
    atomic_write_json(
        path,
        {
            "table_sha256": key,
            "split": "val",
            "confusions": {a: c.astype(int).tolist() for a, c in view.confusions.items()},
            "temperature": view.temperature(),
            "labels": {a: v.tolist() for a, v in view.labels.items()},
            "posteriors": {a: v.tolist() for a, v in view.posteriors.items()},
        },
    )
    return view


def load_confusions(audio_dir: Path, ds: Dataset | None = None) -> dict[str, np.ndarray]:
    """The cached confusion matrices (see :func:`load_validation`)."""
    return load_validation(audio_dir, ds).confusions
