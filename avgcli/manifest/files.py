"""The data set's files: where a take or a scene lives, how its sidecar is written, re-indexing.

Layout under the data set folder::

    raw/audio/<object>/<action>/<take>.flac   + <take>.json   (sidecar: every fact of the take)
    raw/scenes/<type>/<index>.png             + <index>_depth.png (uint16, depth_scale units)
                                              + <index>.json  (sidecar: layout, split, seed)

An item is finished when its sidecar exists: the sidecar is written last, atomically, so
:func:`reindex` can rebuild ``manifest.recordings`` from the disk after any crash. Every writer
of recordings (``avg record``, the audio importer, the toy scenes of the tests) goes through
:func:`write_take` and :func:`write_scene`, so the layout is defined here and nowhere else.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile as sf

from avgcli import __version__
from avgcli.fsio import atomic_write_bytes, atomic_write_json
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import SPLITS, Recording, SplitName

AUDIO_DIR = "raw/audio"
SCENE_DIR = "raw/scenes"


def audio_paths(root: Path, obj: str, action: str, take: int) -> tuple[Path, Path]:
    """``(flac, sidecar)`` of take ``take`` of contents ``obj`` under action ``action``."""
    base = root / AUDIO_DIR / obj / action / f"{take:04d}"
    return base.with_suffix(".flac"), base.with_suffix(".json")


def scene_paths(root: Path, scene_type: int, index: int) -> tuple[Path, Path, Path]:
    """``(rgb_png, depth_png, sidecar)`` of scene ``index`` of type ``scene_type``."""
    base = root / SCENE_DIR / str(scene_type) / f"{index:05d}"
    return (
        base.with_suffix(".png"),
        base.parent / f"{base.name}_depth.png",
        base.with_suffix(".json"),
    )


def scene_split_indices(
    total: dict[SplitName, int], count: int | None
) -> Iterator[tuple[int, SplitName]]:
    """Scene indices per split. Split s owns a fixed index range, so index i is always the
    same scene; ``count`` takes a prefix of every range, sized in proportion to the ranges
    (largest remainder, so the sizes add up to ``count`` exactly)."""
    sizes = [total[s] for s in SPLITS]
    grand = sum(sizes)
    if count is None or count >= grand:
        take = sizes
    else:
        exact = [count * n / grand for n in sizes]
        take = [int(x) for x in exact]
        order = sorted(range(3), key=lambda i: exact[i] - take[i], reverse=True)
        for i in order[: count - sum(take)]:
            take[i] += 1
    start = 0
    for split, n, k in zip(SPLITS, sizes, take, strict=True):
        for i in range(start, start + k):
            yield i, split
        start += n


def audio_id(obj: str, action: str, take: int) -> str:
    return f"audio/{obj}/{action}/{take:04d}"


def scene_id(scene_type: int, index: int) -> str:
    return f"scene/{scene_type}/{index:05d}"


# -- encoding ------------------------------------------------------------------------------
def flac_bytes(samples: np.ndarray, sample_rate: int) -> bytes:
    """16-bit FLAC of mono float ``samples`` (clipped to [-1, 1]) at ``sample_rate`` Hz."""
    buf = io.BytesIO()
    sf.write(buf, np.clip(samples, -1.0, 1.0), sample_rate, format="FLAC", subtype="PCM_16")
    return buf.getvalue()


def png_bytes(image: np.ndarray) -> bytes:
    """PNG of ``image`` as OpenCV writes it (BGR for colour, uint16 for depth)."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


# -- writing -------------------------------------------------------------------------------
def write_take(
    ds: Dataset,
    obj: str,
    action: str,
    take: int,
    samples: np.ndarray,
    sample_rate: int,
    facts: dict[str, Any],
) -> str:
    """Write one audio take (FLAC, then its sidecar) and return its recording id.

    Args:
        samples: float32 mono samples, shape ``(n,)``, in [-1, 1].
        sample_rate: Hz.
        facts: what the sidecar says besides id, kind, object, action, take, sample rate and
            duration (driver, fill, seed, meta, ...).
    """
    flac, sidecar = audio_paths(ds.root, obj, action, take)
    rec_id = audio_id(obj, action, take)
    atomic_write_bytes(flac, flac_bytes(samples, sample_rate))
    atomic_write_json(
        sidecar,
        {
            "id": rec_id,
            "kind": "audio",
            "object": obj,
            "action": action,
            "take": take,
            "sample_rate": sample_rate,
            "duration_s": round(len(samples) / sample_rate, 6),
            **facts,
            "avg_version": __version__,
        },
    )
    return rec_id


def write_scene(
    ds: Dataset,
    scene_type: int,
    index: int,
    rgb: np.ndarray,
    depth: np.ndarray,
    depth_scale: float,
    facts: dict[str, Any],
) -> str:
    """Write one scene snapshot (colour PNG, depth PNG, then its sidecar); return its id.

    Args:
        rgb: uint8 array ``(H, W, 3)``, RGB order.
        depth: float array ``(H, W)``, metres along the optical axis, 0 = no reading.
        depth_scale: metres per unit of the 16-bit depth PNG.
        facts: what the sidecar says besides id, kind, type, index and depth (split, seed,
            driver, layout, ...).
    """
    rgb_path, depth_path, sidecar = scene_paths(ds.root, scene_type, index)
    rec_id = scene_id(scene_type, index)
    units = np.clip(np.round(depth / depth_scale), 0, 65535).astype(np.uint16)
    atomic_write_bytes(rgb_path, png_bytes(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)))
    atomic_write_bytes(depth_path, png_bytes(units))
    atomic_write_json(
        sidecar,
        {
            "id": rec_id,
            "kind": "scene",
            "scene_type": scene_type,
            "index": index,
            "depth": ds.rel(depth_path),
            "depth_scale": depth_scale,
            **facts,
            "avg_version": __version__,
        },
    )
    return rec_id


# -- index ---------------------------------------------------------------------------------
def recording_from_sidecar(ds: Dataset, sidecar: Path) -> Recording | None:
    """The manifest entry of a finished item, or None if the sidecar or its file is unusable."""
    try:
        meta = json.loads(sidecar.read_text())
        main = sidecar.with_suffix(".flac" if meta["kind"] == "audio" else ".png")
        if not main.is_file():
            return None
        return Recording(
            id=meta["id"],
            kind=meta["kind"],
            path=ds.rel(main),
            sidecar=ds.rel(sidecar),
            object=meta.get("object"),
            action=meta.get("action"),
            fill=meta.get("fill"),
            take=meta.get("take"),
            scene_type=meta.get("scene_type"),
            split=meta.get("split"),
            driver=meta["driver"],
            sample_rate=meta.get("sample_rate"),
            duration_s=meta.get("duration_s"),
            seed=meta.get("seed"),
        )
    except (OSError, ValueError, KeyError):
        return None


def reindex(ds: Dataset) -> int:
    """Make ``manifest.recordings`` list exactly the finished items on disk. Returns the count.

    Recovers takes written before a hard kill and drops entries whose files vanished.
    """
    found: list[Recording] = []
    for sub in (AUDIO_DIR, SCENE_DIR):
        folder = ds.root / sub
        if folder.exists():
            for sidecar in sorted(folder.rglob("*.json")):
                rec = recording_from_sidecar(ds, sidecar)
                if rec is not None:
                    found.append(rec)
    ds.manifest.recordings = found
    return len(found)
