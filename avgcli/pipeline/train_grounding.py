"""``avg train-grounding``: train the visual-language grounding network on the scene tables.

Writes ``models/<name>/`` (``weights.pt`` state_dict, ``config.json``, ``vocab.json``,
``train.json``, ``checkpoint.pt`` for ``--resume``), registers it in ``manifest.models`` and
makes it ``active_models["grounding"]``. The default name is ``grounding-<width>-s<seed>``
(``grounding-full-s0`` for ``--full``). Under ``torchrun`` every rank takes its share of the
scene batches (DDP); rank 0 alone writes files and the manifest.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from avgcli import distributed
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset, check_writable
from avgcli.manifest.schema import ModelEntry
from avgcli.tables import table_hash

Progress = Any


@dataclass
class TrainGroundingConfig:
    dataset: Path = Path("datasets/paper")
    epochs: int | None = None
    width: float | None = None
    full: bool = False
    photometric: bool = True
    device: str = "cpu"
    seed: int | None = None
    resume: bool = False
    out: str | None = None
    images_per_step: int | None = None
    lr: float | None = None


def default_name(cfg: TrainGroundingConfig, seed: int) -> str:
    if cfg.full:
        return f"grounding-full-s{seed}"
    w = cfg.width if cfg.width is not None else 0.125
    return f"grounding-w{w:g}-s{seed}"


def run_train_grounding(
    cfg: TrainGroundingConfig, progress: Progress | None = None
) -> dict[str, Any]:
    """Train, evaluate on ``val``, register the model. Returns the ``--json`` object
    ``{"model_dir", "val_tra", "train_seconds", ...}``."""
    from avgcli.grounding.evaluate import evaluate_split
    from avgcli.grounding.train import TrainSettings, train_grounding

    ds = Dataset.open(cfg.dataset)
    check_writable(ds.root)  # before any work: the tracked protocol stays as checked out
    data_hash = table_hash(ds, "scenes", "instructions")
    seed = cfg.seed if cfg.seed is not None else ds.manifest.provenance.seed
    if cfg.width is not None and not (0 < cfg.width <= 1):
        raise UsageError(f"--width {cfg.width} must lie in (0, 1]")
    if cfg.epochs is not None and cfg.epochs < 1:
        raise UsageError(f"--epochs {cfg.epochs} must be at least 1")
    settings = TrainSettings(seed=seed, full=cfg.full, width=cfg.width, photometric=cfg.photometric)
    if cfg.epochs is not None:
        settings.epochs = cfg.epochs
    if cfg.images_per_step is not None:
        settings.images_per_step = cfg.images_per_step
    if cfg.lr is not None:
        settings.lr = cfg.lr
    name = cfg.out or default_name(cfg, seed)
    folder = ds.root / "models" / name
    t0 = time.perf_counter()
    outcome = train_grounding(ds, folder, settings, cfg.device, cfg.resume, progress)
    info = distributed.init(cfg.device)
    result: dict[str, Any] = {"model_dir": str(folder), "train_seconds": round(outcome.seconds, 1)}
    if info.is_main:
        val = evaluate_split(ds, outcome.net.cpu(), outcome.vocab, "val")
        result["val_tra"] = val["tra_all"]
        result["val_tra_ci"] = val["tra_all_ci"]  # bootstrap over the validation scenes
        result["val_tra_by_scene"] = val["tra"]
        result["val_map50"] = val["map50"]
        result["steps"] = outcome.steps
        result["wall_seconds"] = round(time.perf_counter() - t0, 1)
        with ds.transaction() as m:  # others may have written meanwhile
            m.models[name] = ModelEntry(
                kind="grounding",
                path=ds.rel(folder),
                created=datetime.now(UTC),
                data_sha256=data_hash,
                metrics={"val_tra": float(val["tra_all"])}
                | ({"val_map50": float(val["map50"])} if val["map50"] is not None else {}),
            )
            m.active_models["grounding"] = name
    distributed.barrier(info)
    distributed.shutdown(info)
    return result
