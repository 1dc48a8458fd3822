"""Start a data set folder from another data set's settings."""

from __future__ import annotations

from pathlib import Path

from avgcli import __version__
from avgcli.errors import UsageError
from avgcli.manifest.io import MANIFEST_NAME, load_manifest, save_manifest
from avgcli.manifest.schema import Provenance


def run_init(
    folder: Path,
    source: Path,
    *,
    name: str | None = None,
    seed: int | None = None,
    force: bool = False,
) -> Path:
    """Copy ``source``'s manifest settings into ``folder`` without recordings, tables, models.

    Returns the path of the new manifest.
    """
    target = folder / MANIFEST_NAME
    if target.exists() and not force:
        raise UsageError(f"{target} exists; pass --force to replace it")
    m = load_manifest(source)
    m = m.model_copy(deep=True)
    m.name = name or folder.resolve().name
    m.recordings = []
    m.tables = {}
    m.models = {}
    m.active_models = {}
    m.provenance = Provenance(
        avg_version=__version__, seed=seed if seed is not None else m.provenance.seed
    )
    folder.mkdir(parents=True, exist_ok=True)
    save_manifest(folder, m)
    return target
