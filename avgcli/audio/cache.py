"""Feature cache: ``<data set>/cache/audio-features-<key>.npz``.

The key is a hash of the audio table's content hash and the :class:`FeatureSpec` (MFCC,
gate, deltas, window, feature version), so a rebuilt table or changed settings never reuse
stale features. Files are written atomically and read with ``allow_pickle=False``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from avgcli.audio.frontend import FeatureExtractor, FeatureSpec
from avgcli.fsio import atomic_path

CACHE_DIR = "cache"


def cache_key(data_hash: str, spec: FeatureSpec) -> str:
    blob = json.dumps({"data": data_hash, "spec": spec.to_json()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def cached_features(
    root: Path | None, data_hash: str, spec: FeatureSpec, waves: list[np.ndarray]
) -> tuple[list[np.ndarray], np.ndarray, bool]:
    """Units ``[(n_frames, n_features)]`` and their clip index, from the cache when it has them.

    ``root`` None disables the cache. Returns (units, owner, hit).
    """
    path = None
    if root is not None:
        path = root / CACHE_DIR / f"audio-features-{cache_key(data_hash, spec)}.npz"
        if path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    data, lengths, owner = z["data"], z["lengths"], z["owner"]
                bounds = np.concatenate([[0], np.cumsum(lengths)])
                units = [data[bounds[i] : bounds[i + 1]] for i in range(len(lengths))]
                return units, owner, True
            except (OSError, KeyError, ValueError):
                pass  # a damaged cache file is recomputed and replaced
    units, owner = FeatureExtractor(spec).clips(waves)
    if path is not None:
        with atomic_path(path) as tmp:
            np.savez(
                tmp,
                data=np.concatenate(units, axis=0),
                lengths=np.asarray([len(u) for u in units], np.int64),
                owner=owner,
            )
    return units, owner, False
