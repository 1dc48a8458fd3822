"""The audio table ``tables/audio.parquet``: one row per recorded clip, FLAC bytes inline.

Columns: ``clip_id`` (string), ``object`` and ``action`` (ClassLabel: int64 index into the
manifest's contents / actions), ``fill`` (float32, fraction, null for imported clips),
``take`` (int64), ``driver`` (string), ``sample_rate`` (int32, Hz), ``duration_s`` (float32,
s), ``split`` (string: train/val/test), ``audio`` (``struct<bytes: binary, path: string>``,
the FLAC file). The schema's ``huggingface`` metadata declares Audio and ClassLabel features
(see docs/audio.md and the shared conventions), so Hugging Face ``datasets`` reads it as such.

:func:`load_audio` decodes the table back into arrays for training and evaluation (pyarrow and
soundfile only).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import soundfile as sf

from avgcli.audio.splits import assign_splits
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import Recording, TableEntry
from avgcli.tables import (
    blob_type,
    hf_audio,
    hf_class_label,
    hf_value,
    read_table,
    table_hash,
    write_table,
)

TABLE = "audio"
Progress = Callable[[int, int, str], None]


def decode_audio(data: bytes, what: str) -> tuple[np.ndarray, int]:
    """Decode audio bytes to mono float32 ``(n_samples,)`` and its rate (Hz).

    Raises:
        UsageError: the bytes are not a readable audio file, or hold no samples.
    """
    try:
        y, sr = sf.read(io.BytesIO(data), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, ValueError, TypeError) as e:
        reason = str(e).split(">: ")[-1].removeprefix("Error : ")
        raise UsageError(f"{what} is not a readable audio file ({reason})") from None
    if y.shape[0] == 0:
        raise UsageError(f"{what} holds no samples (an empty audio file)")
    return y.mean(axis=1).astype(np.float32), int(sr)


def audio_schema() -> pa.Schema:
    return pa.schema(
        [
            pa.field("clip_id", pa.string(), nullable=False),
            pa.field("object", pa.int64(), nullable=False),
            pa.field("action", pa.int64(), nullable=False),
            pa.field("fill", pa.float32()),
            pa.field("take", pa.int64(), nullable=False),
            pa.field("driver", pa.string()),
            pa.field("sample_rate", pa.int32(), nullable=False),
            pa.field("duration_s", pa.float32(), nullable=False),
            pa.field("split", pa.string(), nullable=False),
            pa.field("audio", blob_type()),
        ]
    )


def hf_features(contents: list[str], actions: list[str], sample_rate: int) -> dict:
    """The Hugging Face ``datasets`` features of the audio table."""
    return {
        "clip_id": hf_value("string"),
        "object": hf_class_label(contents),
        "action": hf_class_label(actions),
        "fill": hf_value("float32"),
        "take": hf_value("int64"),
        "driver": hf_value("string"),
        "sample_rate": hf_value("int32"),
        "duration_s": hf_value("float32"),
        "split": hf_value("string"),
        "audio": hf_audio(sample_rate),
    }


def _group_strata(recs: list[Recording]) -> tuple[list[tuple[str, int]], list[tuple]]:
    groups = [(str(r.object), int(r.take or 0)) for r in recs]
    actions: dict[tuple[str, int], set[str]] = {}
    for g, r in zip(groups, recs, strict=True):
        actions.setdefault(g, set()).add(str(r.action))
    strata = [(g[0], tuple(sorted(actions[g]))) for g in groups]
    return groups, strata


def build_audio_table(ds: Dataset, progress: Progress | None = None) -> TableEntry:
    """Turn ``manifest.recordings`` (kind audio) into ``tables/audio.parquet``.

    Every file is read and decoded before anything is written, so a corrupt or empty file
    stops the build with one line and leaves the old table and manifest as they were. The
    caller saves the manifest.

    Raises:
        UsageError: no audio recordings, an unknown content or action, an unreadable file.
    """
    m = ds.manifest
    recs = sorted((r for r in m.recordings if r.kind == "audio"), key=lambda r: r.id)
    if not recs:
        raise UsageError(
            f"data set {ds.root} has no audio recordings; record some with "
            f"`avg record --dataset {ds.root} --all` or import them with --import-audio DIR"
        )
    contents, actions = m.content_names, m.action_names
    rows: dict[str, list] = {f.name: [] for f in audio_schema()}
    for i, r in enumerate(recs):
        if progress is not None and i % 32 == 0:
            progress(i, len(recs), r.id)
        if r.object not in contents:
            raise UsageError(f"recording {r.id}: content {r.object!r} is not in the manifest")
        if r.action not in actions:
            raise UsageError(f"recording {r.id}: action {r.action!r} is not in the manifest")
        path = ds.path(r.path)
        try:
            data = path.read_bytes()
        except OSError as e:
            raise UsageError(f"cannot read {r.path} ({e.strerror}); re-record or reindex") from None
        y, sr = decode_audio(data, f"{r.path}")
        rows["clip_id"].append(r.id)
        rows["object"].append(contents.index(r.object))
        rows["action"].append(actions.index(r.action))
        rows["fill"].append(r.fill)
        rows["take"].append(int(r.take or 0))
        rows["driver"].append(r.driver)
        rows["sample_rate"].append(sr)
        rows["duration_s"].append(len(y) / sr)
        rows["audio"].append({"bytes": data, "path": r.path})
    groups, strata = _group_strata(recs)
    s = m.splits
    rows["split"] = assign_splits(groups, strata, (s.train, s.val, s.test), seed=s.seed)
    table = pa.Table.from_pydict(rows, schema=audio_schema())
    features = hf_features(contents, actions, m.audio.sample_rate)
    entry = write_table(ds, TABLE, table, features)
    if progress is not None:
        progress(len(recs), len(recs), "audio table")
    return entry


@dataclass
class AudioData:
    """The decoded audio table. Arrays are per clip, ``(n_clips,)``."""

    clip_ids: list[str]
    waves: list[np.ndarray]  # each (n_samples,) float32 at ``sample_rate``
    objects: np.ndarray  # int64 class index
    actions: np.ndarray  # int64 action index
    takes: np.ndarray  # int64
    groups: np.ndarray  # int64 id of (object, take): one bottle filling
    splits: np.ndarray  # str
    sample_rate: int
    classes: list[str]
    action_names: list[str]
    data_hash: str

    def __len__(self) -> int:
        return len(self.clip_ids)

    def without(self, name: str) -> tuple[AudioData, np.ndarray]:
        """The table without the contents ``name`` (for ``--hold-out``), and the kept clips.

        The remaining contents keep their order and are renumbered ``0..N-2``; the returned
        ``(n_kept,)`` array holds the kept clips' indices into this table.

        Raises:
            UsageError: ``name`` is not one of the table's contents.
        """
        if name not in self.classes:
            from avgcli.errors import unknown

            raise unknown("contents", name, self.classes, "--hold-out")
        drop = self.classes.index(name)
        keep = np.flatnonzero(self.objects != drop)
        remap = np.arange(len(self.classes)) - (np.arange(len(self.classes)) > drop)
        return (
            AudioData(
                clip_ids=[self.clip_ids[i] for i in keep],
                waves=[self.waves[i] for i in keep],
                objects=remap[self.objects[keep]],
                actions=self.actions[keep],
                takes=self.takes[keep],
                groups=self.groups[keep],
                splits=self.splits[keep],
                sample_rate=self.sample_rate,
                classes=[c for c in self.classes if c != name],
                action_names=self.action_names,
                data_hash=self.data_hash,
            ),
            keep,
        )


def load_audio(ds: Dataset) -> AudioData:
    """Read and decode ``tables/audio.parquet``, resampling any clip not at the manifest rate."""
    t = read_table(ds, TABLE)
    sr = ds.manifest.audio.sample_rate
    waves: list[np.ndarray] = []
    cols = t.to_pydict()
    for cid, blob in zip(cols["clip_id"], cols["audio"], strict=True):
        y, rate = decode_audio(blob["bytes"], f"clip {cid} of tables/audio.parquet")
        if rate != sr:
            from avgcli.audio.importer import resample

            y = resample(y, rate, sr)
        waves.append(y)
    objects = np.asarray(cols["object"], dtype=np.int64)
    takes = np.asarray(cols["take"], dtype=np.int64)
    keys = list(zip(objects.tolist(), takes.tolist(), strict=True))
    ids = {k: i for i, k in enumerate(sorted(set(keys)))}
    return AudioData(
        clip_ids=list(cols["clip_id"]),
        waves=waves,
        objects=objects,
        actions=np.asarray(cols["action"], dtype=np.int64),
        takes=takes,
        groups=np.asarray([ids[k] for k in keys], dtype=np.int64),
        splits=np.asarray(cols["split"]),
        sample_rate=sr,
        classes=ds.manifest.content_names,
        action_names=ds.manifest.action_names,
        data_hash=table_hash(ds, TABLE),
    )
