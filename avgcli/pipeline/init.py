"""Start a data set folder from another data set's settings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from avgcli import __version__
from avgcli.camera import scaled_camera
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
    image_width: int | None = None,
) -> Path:
    """Copy ``source``'s manifest settings into ``folder`` without recordings, tables, models.

    ``image_width`` (pixels): the same camera (pose, field of view) at another resolution:
    width, height, focal lengths and principal point scaled together, e.g. 128 for a quick
    first look (4x fewer pixels for the grounding network). Returns the path of the new
    manifest.
    """
    if image_width is not None and not 32 <= image_width <= 4096:
        raise UsageError(f"--image-width {image_width}: use 32 to 4096 pixels")
    target = folder / MANIFEST_NAME
    if target.exists() and not force:
        raise UsageError(f"{target} exists; pass --force to replace it")
    m = load_manifest(source)
    # Settings only: what a run wrote (recordings, tables, models and which of them are
    # active) stays behind, all at once: clearing `models` alone would leave `active_models`
    # naming models that are gone, which the manifest's validation refuses.
    written: dict[str, Any] = {"recordings": [], "tables": {}, "models": {}, "active_models": {}}
    m = m.model_copy(deep=True, update=written)
    m.name = name or folder.resolve().name
    if image_width is not None:
        if m.camera is None:
            raise UsageError(f"--image-width: {source} has no camera settings to scale")
        m.camera = scaled_camera(m.camera, image_width)
    m.provenance = Provenance(
        avg_version=__version__, seed=seed if seed is not None else m.provenance.seed
    )
    folder.mkdir(parents=True, exist_ok=True)
    save_manifest(folder, m)
    return target

