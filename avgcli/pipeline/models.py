"""Finding a data set's trained models: a model key, a folder, or the manifest's active model."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset

TRAIN_COMMAND = {"audio": "avg train-audio", "grounding": "avg train-grounding"}


def resolve(
    ds: Dataset, kind: str, ref: str | Path | None = None, flag: str = "--model"
) -> tuple[str, Path]:
    """``(name, folder)`` of the ``kind`` model ("audio" or "grounding") to use.

    ``ref`` is a key of ``manifest.models``, a model folder (absolute, relative to the working
    directory, to the data set, or to its ``models/``), or ``None`` for the active model.

    Raises:
        UsageError: no such model, or the data set has none of that kind (says how to train one).
    """
    models = {k: v for k, v in ds.manifest.models.items() if v.kind == kind}
    if ref is None:
        key = ds.manifest.active_models.get(kind)
        if key is None or key not in models:
            raise UsageError(
                f"data set {ds.root} has no {kind} model; train one with "
                f"`{TRAIN_COMMAND[kind]} --dataset {ds.root}` or pass {flag}"
            )
        path = ds.path(models[key].path)
        if not (path / "config.json").is_file():
            raise UsageError(
                f"the {kind} model {key!r} is missing from {path}; retrain it with "
                f"`{TRAIN_COMMAND[kind]}`"
            )
        return key, path
    name = str(ref)
    if name in models:
        return name, ds.path(models[name].path)
    for cand in (Path(name), ds.root / name, ds.root / "models" / name):
        if (cand / "config.json").is_file():
            return cand.name, cand
    known = ", ".join(sorted(models)) or "none"
    raise UsageError(f"{flag} {name!r}: no such {kind} model folder (the data set has: {known})")


def model_dir(
    ds: Dataset, kind: str, ref: str | Path | None = None, flag: str = "--model"
) -> Path:
    """The folder of :func:`resolve`."""
    return resolve(ds, kind, ref, flag)[1]


def _config(folder: Path) -> dict[str, Any]:
    import json

    try:
        cfg = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError):
        return {}
    return cfg if isinstance(cfg, dict) else {}


def _recipe_name(cfg: dict[str, Any]) -> str | None:
    name = cfg.get("recipe", {}).get("name") if isinstance(cfg.get("recipe"), dict) else None
    return str(name) if name is not None else None


def recipe_of(folder: Path) -> str | None:
    """The training recipe's name recorded in a model folder's ``config.json`` (or None)."""
    return _recipe_name(_config(folder))


def latest_of_recipe(ds: Dataset, recipe: str) -> tuple[str, Path] | None:
    """``(key, folder)`` of the audio model of the data set trained with ``recipe``: the active
    audio model when it is one, else the newest. A model trained without one contents
    (``train-audio --hold-out``, as the unknown-sound and enrolment benchmarks train them) is
    never chosen: it cannot name every contents of the data set."""
    active = ds.manifest.active_models.get("audio")
    best: tuple[str, Path] | None = None
    stamp = None
    for key, entry in ds.manifest.models.items():
        if entry.kind != "audio":
            continue
        folder = ds.path(entry.path)
        cfg = _config(folder)  # one read per model: its recipe and whether it held one out
        if _recipe_name(cfg) != recipe or cfg.get("held_out"):
            continue
        if key == active:
            return key, folder
        if stamp is None or entry.created > stamp:
            best, stamp = (key, folder), entry.created
    return best
