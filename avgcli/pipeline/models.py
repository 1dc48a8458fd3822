"""Finding a data set's trained models: ``--model PATH`` or the manifest's active model."""

from __future__ import annotations

from pathlib import Path

from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset

TRAIN_COMMAND = {"audio": "avg train-audio", "grounding": "avg train-grounding"}


def model_dir(ds: Dataset, kind: str, override: Path | None = None, flag: str = "--model") -> Path:
    """The model folder to use for ``kind`` ("audio" or "grounding").

    Raises:
        UsageError: the override is not a model folder, or the data set has no such model.
    """
    if override is not None:
        path = override if override.is_absolute() or override.exists() else ds.root / override
        if not (path / "config.json").is_file():
            raise UsageError(f"{flag} {override}: not a model folder (no config.json in it)")
        return path
    key = ds.manifest.active_models.get(kind)
    if key is None:
        raise UsageError(
            f"data set {ds.root} has no {kind} model; train one with "
            f"`{TRAIN_COMMAND[kind]} --dataset {ds.root}` or pass {flag}"
        )
    path = ds.path(ds.manifest.models[key].path)
    if not (path / "config.json").is_file():
        raise UsageError(
            f"the {kind} model {key!r} is missing from {path}; retrain it with "
            f"`{TRAIN_COMMAND[kind]}`"
        )
    return path
