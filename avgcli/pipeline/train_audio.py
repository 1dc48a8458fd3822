"""``avg train-audio``: train the sound classifier on the audio table.

Flow: decode ``tables/audio.parquet`` -> features (cached by table hash + feature settings)
(+ for ``best-gru`` noisy copies of the training clips, :mod:`avgcli.audio.augment`)
-> normalisation from the training split -> the recipe's network (:class:`BiGRUClassifier`,
or :class:`avgcli.audio.cnn.SpecCNN` for ``best``) trained with Adam(W) on the training
split, at a constant rate with early stopping, or over a one-cycle schedule keeping the best
epoch, on the validation split's bottle accuracy -> model folder
``models/audio-<recipe>-<seed>`` registered in ``manifest.models`` and made active.

* ``--folds K``: K-fold cross-validation grouped by take (fold k tests, fold k+1 validates,
  the rest train); reports ``cv_accuracy`` (bottle decisions pooled over the folds), then
  trains the saved model on the table's own splits.
* ``--window S``: cut recordings into S-second windows for training; at test a recording is
  decided by its windows (vote or fusion, as the recipe decides bottles).
* The training loop itself is :mod:`avgcli.audio.training` (``prepare_fit``, ``fit_ensemble``).
* ``--resume``: continue from the folder's ``checkpoint.pt`` (written after every epoch).
  Every epoch reseeds from (seed, epoch), so a resumed run ends where an uninterrupted one
  would have.
* Under ``torchrun`` every rank trains on its share of each batch (DDP: gloo on CPU, nccl on
  CUDA); every rank evaluates the whole validation split, so early stopping agrees; rank 0
  writes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avgcli import distributed as dist_utils
from avgcli.audio.cache import cached_features
from avgcli.audio.classifier import AudioClassifier
from avgcli.audio.frontend import (
    FeatureSpec,
    quiet_warnings,
)
from avgcli.audio.recipes import Recipe, get_recipe
from avgcli.audio.splits import assign_folds
from avgcli.audio.table import AudioData, load_audio
from avgcli.audio.training import (
    NOISE_CONTENT,
    FitJob,
    evaluate,
    fit_ensemble,
    prepare_fit,
    select_units,
)
from avgcli.audio.unknown import DEFAULT_RATE, Bank, UnknownRule, bottle_means, fit_rule
from avgcli.errors import UsageError, on_disk_full
from avgcli.manifest.io import Dataset, check_writable
from avgcli.manifest.schema import ModelEntry
from avgcli.seeding import stable_seed

Progress = Callable[[int, int, str], None]
CHECKPOINT = "checkpoint.pt"


@dataclass
class TrainAudioConfig:
    dataset: Path = Path("datasets/paper")
    recipe: str = "best"
    epochs: int | None = None
    device: str = "cpu"
    seed: int | None = None
    folds: int | None = None
    window: float | None = None
    resume: bool = False
    out: str | None = None  # model folder name under models/
    members: int | None = None  # ensemble size (default: the recipe's)
    cache: bool = True
    activate: bool = True
    hold_out: str | None = None  # train without this contents (the unknown-sound measurement)
    unknown_rate: float = DEFAULT_RATE  # share of known val bottles the unknown rule refuses
    init_from: str | Path | None = None  # start from this audio model (audio/enrol.py)


# -- training ------------------------------------------------------------------------------
# -- the command ---------------------------------------------------------------------------
def feature_spec(ds: Dataset, recipe: Recipe, window: float | None) -> FeatureSpec:
    a = ds.manifest.audio
    mfcc = a.mfcc
    if recipe.n_mfcc is not None or recipe.n_mels is not None:
        mfcc = mfcc.model_copy(
            update={"n_mfcc": recipe.n_mfcc or mfcc.n_mfcc, "n_mels": recipe.n_mels or mfcc.n_mels}
        )
    gate = a.noise_gate if recipe.gate else a.noise_gate.model_copy(update={"enabled": False})
    try:
        return FeatureSpec(
            sample_rate=a.sample_rate,
            mfcc=mfcc,
            gate=gate,
            deltas=recipe.deltas,
            window_s=window,
            kind=recipe.features,
            floor=recipe.floor,
        )
    except ValueError as e:
        raise UsageError(f"recipe {recipe.name!r}: {e}") from None


def _card(name: str, recipe: Recipe, data: AudioData, metrics: dict[str, Any], ds: Dataset) -> str:
    lines = [
        f"# Audio model `{name}`",
        "",
        f"- Recipe: `{recipe.name}` ({'the paper method' if recipe.name == 'paper' else 'ours'}); "
        f"decision: {recipe.decision}.",
        f"- Trained on data set `{ds.manifest.name}`, audio table sha256 `{data.data_hash}` "
        f"({len(data)} clips, {len(data.classes)} classes).",
        f"- Classes: {', '.join(data.classes)}.",
        f"- Validation bottle accuracy: {metrics['val_accuracy']:.3f}"
        + (f"; cross-validated: {metrics['cv_accuracy']:.3f}" if "cv_accuracy" in metrics else "")
        + ".",
        "- Weights: `weights.pt` (a state_dict; load with `torch.load(..., weights_only=True)`).",
        "- Load: `AudioClassifier.load(folder)` in `avgcli.audio.classifier`.",
    ]
    if recipe.noise_mix > 0:
        lines.append(
            f"- Ego-noise augmentation: {metrics.get('noise_mix_units', 0)} noisy training units "
            f"({recipe.noise_mix} per clip asked; noise from the `{NOISE_CONTENT}` clips)."
        )
    lines.append("")
    return "\n".join(lines)


@on_disk_full(  # --resume without a checkpoint trains from the start
    rerun="run the same command with --resume: it continues from the last epoch's "
    "checkpoint (from the start where none was saved yet)"
)
def run_train_audio(cfg: TrainAudioConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Train (and cross-validate) an audio model; returns the ``--json`` object."""
    t0 = time.perf_counter()
    quiet_warnings()
    start = None
    if cfg.init_from is not None:
        from avgcli.audio.enrol import load_start, start_recipe

        start = load_start(Path(cfg.init_from))
        recipe = start_recipe(start, cfg.epochs)
    else:
        recipe = get_recipe(cfg.recipe, cfg.epochs, cfg.members)
    if not 0.0 <= cfg.unknown_rate < 0.5:
        raise UsageError(f"--unknown-rate {cfg.unknown_rate} must be in [0, 0.5)")
    if cfg.epochs is not None and cfg.epochs < 1:
        raise UsageError(f"--epochs {cfg.epochs} must be at least 1")
    if cfg.folds is not None and cfg.folds < 2:
        raise UsageError(f"--folds {cfg.folds} must be at least 2")
    if cfg.window is not None and cfg.window <= 0:
        raise UsageError(f"--window {cfg.window} must be a positive number of seconds")
    ds = Dataset.open(cfg.dataset)
    check_writable(ds.root)  # before any work: the tracked protocol stays as checked out
    seed = cfg.seed if cfg.seed is not None else ds.manifest.provenance.seed
    info = dist_utils.init(cfg.device)
    try:
        device = dist_utils.device_for(cfg.device, info)
        data = load_audio(ds)
        spec = feature_spec(ds, recipe, cfg.window)
        units, owner, _ = cached_features(
            ds.root if cfg.cache else None, data.data_hash, spec, data.waves
        )
        if cfg.hold_out is not None:
            data, units, owner = hold_out(data, units, owner, cfg.hold_out)
        name = cfg.out or f"audio-{recipe.name}-{seed}" + (
            f"-without-{cfg.hold_out}" if cfg.hold_out else ""
        ) + ("-enrolled" if start is not None else "")
        init = None
        if start is not None:
            from avgcli.audio.enrol import check_start, start_weights

            check_start(start, spec, data.classes, Path(str(cfg.init_from)))
            init = start_weights(start, data.classes)
        folder = ds.root / "models" / name
        metrics: dict[str, Any] = {}
        if cfg.folds:
            metrics.update(
                _cross_validate(
                    data, units, owner, recipe, spec, seed, cfg, device, info, folder, progress
                )
            )
        splits = data.splits
        idx = {s: np.flatnonzero(splits == s) for s in ("train", "val", "test")}
        if len(idx["train"]) == 0:
            raise UsageError("the audio table has no training clips; rebuild it with more takes")
        val_clips = idx["val"] if len(idx["val"]) else idx["train"]
        job = prepare_fit(
            units,
            owner,
            data,
            recipe,
            spec,
            seed,
            idx["train"],
            val_clips,
            device=device,
            info=info,
            checkpoint=folder / CHECKPOINT if info.is_main else None,
            resume=cfg.resume,
            progress=progress,
            norm=start.norm if start is not None else None,
            init=init,
        )
        if start is not None:  # the few takes of a new contents weigh in like the others'
            from avgcli.audio.enrol import enrolment_job

            enrolment_job(job, [i for i, c in enumerate(data.classes) if c not in start.classes])
        train_u = job.train
        norm = job.norm
        res = fit_ensemble(job)
        rule, bank = unknown_rule(res.model, job, cfg.unknown_rate, device)
        train_seconds = time.perf_counter() - t0
        metrics.update(
            {
                "val_accuracy": res.best_val,
                "best_epoch": res.best_epoch,
                "epochs_run": res.epochs_run,
                "train_seconds": round(train_seconds, 3),
                "noise_mix_units": len(train_u.feats) - int(np.isin(owner, idx["train"]).sum()),
                "history": res.history,
            }
        )
        if info.is_main:
            clf = AudioClassifier(
                res.model.cpu(),
                spec,
                norm,
                data.classes,
                recipe.decision,
                bank=bank,
                info={
                    "recipe": recipe.to_json(),
                    "seed": seed,
                    "data_sha256": data.data_hash,
                    "dataset": ds.manifest.name,
                    "created": datetime.now(UTC).isoformat(),
                    "unknown": rule.to_json(),
                    **({"held_out": cfg.hold_out} if cfg.hold_out else {}),
                    **({"init_from": str(cfg.init_from)} if start is not None else {}),
                },
            )
            clf.save(folder, metrics, _card(name, recipe, data, metrics, ds))
            with ds.transaction() as m:  # another step may have saved meanwhile
                m.models[name] = ModelEntry(
                    kind="audio",
                    path=ds.rel(folder),
                    created=datetime.now(UTC),
                    data_sha256=data.data_hash,
                    metrics={k: float(v) for k, v in metrics.items() if isinstance(v, int | float)},
                )
                if cfg.activate and cfg.hold_out is None:  # it does not know every contents
                    m.active_models["audio"] = name
                    m.audio.decision = recipe.decision
        from avgcli.stats import wilson  # 95 % intervals over the bottles

        n_val = len(np.unique(data.groups[val_clips]))
        result = {
            "model_dir": str(folder),
            "val_accuracy": round(res.best_val, 4),
            "val_accuracy_ci": wilson(min(res.best_val * n_val, n_val), n_val),
            "train_seconds": round(train_seconds, 2),
            "unknown": rule.to_json(),
        }
        if cfg.hold_out:
            result["held_out"] = cfg.hold_out
        if "cv_accuracy" in metrics:
            n_all = len(np.unique(data.groups))
            result["cv_accuracy"] = round(metrics["cv_accuracy"], 4)
            result["cv_accuracy_ci"] = wilson(min(metrics["cv_accuracy"] * n_all, n_all), n_all)
        return result
    finally:
        dist_utils.shutdown(info)


def hold_out(
    data: AudioData, units: list[np.ndarray], owner: np.ndarray, name: str
) -> tuple[AudioData, list[np.ndarray], np.ndarray]:
    """The table and its feature units without the contents ``name`` (clips renumbered)."""
    if len(data.classes) < 3:
        raise UsageError(f"--hold-out {name}: at least two other contents must stay to train on")
    kept, keep = data.without(name)
    local = np.full(len(data), -1, dtype=np.int64)
    local[keep] = np.arange(len(keep))
    sel = np.flatnonzero(local[owner] >= 0)
    return kept, [units[i] for i in sel], local[owner[sel]]


def unknown_rule(
    model: torch.nn.Module, job: FitJob, rate: float, device: torch.device
) -> tuple[UnknownRule, Bank]:
    """The unknown-sound rule (:mod:`avgcli.audio.unknown`): the bank of the training units'
    features, and the threshold fitted on the validation bottles (all of known contents)."""
    from avgcli.audio.classifier import per_clip_mean, unit_embeddings

    data = job.data
    bank = Bank(
        unit_embeddings(model, job.train.feats, job.norm, device),
        data.actions[job.train.owner],
    )
    near = bank.similarity(
        unit_embeddings(model, job.val.feats, job.norm, device), data.actions[job.val.owner]
    )
    local = {c: i for i, c in enumerate(job.val_clips.tolist())}
    owner_local = np.array([local[o] for o in job.val.owner.tolist()], dtype=np.int64)
    clip_scores = per_clip_mean(near, owner_local, len(job.val_clips))
    scores = bottle_means(clip_scores, data.groups[job.val_clips])
    return fit_rule(list(scores.values()), rate, tuple(data.action_names)), bank


def _cross_validate(
    data: AudioData,
    units: list[np.ndarray],
    owner: np.ndarray,
    recipe: Recipe,
    spec: FeatureSpec,
    seed: int,
    cfg: TrainAudioConfig,
    device: torch.device,
    info: dist_utils.DistInfo,
    folder: Path,
    progress: Progress | None,
) -> dict[str, Any]:
    k = int(cfg.folds or 0)
    strata = [int(o) for o in data.objects]
    n_groups_per_class = min(
        len(np.unique(data.groups[data.objects == c])) for c in np.unique(data.objects)
    )
    if n_groups_per_class < 3:
        raise UsageError(
            f"--folds {k}: every content needs at least 3 takes (one to test, one to validate, "
            f"one to train); the smallest has {n_groups_per_class}"
        )
    folds = assign_folds(data.groups.tolist(), strata, k, seed=seed)
    right, per_fold = 0, []
    n_bottles = 0
    for f in range(k):
        test = np.flatnonzero(folds == f)
        val = np.flatnonzero(folds == (f + 1) % k)
        train = np.flatnonzero((folds != f) & (folds != (f + 1) % k))
        ck = folder / "folds" / f"{f}" / CHECKPOINT if info.is_main else None
        if ck is not None:
            ck.parent.mkdir(parents=True, exist_ok=True)
        job = prepare_fit(
            units,
            owner,
            data,
            recipe,
            spec,
            stable_seed(seed, "fold", f),
            train,
            val,
            device=device,
            info=info,
            checkpoint=ck,
            resume=cfg.resume,
            progress=progress,
            label=f"fold {f + 1}/{k} ",
        )
        res = fit_ensemble(job)
        te = select_units(units, owner, data, test)
        acc, _, _ = evaluate(res.model, te, job.norm, data, test, recipe.decision, device)
        bottles = len(np.unique(data.groups[test]))
        right += round(acc * bottles)
        n_bottles += bottles
        per_fold.append(acc)
    return {"cv_accuracy": right / max(n_bottles, 1), "cv_folds": per_fold, "folds": k}
