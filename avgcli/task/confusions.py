"""Per-action confusion matrices of an audio model, the likelihoods of the active policy.

``C_a[c, j]`` counts validation clips of true contents ``c`` and action ``a`` that the model
labelled ``j``. They are computed once from the data set's validation split and cached as
``confusions.json`` in the model folder (keyed by the audio table's hash).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from avgcli.errors import UsageError
from avgcli.fsio import atomic_write_json
from avgcli.manifest.io import Dataset

CACHE = "confusions.json"


def compute_confusions(ds: Dataset, audio_dir: Path, split: str = "val") -> dict[str, np.ndarray]:
    """Confusion counts ``(n_classes, n_classes)`` per action on ``split``."""
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.audio.table import load_audio

    clf = AudioClassifier.load(audio_dir)
    data = load_audio(ds)
    n = len(clf.classes)
    out: dict[str, np.ndarray] = {}
    for a_idx, action in enumerate(data.action_names):
        rows = np.flatnonzero((data.splits == split) & (data.actions == a_idx))
        if rows.size == 0:
            raise UsageError(
                f"no {split!r} clips of action {action!r} to calibrate active listening"
            )
        post = clf.predict_proba([data.waves[i] for i in rows], data.sample_rate)
        conf = np.zeros((n, n))
        np.add.at(conf, (data.objects[rows], post.argmax(axis=1)), 1.0)
        out[action] = conf
    return out


def load_confusions(audio_dir: Path, ds: Dataset | None = None) -> dict[str, np.ndarray]:
    """The cached matrices, computing them from ``ds`` when the cache is missing or stale."""
    path = audio_dir / CACHE
    key = (
        ds.manifest.tables["audio"].sha256
        if ds is not None and "audio" in ds.manifest.tables
        else None
    )
    if path.is_file():
        cached = json.loads(path.read_text())
        if key is None or cached.get("table_sha256") == key:
            return {a: np.asarray(c, dtype=float) for a, c in cached["confusions"].items()}
    if ds is None:
        raise UsageError(f"{audio_dir} has no {CACHE}; active listening needs the data set")
    conf = compute_confusions(ds, audio_dir)
    atomic_write_json(
        path,
        {
            "table_sha256": key,
            "split": "val",
            "confusions": {a: c.astype(int).tolist() for a, c in conf.items()},
        },
    )
    return conf
