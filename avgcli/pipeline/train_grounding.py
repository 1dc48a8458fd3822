"""``avg train-grounding``: train the visual-language grounding network on the scene tables.

Writes ``models/<name>/`` (``weights.pt`` state_dict, ``config.json``, ``vocab.json``,
``train.json``, ``checkpoint.pt`` for ``--resume``), registers it in ``manifest.models`` and
makes it ``active_models["grounding"]``. The default name is ``grounding-<width>-s<seed>``
(``grounding-full-s0`` for ``--full``). Under ``torchrun`` every rank takes its share of the
scene batches (DDP); rank 0 alone writes files and the manifest.

After training, the selection's thresholds are set on the validation split
(:mod:`avgcli.grounding.thresholds`) and the validation TRA is measured with them. A run
whose validation TRA stays under the floor (``--min-val-tra``; by default
:data:`RECIPE_FLOOR` where the recipe's numbers are known: the default schedule on at least
:data:`RECIPE_MIN_SCENES` training scenes) is a collapsed run: it is kept and registered but not
made active, trained again with another seed up to ``--retries`` times, and, if every try
falls short, the step ends with one line and exit code 4.
"""

from __future__ import annotations

import functools
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from avgcli import distributed
from avgcli.errors import QualityError, UsageError, on_disk_full
from avgcli.fsio import atomic_write_text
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
    min_val_tra: float | None = None  # None: RECIPE_FLOOR where it applies, else no floor
    retries: int = 1  # more tries with another seed after a run under the floor
    init_from: str | Path | None = None  # fine-tune from this model (a folder or a model key)
    freeze: str | None = None  # with init_from: none or backbone (default: FINETUNE's)
    steps: int | None = None  # at least this many optimiser steps (overrides --epochs)
    coarse_epochs: int | None = None  # epochs at the coarse size (default: TrainSettings')
    coarse_size: int | None = None  # pixels, a multiple of 32 (default: TrainSettings')


#: The default recipe reaches validation TRA 0.95-0.99 on the tour's and the demo's data sets
#: (docs/results.md); a run under this floor has collapsed.
RECIPE_FLOOR = 0.85
#: The floor applies by default from this many training scenes (the tour records about 1 900).
RECIPE_MIN_SCENES = 500
#: A retry trains with seed + RETRY_SEED_STEP * k.
RETRY_SEED_STEP = 1000


def val_floor(cfg: TrainGroundingConfig, train_scenes: int) -> float:
    """The validation TRA a run must reach: ``--min-val-tra``, else :data:`RECIPE_FLOOR` for
    the default schedule on at least :data:`RECIPE_MIN_SCENES` training scenes, else 0."""
    if cfg.min_val_tra is not None:
        return cfg.min_val_tra
    recipe = (
        cfg.epochs is None
        and not cfg.full
        and cfg.width is None
        and cfg.lr is None
        and cfg.init_from is None
        and cfg.steps is None
    )
    return RECIPE_FLOOR if recipe and train_scenes >= RECIPE_MIN_SCENES else 0.0


def default_name(cfg: TrainGroundingConfig, seed: int) -> str:
    if cfg.init_from is not None:
        return f"grounding-ft-s{seed}"
    if cfg.full:
        return f"grounding-full-s{seed}"
    w = cfg.width if cfg.width is not None else 0.125
    return f"grounding-w{w:g}-s{seed}"


def run_train_grounding(
    cfg: TrainGroundingConfig,
    progress: Progress | None = None,
    note: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train, set the thresholds and evaluate on ``val``, register the model (see the module
    docstring). Returns the ``--json`` object ``{"model_dir", "val_tra", "train_seconds",
    "thresholds", "tries", ...}``; ``note`` hears the warning about a collapsed try."""
    ds = Dataset.open(cfg.dataset)
    check_writable(ds.root)  # before any work: the tracked protocol stays as checked out
    seed = cfg.seed if cfg.seed is not None else ds.manifest.provenance.seed
    if cfg.width is not None and not (0 < cfg.width <= 1):
        raise UsageError(f"--width {cfg.width} must lie in (0, 1]")
    if cfg.epochs is not None and cfg.epochs < 1:
        raise UsageError(f"--epochs {cfg.epochs} must be at least 1")
    if cfg.min_val_tra is not None and not (0 <= cfg.min_val_tra <= 1):
        raise UsageError(f"--min-val-tra {cfg.min_val_tra} must lie in [0, 1]")
    if cfg.retries < 0:
        raise UsageError(f"--retries {cfg.retries} must be at least 0")
    start = start_model(ds, cfg)
    tries: list[dict[str, Any]] = []
    # under torchrun every rank would have to retry in step: one try there
    retries = cfg.retries if int(os.environ.get("WORLD_SIZE", "1")) == 1 else 0
    for k in range(retries + 1):
        s_k = seed + RETRY_SEED_STEP * k
        name = cfg.out or default_name(cfg, s_k)
        if cfg.out and k:
            name = f"{cfg.out}-retry{k}"
        rerun = functools.partial(disk_full_rerun, ds.root / "models" / name, k == 0)
        with on_disk_full(rerun=rerun):  # asked when the disk fills: is there a checkpoint?
            result = _train_once(
                ds, cfg, s_k, name, progress, resume=cfg.resume and k == 0, start=start
            )
        if "val_tra" not in result:  # not the main rank
            return result
        tries.append({"seed": s_k, "model_dir": result["model_dir"], "val_tra": result["val_tra"]})
        result["tries"] = tries
        if result["val_tra"] is None or result["val_tra"] >= result["val_floor"]:
            return result
        why = (
            f"train-grounding: validation TRA {result['val_tra']:.3f} with seed {s_k} is far "
            f"below what this recipe reaches (floor {result['val_floor']:.2f}): a collapsed run, "
            f"kept in {result['model_dir']} but not made active"
        )
        if k < retries:
            if note is not None:
                note(f"warning: {why}; training again with seed {seed + RETRY_SEED_STEP * (k + 1)}")
            continue
        raise QualityError(
            f"{why}; train again with another --seed, or set --min-val-tra to accept it"
        )
    raise AssertionError("unreachable")  # pragma: no cover


def start_model(ds: Dataset, cfg: TrainGroundingConfig) -> Path | None:
    """The folder of ``--init-from`` (a folder, or a grounding model of the data set), checked
    to be a grounding model before anything is trained; None without it.

    Raises:
        UsageError: no such model, a model of the other kind, or flags that need it.
    """
    from avgcli.grounding.finetune import FREEZE, read_start

    if cfg.init_from is None:
        if cfg.freeze is not None:
            raise UsageError("--freeze goes with --init-from (it fine-tunes a trained model)")
        return None
    if cfg.freeze is not None and cfg.freeze not in FREEZE:
        raise UsageError(f"--freeze {cfg.freeze!r}: use one of {', '.join(FREEZE)}")
    if cfg.full or cfg.width is not None:
        raise UsageError("--init-from takes the start model's architecture; drop --full/--width")
    folder = Path(cfg.init_from)
    if not folder.is_dir() and str(cfg.init_from) in ds.manifest.models:
        folder = ds.path(ds.manifest.models[str(cfg.init_from)].path)
    if not folder.is_dir():
        raise UsageError(
            f"--init-from {cfg.init_from}: no such folder and no model of that name in "
            f"{ds.root}; pass a grounding model folder"
        )
    read_start(folder)  # refuses an audio model, a damaged or foreign folder in one line
    return folder.resolve()


def disk_full_rerun(folder: Path, first_try: bool) -> str:
    """What re-running does after the disk filled while training into ``folder``: --resume
    continues from its checkpoint (of the first try only; it refuses where there is none)."""
    from avgcli.grounding.train import CHECKPOINT

    if first_try and (folder / CHECKPOINT).is_file():
        return "run the same command with --resume: it continues from the last finished epoch"
    return "run the same command again (without --resume): it trains from the start"


def _train_once(
    ds: Dataset,
    cfg: TrainGroundingConfig,
    seed: int,
    name: str,
    progress: Progress | None,
    resume: bool,
    start: Path | None = None,
) -> dict[str, Any]:
    """One training run with ``seed`` into ``models/<name>``; registers it, and makes it
    active when its validation TRA reaches the floor."""
    from avgcli.grounding.evaluate import evaluate_split
    from avgcli.grounding.thresholds import calibrate_thresholds
    from avgcli.grounding.train import CONFIG, TrainSettings, train_grounding

    data_hash = table_hash(ds, "scenes", "instructions")
    settings = TrainSettings(seed=seed, full=cfg.full, width=cfg.width, photometric=cfg.photometric)
    if cfg.epochs is not None:
        settings.epochs = cfg.epochs
    if cfg.images_per_step is not None:
        settings.images_per_step = cfg.images_per_step
    if start is not None:  # the few-example schedule (grounding/finetune.py)
        from avgcli.grounding.finetune import FINETUNE

        settings.init_from = str(start)
        settings.lr = FINETUNE["lr"]
        settings.warmup_steps = FINETUNE["warmup_steps"]
        settings.freeze = cfg.freeze or FINETUNE["freeze"]
        settings.steps = FINETUNE["steps"] if cfg.epochs is None else None
        settings.coarse_epochs = 0  # a few steps: all at the size the model is used at
    if cfg.coarse_epochs is not None:
        if not 0 <= cfg.coarse_epochs <= settings.epochs:
            raise UsageError(
                f"--coarse-epochs {cfg.coarse_epochs} must be between 0 and the epochs "
                f"({settings.epochs})"
            )
        settings.coarse_epochs = cfg.coarse_epochs
    if cfg.coarse_size is not None:
        if cfg.coarse_size % 32 or cfg.coarse_size < 64:
            raise UsageError(
                f"--coarse-size {cfg.coarse_size} must be a multiple of 32, at least 64 (the "
                "network's coarsest map has a stride of 32 pixels)"
            )
        settings.coarse_size = cfg.coarse_size
    if cfg.lr is not None:
        settings.lr = cfg.lr
    if cfg.steps is not None:
        settings.steps = cfg.steps
    folder = ds.root / "models" / name
    t0 = time.perf_counter()
    outcome = train_grounding(ds, folder, settings, cfg.device, resume, progress)
    info = distributed.init(cfg.device)
    result: dict[str, Any] = {"model_dir": str(folder), "train_seconds": round(outcome.seconds, 1)}
    if info.is_main:
        net = outcome.net.cpu()
        thr = calibrate_thresholds(ds, net, outcome.vocab, "val")
        if thr["instructions"] == 0:  # a few labelled scenes may leave no validation split
            thr = calibrate_thresholds(ds, net, outcome.vocab, "train") | {"split": "train"}
        net.cfg.min_detection = float(thr["min_detection"])
        net.cfg.target_threshold = float(thr["target_threshold"])
        net.cfg.min_height = thr["min_height"]
        net.cfg.bottle_height = thr["bottle_height"]
        if "network" in thr:
            net.cfg.network_min_detection = float(thr["network"]["min_detection"])
            net.cfg.network_target_threshold = float(thr["network"]["target_threshold"])
        atomic_write_text(folder / CONFIG, json.dumps(net.cfg.to_json(), indent=2) + "\n")
        val = evaluate_split(ds, net, outcome.vocab, "val")
        floor = val_floor(cfg, outcome.scenes)
        result["val_tra"] = val["tra_all"]
        result["val_tra_ci"] = val["tra_all_ci"]  # bootstrap over the validation scenes
        result["val_tra_by_scene"] = val["tra"]
        result["val_map50"] = val["map50"]
        result["val_floor"] = floor
        result["thresholds"] = thr
        result["steps"] = outcome.steps
        result["wall_seconds"] = round(time.perf_counter() - t0, 1)
        has_val = val["tra_all"] is not None and val["tra_all"] == val["tra_all"]
        tra = float(val["tra_all"]) if has_val else 0.0
        if not has_val:
            floor = result["val_floor"] = 0.0  # nothing to judge a collapse on: kept, active
            result["note"] = "no validation scenes: thresholds set on the training split"
            result["val_tra"] = result["val_tra_ci"] = None
        with ds.transaction() as m:  # others may have written meanwhile
            m.models[name] = ModelEntry(
                kind="grounding",
                path=ds.rel(folder),
                created=datetime.now(UTC),
                data_sha256=data_hash,
                metrics=({"val_tra": tra} if has_val else {})
                | ({"val_map50": float(val["map50"])} if val["map50"] is not None else {}),
            )
            if tra >= floor:
                m.active_models["grounding"] = name
    distributed.barrier(info)
    distributed.shutdown(info)
    return result
