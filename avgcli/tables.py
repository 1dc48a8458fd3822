"""Parquet tables of a data set (``tables/<name>.parquet``), readable by Hugging Face ``datasets``.

Media columns (audio, image, depth) are ``struct<bytes: binary, path: string>`` with the file
bytes inline, and the schema carries the ``huggingface`` metadata key, so that
``datasets.load_dataset("parquet", data_files=...)`` sees Audio / Image / ClassLabel features.
avg itself reads them with pyarrow only. Writes are atomic and registered in the manifest with
their row count and a content hash.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from avgcli.errors import UsageError
from avgcli.fsio import atomic_path, sha256_file
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import TableEntry

TABLE_DIR = "tables"


def blob_type() -> pa.DataType:
    """The Arrow type HF reads as Audio/Image: ``bytes`` first, plain ``binary``, nullable."""
    return pa.struct([pa.field("bytes", pa.binary()), pa.field("path", pa.string())])


def hf_audio(sampling_rate: int) -> dict[str, Any]:
    return {"sampling_rate": sampling_rate, "_type": "Audio"}


def hf_image() -> dict[str, Any]:
    return {"_type": "Image"}


def hf_class_label(names: list[str]) -> dict[str, Any]:
    return {"names": list(names), "_type": "ClassLabel"}


def hf_value(dtype: str) -> dict[str, Any]:
    return {"dtype": dtype, "_type": "Value"}


def with_hf_features(schema: pa.Schema, features: dict[str, Any]) -> pa.Schema:
    """Attach the ``huggingface`` metadata describing ``features`` to ``schema``."""
    meta = dict(schema.metadata or {})
    meta[b"huggingface"] = json.dumps({"info": {"features": features}}).encode()
    return schema.with_metadata(meta)


def write_table(
    ds: Dataset, name: str, table: pa.Table, features: dict[str, Any] | None = None
) -> TableEntry:
    """Write ``tables/<name>.parquet`` atomically and register it in ``ds.manifest.tables``.

    The caller saves the manifest. Returns the new entry (path, rows, sha256).
    """
    # Hugging Face `datasets` ignores the feature metadata (ClassLabel, Audio, Image) of a
    # schema with non-nullable fields, so every field is written nullable.
    nullable = pa.schema(
        [f.with_nullable(True) for f in table.schema], metadata=table.schema.metadata
    )
    table = table.cast(nullable)
    if features:
        table = table.replace_schema_metadata(with_hf_features(table.schema, features).metadata)
    path = ds.root / TABLE_DIR / f"{name}.parquet"
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", row_group_size=256)
    entry = TableEntry(
        path=f"{TABLE_DIR}/{name}.parquet",
        rows=table.num_rows,
        sha256=sha256_file(path),
        created=datetime.now(UTC),
    )
    ds.manifest.tables[name] = entry
    return entry


def read_table(ds: Dataset, name: str, columns: list[str] | None = None) -> pa.Table:
    """Read a registered table, with a one-line error that says how to build it."""
    entry = ds.manifest.tables.get(name)
    if entry is None:
        raise UsageError(
            f"data set {ds.root} has no {name!r} table; run `avg build-dataset --dataset {ds.root}`"
        )
    path = ds.path(entry.path)
    if not path.is_file():
        raise UsageError(
            f"table {entry.path} is missing from {ds.root}; rebuild it with `avg build-dataset`"
        )
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowInvalid, OSError) as e:
        raise UsageError(f"table {entry.path} is unreadable ({e}); rebuild it") from e


def table_hash(ds: Dataset, *names: str) -> str:
    """The content hash(es) a model or cache is keyed by: the tables' sha256, joined."""
    missing = [n for n in names if n not in ds.manifest.tables]
    if missing:
        raise UsageError(f"data set {ds.root} has no {missing[0]!r} table; run avg build-dataset")
    return "+".join(ds.manifest.tables[n].sha256[:16] for n in names)
