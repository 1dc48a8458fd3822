"""Training one sound classifier on given splits: feature units, the fit loop, evaluation.

The library under ``avg train-audio`` (:mod:`avgcli.pipeline.train_audio`), its
cross-validation and ``benchmarks/audio_recipes.py`` all train the same way::

    job = prepare_fit(units, owner, data, recipe, spec, seed, train_clips, val_clips)
    result = fit(job)             # one network
    result = fit_ensemble(job)    # recipe.members networks, joined

A clip's features arrive as *units* (``(n_frames, n_features)`` arrays; one per clip, or one
per window with ``--window``) with ``owner`` mapping each unit to its clip index in
:class:`avgcli.audio.table.AudioData`. A *bottle* is a group (content, take), decided from all
its clips by the recipe's decision (vote or fusion).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from avgcli import distributed as dist_utils
from avgcli.audio.augment import NoiseMix, augment_mfcc, augment_spectrogram, mix_ego_noise
from avgcli.audio.classifier import clip_probabilities, unit_probabilities
from avgcli.audio.decision import decide
from avgcli.audio.frontend import FeatureExtractor, FeatureSpec, Normaliser, n_maps
from avgcli.audio.netconfig import ModelConfig
from avgcli.audio.networks import Ensemble, build_one, config_of, pad_batch
from avgcli.audio.recipes import Recipe
from avgcli.audio.table import AudioData
from avgcli.errors import UsageError
from avgcli.fsio import atomic_path
from avgcli.seeding import stable_seed
from avgcli.weights import load_torch_file

Progress = Callable[[int, int, str], None]

#: At equal validation accuracy, a loss lower by less than this is no gain (patience counts).
MIN_LOSS_GAIN = 0.02
#: The content whose recordings are the arm's ego-noise for ``Recipe.noise_mix``.
NOISE_CONTENT = "empty"


@dataclass
class FitResult:
    model: torch.nn.Module  # a BiGRUClassifier, SpecCNN or Ensemble
    best_epoch: int
    epochs_run: int
    best_val: float
    history: list[dict[str, float]] = field(default_factory=list)


@dataclass
class Units:
    """Feature units of some clips: ``feats[i]`` is ``(n_frames, n_features)`` of clip owner[i]."""

    feats: list[np.ndarray]
    owner: np.ndarray  # (n_units,) index into the clip arrays
    labels: np.ndarray  # (n_units,) class index


def select_units(
    units: list[np.ndarray], owner: np.ndarray, data: AudioData, clips: np.ndarray
) -> Units:
    keep = np.isin(owner, clips)
    idx = np.flatnonzero(keep)
    return Units([units[i] for i in idx], owner[idx], data.objects[owner[idx]])


def training_units(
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
    base = select_units(units, owner, data, clips)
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


@dataclass
class FitJob:
    """Everything one training run needs: the splits' units, the data, the recipe, where to
    checkpoint. Build it with :func:`prepare_fit`; members of an ensemble are copies with
    another ``seed``, ``checkpoint`` and ``label``."""

    train: Units
    val: Units
    val_clips: np.ndarray  # (n_val_clips,) clip indices of the validation split
    data: AudioData
    norm: Normaliser
    recipe: Recipe
    seed: int
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    info: dist_utils.DistInfo = field(default_factory=dist_utils.DistInfo)
    checkpoint: Path | None = None
    resume: bool = False
    progress: Progress | None = None
    label: str = ""
    #: start weights, one state dict per ensemble member (``train-audio --init-from``)
    init: list[dict[str, torch.Tensor]] | None = None
    #: keep the last epoch, not the best validation one (enrolment: the validation split may
    #: hold none of the new contents, so its best epoch can be one that has not learnt it)
    keep_last: bool = False
    #: the peak rate of every parameter outside the output layer (``head``), as a share of
    #: the recipe's (enrolment: a smaller share keeps the features the known contents use)
    body_lr: float = 1.0


def prepare_fit(
    units: list[np.ndarray],
    owner: np.ndarray,
    data: AudioData,
    recipe: Recipe,
    spec: FeatureSpec,
    seed: int,
    train_clips: np.ndarray,
    val_clips: np.ndarray,
    *,
    device: torch.device | None = None,
    info: dist_utils.DistInfo | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    label: str = "",
    norm: Normaliser | None = None,
    init: list[dict[str, torch.Tensor]] | None = None,
) -> FitJob:
    """The :class:`FitJob` of training on ``train_clips`` and validating on ``val_clips``:
    the training units (with the recipe's noisy copies), the validation units, and the
    normalisation fitted on the training units. The keywords are :class:`FitJob`'s optional
    fields (default: CPU, no process group, no checkpoint); ``norm`` and ``init`` (a start
    model's normalisation and weights) replace the fitted normalisation and random weights."""
    train = training_units(units, owner, data, train_clips, recipe, spec, seed)
    val = select_units(units, owner, data, val_clips)
    norm = norm if norm is not None else Normaliser.fit(train.feats)
    return FitJob(
        train, val, val_clips, data, norm, recipe, seed,
        device=device if device is not None else torch.device("cpu"),
        info=info if info is not None else dist_utils.DistInfo(),
        checkpoint=checkpoint, resume=resume, progress=progress, label=label, init=init,
    )  # fmt: skip


def evaluate(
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


def fit(job: FitJob) -> FitResult:
    """Train one network on ``job``'s splits: early stopping, or a one-cycle schedule keeping
    the best epoch of its second half, on the validation bottle accuracy (see
    :mod:`avgcli.pipeline.train_audio`)."""
    train, val, val_clips, data, norm = job.train, job.val, job.val_clips, job.data, job.norm
    recipe, seed, device, info = job.recipe, job.seed, job.device, job.info
    checkpoint, progress, label = job.checkpoint, job.progress, job.label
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
        time_stride=recipe.time_stride,
        freq_pool=recipe.freq_pool,
    )
    torch.manual_seed(stable_seed(seed, "init"))
    model = build_one(cfg)
    if job.init is not None:
        model.load_state_dict(job.init[0])
    model = model.to(device)
    groups: list[dict[str, Any]] = [{"params": list(model.parameters()), "lr": recipe.lr}]
    if job.body_lr != 1.0:  # two groups only then, so a checkpoint of one group resumes
        named = list(model.named_parameters())
        groups = [
            {"params": [p for n, p in named if not n.startswith("head.")],
             "lr": recipe.lr * job.body_lr},
            {"params": [p for n, p in named if n.startswith("head.")], "lr": recipe.lr},
        ]  # fmt: skip
    peaks = [float(g["lr"]) for g in groups]
    opt = torch.optim.AdamW(groups, weight_decay=recipe.weight_decay)
    n = len(train.feats)
    big = recipe.batch_size * info.world_size
    sched = None
    if recipe.schedule == "onecycle":  # warm up, then anneal over exactly the planned steps
        steps = sum(1 for s in range(0, n, big) if min(big, n - s) >= info.world_size)
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=peaks, total_steps=max(1, recipe.epochs * steps)
        )
    start_epoch, best_val, best_loss, best_epoch, bad = 0, -1.0, float("inf"), -1, 0
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    history: list[dict[str, float]] = []
    if job.resume and checkpoint is not None and checkpoint.is_file():
        ck = load_torch_file(checkpoint)  # one-line refusal of a damaged or foreign file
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
    # A one-cycle schedule validates its second half only: in the first the rate climbs to its
    # peak and stays high, and the demo's members kept epochs 38-53 of 60 (docs/audio.md), so
    # those validation passes (7 % of an epoch) bought nothing.
    first_val = recipe.epochs // 2 if sched is not None else 0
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
                seqs = [augment_spectrogram(train_x[i], rng, maps) for i in mine]
            else:
                seqs = [augment_mfcc(train_x[i], rng) for i in mine]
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
        train_loss = dist_utils.all_reduce_mean(total / max(count, 1), info)
        if epoch < first_val:  # the one-cycle's first half: its best epoch is never here
            history.append({"epoch": epoch, "train_loss": train_loss})
            if progress is not None:
                progress(epoch + 1, recipe.epochs, f"{label}epoch {epoch + 1}")
        else:
            acc, clip_acc, vloss = evaluate(
                model, val, norm, data, val_clips, recipe.decision, device
            )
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
            # epochs without a real gain: a better accuracy, or at equal accuracy a loss lower
            # by more than MIN_LOSS_GAIN (a saturated accuracy must not train on forever).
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
    if job.keep_last and history:
        best_epoch, best_val = epoch, float(history[-1]["val_accuracy"])
    else:
        model.load_state_dict(best_state)
    model.eval()
    return FitResult(model, best_epoch, epoch + 1, best_val, history)


def fit_ensemble(job: FitJob) -> FitResult:
    """``recipe.members`` networks from seeds derived from ``seed`` (member 0 uses ``seed``
    itself, so a one-member recipe is exactly :func:`fit`), joined into an :class:`Ensemble`."""
    recipe, seed, checkpoint = job.recipe, job.seed, job.checkpoint
    if recipe.members <= 1:
        return fit(job)
    results = []
    for i in range(recipe.members):
        ck = None if checkpoint is None else checkpoint.with_name(f"checkpoint-{i}.pt")
        member = dataclasses.replace(
            job,
            seed=seed if i == 0 else stable_seed(seed, "member", i),
            checkpoint=ck,
            label=f"{job.label}member {i + 1}/{recipe.members} ",
            init=None if job.init is None else [job.init[i % len(job.init)]],
        )
        results.append(fit(member))
    model = Ensemble([r.model for r in results])
    model.cfg = dataclasses.replace(config_of(results[0].model), members=recipe.members)
    acc, _, _ = evaluate(
        model, job.val, job.norm, job.data, job.val_clips, recipe.decision, job.device
    )
    history = [h | {"member": i} for i, r in enumerate(results) for h in r.history]
    return FitResult(
        model, max(r.best_epoch for r in results), sum(r.epochs_run for r in results), acc, history
    )
