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
* ``--resume``: continue from the folder's ``checkpoint.pt`` (written after every epoch).
  Every epoch reseeds from (seed, epoch), so a resumed run ends where an uninterrupted one
  would have.
* Under ``torchrun`` every rank trains on its share of each batch (DDP: gloo on CPU, nccl on
  CUDA); every rank evaluates the whole validation split, so early stopping agrees; rank 0
  writes.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from avgcli import distributed as dist_utils
from avgcli.audio.augment import NoiseMix, mix_ego_noise
from avgcli.audio.cache import cached_features
from avgcli.audio.classifier import AudioClassifier, clip_probabilities, unit_probabilities
from avgcli.audio.decision import decide
from avgcli.audio.frontend import (
    FeatureExtractor,
    FeatureSpec,
    Normaliser,
    n_maps,
    quiet_warnings,
)
from avgcli.audio.model import Ensemble, ModelConfig, build_one, pad_batch
from avgcli.audio.recipes import Recipe, get_recipe
from avgcli.audio.splits import assign_folds
from avgcli.audio.table import AudioData, load_audio
from avgcli.errors import UsageError
from avgcli.fsio import atomic_path
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import ModelEntry
from avgcli.seeding import stable_seed
from avgcli.weights import load_torch_file

Progress = Callable[[int, int, str], None]
CHECKPOINT = "checkpoint.pt"
MIN_LOSS_GAIN = 0.02
#: The content whose recordings are the arm's ego-noise for ``Recipe.noise_mix``.
NOISE_CONTENT = "empty"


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


@dataclass
class FitResult:
    model: torch.nn.Module  # a BiGRUClassifier, SpecCNN or Ensemble
    best_epoch: int
    epochs_run: int
    best_val: float
    history: list[dict[str, float]] = field(default_factory=list)


# -- data ----------------------------------------------------------------------------------
@dataclass
class Units:
    """Feature units of some clips: ``feats[i]`` is ``(n_frames, n_features)`` of clip owner[i]."""

    feats: list[np.ndarray]
    owner: np.ndarray  # (n_units,) index into the clip arrays
    labels: np.ndarray  # (n_units,) class index


def _select(
    units: list[np.ndarray], owner: np.ndarray, data: AudioData, clips: np.ndarray
) -> Units:
    keep = np.isin(owner, clips)
    idx = np.flatnonzero(keep)
    return Units([units[i] for i in idx], owner[idx], data.objects[owner[idx]])


def _training_units(
    units: list[np.ndarray],
    owner: np.ndarray,
    data: AudioData,
    clips: np.ndarray,
    recipe: Recipe,
    spec: FeatureSpec,
    seed: int,
) -> Units:
    """The units of the training clips, plus ``recipe.noise_mix`` noisy copies of each.

    The noise is the training clips' own ego-noise: the empty-bottle clips among ``clips``
    (:data:`NOISE_CONTENT`), mixed by :func:`avgcli.audio.augment.mix_ego_noise`. A data set
    without that content gets no copies (``len(feats)`` tells).
    """
    base = _select(units, owner, data, clips)
    if recipe.noise_mix <= 0 or NOISE_CONTENT not in data.classes:
        return base
    noise = clips[data.objects[clips] == data.classes.index(NOISE_CONTENT)]
    rng = np.random.default_rng(stable_seed(seed, "noise-mix"))
    waves, source = mix_ego_noise(
        data.waves,
        data.actions,
        clips,
        noise,
        NoiseMix(copies=recipe.noise_mix),
        data.sample_rate,
        rng,
    )
    if not waves:
        return base
    extra, seg_owner = FeatureExtractor(spec).clips(waves)
    extra_owner = source[seg_owner]
    return Units(
        base.feats + extra,
        np.concatenate([base.owner, extra_owner]),
        np.concatenate([base.labels, data.objects[extra_owner]]),
    )


def bottle_accuracy(
    probs: np.ndarray, clips: np.ndarray, data: AudioData, method: str
) -> tuple[float, float]:
    """(bottle accuracy with ``method``, clip accuracy) of clip probabilities ``probs``.

    ``probs`` is ``(len(clips), n_classes)`` for the clip indices ``clips``; a bottle is a
    group (content, take) and is decided from all its clips.
    """
    if len(clips) == 0:
        return 0.0, 0.0
    truth = data.objects[clips]
    clip_acc = float((probs.argmax(1) == truth).mean())
    groups = data.groups[clips]
    right = []
    for g in np.unique(groups):
        rows = groups == g
        right.append(decide(probs[rows], method)[0] == truth[rows][0])
    return float(np.mean(right)), clip_acc


# -- training ------------------------------------------------------------------------------
def _augment(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Feature-space augmentation on normalised MFCC frames ``(n_frames, n_features)``.

    A random contiguous crop (70-100 % of the frames), a random gain (a shift of the
    energy coefficient c0), a little frame noise.
    """
    n = len(x)
    if n > 8:
        keep = int(rng.integers(int(0.7 * n), n + 1))
        start = int(rng.integers(0, n - keep + 1))
        x = x[start : start + keep]
    x = x.copy()
    x[:, 0] += rng.normal(0.0, 0.3)
    x += rng.normal(0.0, 0.05, size=x.shape).astype(np.float32)
    return x


def _augment_spectrogram(x: np.ndarray, rng: np.random.Generator, maps: int) -> np.ndarray:
    """Augmentation of normalised log-mel frames ``(n_frames, maps * n_mels)``.

    A circular time shift of up to 10 frames (150 ms at the paper's hop), one band mask of
    0-7 mel bands on every map (set to the training mean, 0), and a random gain (a shift of
    the whole first map, the dB spectrogram, by N(0, 0.3) standard deviations).
    """
    n_mels = x.shape[1] // maps
    x = np.roll(x, int(rng.integers(-10, 11)), axis=0).copy()
    f0 = int(rng.integers(0, max(1, n_mels - 8)))
    width = int(rng.integers(0, 8))
    for m in range(maps):
        x[:, m * n_mels + f0 : m * n_mels + f0 + width] = 0.0
    x[:, :n_mels] += np.float32(rng.normal(0.0, 0.3))
    return x


def _evaluate(
    model: torch.nn.Module,
    units: Units,
    norm: Normaliser,
    data: AudioData,
    clips: np.ndarray,
    method: str,
    device: torch.device,
) -> tuple[float, float, float]:
    """(bottle accuracy, clip accuracy, unit loss) on some clips."""
    probs_u = unit_probabilities(model, units.feats, norm, device)
    loss = float(
        -np.log(np.clip(probs_u[np.arange(len(units.labels)), units.labels], 1e-12, 1)).mean()
    )
    local = {c: i for i, c in enumerate(clips.tolist())}
    owner_local = np.array([local[o] for o in units.owner.tolist()], dtype=np.int64)
    probs_c = clip_probabilities(probs_u, owner_local, len(clips), method)
    acc, clip_acc = bottle_accuracy(probs_c, clips, data, method)
    return acc, clip_acc, loss


def fit(
    train: Units,
    val: Units,
    val_clips: np.ndarray,
    data: AudioData,
    norm: Normaliser,
    recipe: Recipe,
    seed: int,
    device: torch.device,
    info: dist_utils.DistInfo,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    label: str = "",
) -> FitResult:
    """Train one model with early stopping on the validation bottles. See module docstring."""
    n_features = train.feats[0].shape[1]
    maps = n_maps(recipe.features, recipe.floor)
    cfg = ModelConfig(
        n_features=n_features,
        n_classes=len(data.classes),
        hidden=recipe.hidden,
        layers=recipe.layers,
        dropout=recipe.dropout,
        frontend=recipe.frontend,
        pooling=recipe.pooling,
        arch=recipe.model,
        n_maps=maps,
        channels=recipe.channels,
    )
    torch.manual_seed(stable_seed(seed, "init"))
    model = build_one(cfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=recipe.lr, weight_decay=recipe.weight_decay)
    n = len(train.feats)
    big = recipe.batch_size * info.world_size
    sched = None
    if recipe.schedule == "onecycle":  # warm up, then anneal over exactly the planned steps
        steps = sum(1 for s in range(0, n, big) if min(big, n - s) >= info.world_size)
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=recipe.lr, total_steps=max(1, recipe.epochs * steps)
        )
    start_epoch, best_val, best_loss, best_epoch, bad = 0, -1.0, float("inf"), -1, 0
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    history: list[dict[str, float]] = []
    if resume and checkpoint is not None and checkpoint.is_file():
        ck = load_torch_file(checkpoint)
        # A constant rate may continue for more epochs; a one-cycle schedule is planned for
        # its epochs, so those must match too.
        old = ck.get("recipe", {})
        if sched is None:
            old = {**old, "epochs": recipe.epochs}
        same_recipe = old == recipe.to_json()
        if ck.get("model_config") != cfg.to_json() or not same_recipe:
            raise UsageError(
                f"--resume: {checkpoint} was written by another recipe or data; "
                "drop --resume to start over"
            )
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        if sched is not None:
            sched.load_state_dict(ck["scheduler"])
        best_state = ck["best_state"]
        start_epoch = int(ck["epoch"]) + 1
        best_val, best_loss = float(ck["best_val"]), float(ck["best_loss"])
        best_epoch, bad = int(ck["best_epoch"]), int(ck["bad"])
        history = json.loads(ck["history"])
    net: torch.nn.Module = model
    if info.enabled:
        from torch.nn.parallel import DistributedDataParallel as DDP

        net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None)
    train_x = [norm(u) for u in train.feats]
    epoch = start_epoch - 1
    for epoch in range(start_epoch, recipe.epochs):
        if bad >= recipe.patience:
            break
        torch.manual_seed(stable_seed(seed, "epoch", epoch))
        rng = np.random.default_rng(stable_seed(seed, "batches", epoch))
        perm = rng.permutation(n)
        net.train()
        total, count = 0.0, 0
        for s in range(0, n, big):
            batch = perm[s : s + big]
            if len(batch) < info.world_size:
                continue
            mine = batch[info.rank :: info.world_size]
            if not recipe.augment:
                seqs = [train_x[i] for i in mine]
            elif recipe.features == "logmel":  # the augmentation acts on the features
                seqs = [_augment_spectrogram(train_x[i], rng, maps) for i in mine]
            else:
                seqs = [_augment(train_x[i], rng) for i in mine]
            x, lengths = pad_batch(seqs)
            y = torch.as_tensor(train.labels[mine], dtype=torch.int64, device=device)
            logits = net(x.to(device), lengths)
            loss = F.cross_entropy(logits, y, label_smoothing=recipe.label_smoothing)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            if sched is not None:
                sched.step()
            total += loss.item() * len(mine)
            count += len(mine)
        acc, clip_acc, vloss = _evaluate(model, val, norm, data, val_clips, recipe.decision, device)
        train_loss = dist_utils.all_reduce_mean(total / max(count, 1), info)
        history.append(
            {
                "epoch": epoch,
                "train_loss": train_loss,
                "val_accuracy": acc,
                "val_clip_accuracy": clip_acc,
                "val_loss": vloss,
            }
        )
        # Keep the best validation bottle accuracy (ties: the lower loss). Patience counts
        # epochs without a real gain: a better accuracy, or at equal accuracy a loss lower by
        # more than MIN_LOSS_GAIN (a saturated accuracy must not train on forever).
        improved = acc > best_val or (acc == best_val and vloss < best_loss - MIN_LOSS_GAIN)
        if acc > best_val or (acc == best_val and vloss < best_loss):
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            best_val, best_loss, best_epoch = acc, vloss, epoch
        bad = 0 if improved else bad + 1
        if progress is not None:
            progress(epoch + 1, recipe.epochs, f"{label}epoch {epoch + 1} val {acc:.3f}")
        if checkpoint is not None and info.is_main:
            with atomic_path(checkpoint) as tmp:
                torch.save(
                    {
                        "model": model.state_dict(),
                        "optimizer": opt.state_dict(),
                        "scheduler": sched.state_dict() if sched is not None else {},
                        "best_state": best_state,
                        "epoch": epoch,
                        "best_val": best_val,
                        "best_loss": best_loss,
                        "best_epoch": best_epoch,
                        "bad": bad,
                        "history": json.dumps(history),
                        "model_config": cfg.to_json(),
                        "recipe": recipe.to_json(),
                    },
                    tmp,
                )
        dist_utils.barrier(info)
    model.load_state_dict(best_state)
    model.eval()
    return FitResult(model, best_epoch, epoch + 1, best_val, history)


def fit_ensemble(
    train: Units,
    val: Units,
    val_clips: np.ndarray,
    data: AudioData,
    norm: Normaliser,
    recipe: Recipe,
    seed: int,
    device: torch.device,
    info: dist_utils.DistInfo,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    label: str = "",
) -> FitResult:
    """``recipe.members`` networks from seeds derived from ``seed`` (member 0 uses ``seed``
    itself, so a one-member recipe is exactly :func:`fit`), joined into an :class:`Ensemble`."""
    if recipe.members <= 1:
        return fit(
            train,
            val,
            val_clips,
            data,
            norm,
            recipe,
            seed,
            device,
            info,
            checkpoint,
            resume,
            progress,
            label,
        )
    results = []
    for i in range(recipe.members):
        ck = None if checkpoint is None else checkpoint.with_name(f"checkpoint-{i}.pt")
        results.append(
            fit(
                train,
                val,
                val_clips,
                data,
                norm,
                recipe,
                seed if i == 0 else stable_seed(seed, "member", i),
                device,
                info,
                ck,
                resume,
                progress,
                f"{label}member {i + 1}/{recipe.members} ",
            )
        )
    model = Ensemble([r.model for r in results])
    model.cfg = dataclasses.replace(results[0].model.cfg, members=recipe.members)
    acc, _, _ = _evaluate(model, val, norm, data, val_clips, recipe.decision, device)
    history = [h | {"member": i} for i, r in enumerate(results) for h in r.history]
    return FitResult(
        model, max(r.best_epoch for r in results), sum(r.epochs_run for r in results), acc, history
    )


# -- the command ---------------------------------------------------------------------------
def _spec(ds: Dataset, recipe: Recipe, window: float | None) -> FeatureSpec:
    a = ds.manifest.audio
    mfcc = a.mfcc
    if recipe.n_mfcc is not None or recipe.n_mels is not None:
        mfcc = mfcc.model_copy(
            update={"n_mfcc": recipe.n_mfcc or mfcc.n_mfcc, "n_mels": recipe.n_mels or mfcc.n_mels}
        )
    gate = a.noise_gate if recipe.gate else a.noise_gate.model_copy(update={"enabled": False})
    return FeatureSpec(
        sample_rate=a.sample_rate,
        mfcc=mfcc,
        gate=gate,
        deltas=recipe.deltas,
        window_s=window,
        kind=recipe.features,
        floor=recipe.floor,
    )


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


def run_train_audio(cfg: TrainAudioConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Train (and cross-validate) an audio model; returns the ``--json`` object."""
    t0 = time.perf_counter()
    quiet_warnings()
    recipe = get_recipe(cfg.recipe, cfg.epochs, cfg.members)
    if cfg.epochs is not None and cfg.epochs < 1:
        raise UsageError(f"--epochs {cfg.epochs} must be at least 1")
    if cfg.folds is not None and cfg.folds < 2:
        raise UsageError(f"--folds {cfg.folds} must be at least 2")
    if cfg.window is not None and cfg.window <= 0:
        raise UsageError(f"--window {cfg.window} must be a positive number of seconds")
    ds = Dataset.open(cfg.dataset)
    seed = cfg.seed if cfg.seed is not None else ds.manifest.provenance.seed
    info = dist_utils.init(cfg.device)
    try:
        device = dist_utils.device_for(cfg.device, info)
        data = load_audio(ds)
        spec = _spec(ds, recipe, cfg.window)
        units, owner, _ = cached_features(
            ds.root if cfg.cache else None, data.data_hash, spec, data.waves
        )
        name = cfg.out or f"audio-{recipe.name}-{seed}"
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
        train_u = _training_units(units, owner, data, idx["train"], recipe, spec, seed)
        val_u = _select(units, owner, data, val_clips)
        norm = Normaliser.fit(train_u.feats)
        res = fit_ensemble(
            train_u,
            val_u,
            val_clips,
            data,
            norm,
            recipe,
            seed,
            device,
            info,
            checkpoint=folder / CHECKPOINT if info.is_main else None,
            resume=cfg.resume,
            progress=progress,
        )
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
                info={
                    "recipe": recipe.to_json(),
                    "seed": seed,
                    "data_sha256": data.data_hash,
                    "dataset": ds.manifest.name,
                    "created": datetime.now(UTC).isoformat(),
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
                if cfg.activate:
                    m.active_models["audio"] = name
                    m.audio.decision = recipe.decision
        result = {
            "model_dir": str(folder),
            "val_accuracy": round(res.best_val, 4),
            "train_seconds": round(train_seconds, 2),
        }
        if "cv_accuracy" in metrics:
            result["cv_accuracy"] = round(metrics["cv_accuracy"], 4)
        return result
    finally:
        dist_utils.shutdown(info)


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
        tr = _training_units(units, owner, data, train, recipe, spec, stable_seed(seed, "fold", f))
        va, te = (_select(units, owner, data, c) for c in (val, test))
        norm = Normaliser.fit(tr.feats)
        ck = folder / "folds" / f"{f}" / CHECKPOINT if info.is_main else None
        if ck is not None:
            ck.parent.mkdir(parents=True, exist_ok=True)
        res = fit_ensemble(
            tr,
            va,
            val,
            data,
            norm,
            recipe,
            stable_seed(seed, "fold", f),
            device,
            info,
            checkpoint=ck,
            resume=cfg.resume,
            progress=progress,
            label=f"fold {f + 1}/{k} ",
        )
        acc, _, _ = _evaluate(res.model, te, norm, data, test, recipe.decision, device)
        bottles = len(np.unique(data.groups[test]))
        right += round(acc * bottles)
        n_bottles += bottles
        per_fold.append(acc)
    return {"cv_accuracy": right / max(n_bottles, 1), "cv_folds": per_fold, "folds": k}
