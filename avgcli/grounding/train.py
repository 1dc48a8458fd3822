"""Training of the grounding network: AdamW with a cosine schedule, checkpoints, resume, DDP.

One step takes ``images_per_step`` training scenes and ``expressions_per_image`` of each
scene's instructions. Loss = YOLO candidate loss on the images + BCE on the target score of
every true object + BCE on the destination score; the region attention is trained on the true
boxes (jittered by a few pixels), and at test time runs on the head's NMS candidates. With
``photometric`` (the default) every image's light, colour, blur and noise are redrawn at each
step and a few small patches erased (:mod:`avgcli.grounding.augment`).

Landmark attention: for a relational instruction ("the bottle left of the box") the first
attention head of every candidate is also taught where the landmark is,
``L_lm = -log sum_{p in box(landmark)} beta_{n,0,p}`` (weight ``landmark_weight``). The type-6
misses were bottles chosen relative to the wrong object when the box was half hidden under a
bottle; the offsets in u_loc can only tell "left of" if the head looks at the right object.

A trained model's folder (file names, ``save_model``, ``load_model``) is
:mod:`avgcli.grounding.model_files`; its names are importable from here too.
"""

from __future__ import annotations

import json
import math
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from avgcli import distributed
from avgcli.errors import UsageError
from avgcli.fsio import atomic_path
from avgcli.grounding.attention import offsets
from avgcli.grounding.augment import Photometric, photometric
from avgcli.grounding.boxes import kmeans_anchors
from avgcli.grounding.data import (
    InstructionSet,
    SceneSet,
    encode_texts,
    load_instructions,
    load_scenes,
    scene_classes,
    to_float,
)
from avgcli.grounding.model import FULL, SMALL, GroundingConfig, GroundingNet
from avgcli.grounding.model_files import CHECKPOINT, save_model
from avgcli.grounding.model_files import CONFIG as CONFIG
from avgcli.grounding.model_files import load_model as load_model
from avgcli.grounding.vocab import Vocab
from avgcli.manifest.io import Dataset
from avgcli.weights import check_state_dict, load_torch_file

Progress = Callable[[int, int, str], None]


@dataclass
class TrainSettings:
    """Hyper-parameters (stored in ``train.json``)."""

    epochs: int = 6
    images_per_step: int = 16
    expressions_per_image: int = 4
    lr: float = 2e-3
    weight_decay: float = 0.01
    warmup_steps: int = 30
    seed: int = 0
    full: bool = False
    width: float | None = None
    n_anchors: int = 3
    grounding_weight: float = 1.0
    jitter_px: float = 2.0
    decoy_rate: float = 0.5
    landmark_weight: float = 0.5
    photometric: bool = True  # redraw light, blur, noise and erased patches every step
    #: the first ``coarse_epochs`` epochs see every picture scaled to ``coarse_size`` pixels
    #: (multi-scale training as in YOLOv3): a step on fewer pixels is cheaper, and the later
    #: epochs at the full size fit the network to the size it is used at. None: the first half
    #: of the epochs (3 of 6), and :func:`coarse_side` of the pictures (192 for 256)
    coarse_epochs: int | None = None
    coarse_size: int | None = None
    init_from: str | None = None  # start from this trained model's weights (finetune.py)
    steps: int | None = None  # at least this many optimiser steps (sets the epochs)
    freeze: str = "none"  # none, or backbone: its weights stay as they start
    extra: dict[str, Any] = field(default_factory=dict)


class TrainStep(nn.Module):
    """The whole training loss in one ``forward`` so that DDP sees every parameter."""

    def __init__(self, net: GroundingNet, settings: TrainSettings) -> None:
        super().__init__()
        self.net = net
        self.settings = settings

    def forward(
        self,
        images: torch.Tensor,
        boxes: torch.Tensor,
        classes: torch.Tensor,
        mask: torch.Tensor,
        tokens: torch.Tensor,
        lengths: torch.Tensor,
        img_index: torch.Tensor,
        target: torch.Tensor,
        dest: torch.Tensor,
        landmark: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        size = (int(images.shape[-1]), int(images.shape[-2]))  # (W, H) of this step's pictures
        vis = self.net.visual(images)
        l_det = self.net.head.loss(vis.raw, boxes, classes, mask)
        jitter = torch.randn_like(boxes) * self.settings.jitter_px * size[0] / self.net.size[0]
        # Decoys: some other objects are presented as bottles or bowls (what a confused
        # candidate head would produce), so the scores learn to look at the pixels too;
        # their targets stay 0.
        other = mask & (classes > 1)
        flip = other & (torch.rand_like(boxes[..., 0]) < self.settings.decoy_rate)
        decoy = torch.where(flip, torch.randint_like(classes, 0, 2), classes)
        f_t = self.net.text(tokens, lengths)
        s, beta = self.net.ground(vis, f_t, img_index, boxes + jitter, decoy, size)
        valid = mask[img_index].float()  # (E, N)
        l_tgt = (
            F.binary_cross_entropy_with_logits(s[..., 0], target.float(), reduction="none") * valid
        ).sum() / valid.sum().clamp(min=1)
        dest_t = torch.zeros_like(target, dtype=torch.float)
        has = dest >= 0
        dest_t[has.nonzero(as_tuple=True)[0], dest[has]] = 1.0
        l_dst = (
            F.binary_cross_entropy_with_logits(s[..., 1], dest_t, reduction="none") * valid
        ).sum() / valid.sum().clamp(min=1)
        l_lm = landmark_attention_loss(beta, boxes, img_index, landmark, valid, size)
        loss = l_det / 10.0 + self.settings.grounding_weight * 4.0 * (l_tgt + l_dst)
        loss = loss + self.settings.landmark_weight * l_lm
        parts = {
            "det": float(l_det.detach()),
            "target": float(l_tgt.detach()),
            "dest": float(l_dst.detach()),
            "landmark": float(l_lm.detach()),
        }
        return loss, parts


def landmark_attention_loss(
    beta: torch.Tensor,
    boxes: torch.Tensor,
    img_index: torch.Tensor,
    landmark: torch.Tensor,
    valid: torch.Tensor,
    size: tuple[int, int],
) -> torch.Tensor:
    """L_lm = -log (attention mass of head 0 inside the landmark's box), averaged over the
    real candidates of the relational expressions.

    Args:
        beta: (E, N, heads, h*w) region attention over the stride-16 positions.
        boxes: (B, N, 4) true boxes, pixels; img_index: (E,) image of each expression.
        landmark: (E,) index of the landmark object, -1 for none.
        valid: (E, N) 1 for real objects.
        size: image (W, H), pixels.
    """
    rel = landmark >= 0
    if not bool(rel.any()):
        return beta.sum() * 0.0
    P = beta.shape[-1]
    W, H = size
    h = w = round(P**0.5)  # square input: a (h, w) grid of stride-16 positions
    lm = boxes[img_index[rel], landmark[rel]]  # (R, 4)
    inside = offsets(lm[:, None], h, w, size)[:, 0, :, 3].bool()  # (R, P), o_{n,p}'s flag
    # a landmark smaller than a cell still owns the cell of its centre
    cx, cy = (lm[:, 0] + lm[:, 2]) / 2, (lm[:, 1] + lm[:, 3]) / 2
    own = (cy / (H / h)).long().clamp(0, h - 1) * w + (cx / (W / w)).long().clamp(0, w - 1)
    inside[torch.arange(len(lm)), own] = True
    mass = (beta[rel, :, 0, :] * inside[:, None, :].float()).sum(-1)  # (R, N)
    v = valid[rel]
    return -(torch.log(mass.clamp(min=1e-6)) * v).sum() / v.sum().clamp(min=1)


def coarse_side(side: int) -> int:
    """The coarse epochs' picture side for pictures of ``side`` pixels: three quarters of it,
    rounded down to a multiple of 32 (the coarsest map's stride), at least 64 and at most
    ``side`` (256 -> 192, 128 -> 96)."""
    return min(side, max(64, int(side * 0.75) // 32 * 32))


def rescale(
    images: torch.Tensor, boxes: torch.Tensor, size: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pictures ``(B, 3, H, W)`` scaled to ``(size, size)`` (bilinear, anti-aliased) and their
    boxes ``(B, N, 4)`` in pixels scaled with them (H = W: the network's pictures are square)."""
    if images.shape[-1] == size and images.shape[-2] == size:
        return images, boxes
    f = size / images.shape[-1]
    small = F.interpolate(images, size=(size, size), mode="bilinear", antialias=True,
                          align_corners=False)  # fmt: skip
    return small.clamp(0.0, 1.0), boxes * f


def cosine_lr(step: int, total: int, warmup: int) -> float:
    """Learning-rate factor: linear warm-up, then cosine to 0."""
    if step < warmup:
        return (step + 1) / warmup
    p = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, p)))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def build_config(
    ds: Dataset, scenes: SceneSet, vocab: Vocab, classes: list[str], s: TrainSettings
) -> GroundingConfig:
    arch = (FULL if s.full else SMALL).copy()
    if s.width is not None:
        arch["width"] = s.width
    wh = (scenes.boxes[..., 2:] - scenes.boxes[..., :2])[scenes.mask].numpy()
    anchors = kmeans_anchors(wh, s.n_anchors, seed=s.seed)
    return GroundingConfig(
        vocab_size=len(vocab),
        classes=classes,
        anchors=[[round(float(a), 2) for a in row] for row in anchors],
        image_size=int(scenes.images.shape[-1]),
        width=float(arch["width"]),
        blocks=list(arch["blocks"]),
        neck_depth=int(arch["neck_depth"]),
    )


@dataclass
class TrainOutcome:
    net: GroundingNet
    vocab: Vocab
    seconds: float
    steps: int
    history: list[dict[str, float]]
    scenes: int = 0  # training scenes


def _batches(
    scenes: SceneSet, instr: InstructionSet, s: TrainSettings, rng: np.random.Generator
) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    """One epoch: shuffled groups of scenes, each with sampled instruction indices."""
    by_scene: dict[int, list[int]] = {}
    for i, sc in enumerate(instr.scene.tolist()):
        by_scene.setdefault(sc, []).append(i)
    order = rng.permutation(sorted(by_scene))
    out = []
    for k in range(0, len(order) - s.images_per_step + 1, s.images_per_step):
        group = order[k : k + s.images_per_step]
        picks = [
            rng.choice(
                by_scene[g],
                s.expressions_per_image,
                replace=len(by_scene[g]) < s.expressions_per_image,
            )
            for g in group
        ]
        out.append((group, picks))
    return out


def train_grounding(
    ds: Dataset,
    out_dir: Path,
    settings: TrainSettings,
    device: str = "cpu",
    resume: bool = False,
    progress: Progress | None = None,
) -> TrainOutcome:
    """Train on the ``train`` split; rank 0 writes ``out_dir``. See the module docstring."""
    info = distributed.init(device)
    dev = distributed.device_for(device, info)
    seed_everything(settings.seed + info.rank)
    classes = scene_classes(ds)
    scenes = load_scenes(ds, ("train",), classes)
    if len(scenes.scene_ids) < 2 * info.world_size:
        raise UsageError(
            f"only {len(scenes.scene_ids)} training scenes; record more with "
            "`avg record --scene N` and rebuild the tables"
        )
    instr = load_instructions(ds, scenes)
    side = int(scenes.images.shape[-1])
    coarse = settings.coarse_size = settings.coarse_size or coarse_side(side)
    if settings.coarse_epochs != 0 and coarse > side:
        raise UsageError(
            f"--coarse-size {coarse} is larger than the pictures ({side} pixels); "
            f"use at most {side // 32 * 32}, or --coarse-epochs 0"
        )
    vocab = Vocab.build(instr.texts)
    ckpt_path = out_dir / CHECKPOINT
    state: dict[str, Any] | None = None
    if resume:
        if not ckpt_path.is_file():
            raise UsageError(f"--resume: no checkpoint at {ckpt_path}; train without --resume")
        state = load_torch_file(ckpt_path)
        cfg = GroundingConfig.from_json(json.loads(state["config"]))
        vocab = Vocab.from_json(json.loads(state["vocab"]))
    start: dict[str, torch.Tensor] | None = None
    if state is None and settings.init_from is not None:
        from avgcli.grounding.finetune import check_fits, grow_vocab, read_start, remap_classes

        path = Path(settings.init_from)
        cfg0, vocab0, weights0 = read_start(path)
        check_fits(cfg0, classes, int(scenes.images.shape[-1]), path)
        cfg0, weights0, changed = remap_classes(cfg0, weights0, classes)
        cfg, vocab, start, added = grow_vocab(cfg0, vocab0, weights0, instr.texts)
        settings.extra.update(words_added=added, classes_added=changed["added"],
                              classes_dropped=changed["dropped"])  # fmt: skip
    elif state is None:
        cfg = build_config(ds, scenes, vocab, classes, settings)
    net = GroundingNet(cfg).to(dev)
    if start is not None:
        net.load_state_dict(check_state_dict(net, start, Path(str(settings.init_from))))
    if settings.freeze == "backbone":
        net.backbone.requires_grad_(False)  # its batch norms still follow the new pictures
    elif settings.freeze != "none":
        raise UsageError(f"--freeze {settings.freeze!r}: use none or backbone")
    step_mod: nn.Module = TrainStep(net, settings)
    trainable = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trainable, lr=settings.lr, weight_decay=settings.weight_decay)
    start_epoch, step, history, seconds = 0, 0, [], 0.0
    if state is not None:
        net.load_state_dict(check_state_dict(net, state["model"], ckpt_path))
        opt.load_state_dict(state["optim"])
        start_epoch, step = int(state["epoch"]), int(state["step"])
        history = json.loads(state["history"])
        seconds = float(state["seconds"])
    if info.enabled:
        step_mod = nn.parallel.DistributedDataParallel(step_mod)
    tokens_all, lengths_all = encode_texts(vocab, instr.texts)
    landmarks = (
        instr.landmark
        if instr.landmark is not None
        else torch.full((len(instr.texts),), -1, dtype=torch.long)
    )
    # One optimiser step takes images_per_step scenes in all: under torchrun each of the K
    # ranks takes 1/K of them, so K processes run one process's schedule (its steps, batch and
    # learning rate), each step's gradient the mean over the same images; only batch norm's
    # statistics are per rank. Every rank sees the same number of steps; small data sets
    # shrink the step.
    n_scenes = len({int(i) for i in instr.scene})
    settings.images_per_step = max(1, min(settings.images_per_step, n_scenes))
    per_rank = max(1, settings.images_per_step // info.world_size)
    settings.images_per_step = per_rank * info.world_size
    steps_per_epoch = max(1, n_scenes // settings.images_per_step)
    rank_settings = replace(settings, images_per_step=per_rank)
    if settings.steps is not None:  # the fine-tuning schedule counts steps (finetune.py)
        settings.epochs = max(1, -(-settings.steps // steps_per_epoch))
    total = steps_per_epoch * settings.epochs
    if settings.coarse_epochs is None:
        settings.coarse_epochs = settings.epochs // 2
    n_coarse = settings.coarse_epochs
    aug = Photometric() if settings.photometric else None
    net.train()
    for epoch in range(start_epoch, settings.epochs):
        t0 = time.perf_counter()
        rng = np.random.default_rng([settings.seed, epoch])
        # every random stream per (seed, epoch, rank): box jitter, decoys and the augmentation,
        # so that a run resumed after epoch k draws what an uninterrupted one would have
        streams = np.random.default_rng([settings.seed, epoch, info.rank]).integers(2**62, size=2)
        torch.manual_seed(int(streams[0]))
        gen = torch.Generator().manual_seed(int(streams[1]))
        batches = _batches(scenes, instr, rank_settings, rng)[info.rank :: info.world_size]
        batches = batches[:steps_per_epoch]
        sums = {"loss": 0.0, "det": 0.0, "target": 0.0, "dest": 0.0, "landmark": 0.0}
        for b, (group, picks) in enumerate(batches):
            for g in opt.param_groups:
                g["lr"] = settings.lr * cosine_lr(step, total, settings.warmup_steps)
            g_idx = torch.as_tensor(group, dtype=torch.long)
            e_idx = torch.as_tensor(np.concatenate(picks), dtype=torch.long)
            img_index = torch.arange(len(group)).repeat_interleave(settings.expressions_per_image)
            tok = tokens_all[e_idx]
            lengths = lengths_all[e_idx]
            tok = tok[:, : int(lengths.max())]
            images = to_float(scenes.images[g_idx])
            if aug is not None:
                images = photometric(images, aug, gen)
            boxes = scenes.boxes[g_idx]
            if epoch < n_coarse:
                images, boxes = rescale(images, boxes, coarse)
            loss, parts = step_mod(
                images.to(dev),
                boxes.to(dev),
                scenes.classes[g_idx].to(dev),
                scenes.mask[g_idx].to(dev),
                tok.to(dev),
                lengths,
                img_index.to(dev),
                instr.target[e_idx].to(dev),
                instr.dest[e_idx].to(dev),
                landmarks[e_idx].to(dev),
            )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(trainable, 10.0)
            opt.step()
            step += 1
            sums["loss"] += float(loss.detach())
            for k, v in parts.items():
                sums[k] += v
            if progress is not None and info.is_main:
                progress(
                    step,
                    total,
                    f"epoch {epoch + 1}/{settings.epochs} loss {sums['loss'] / (b + 1):.3f}",
                )
        seconds += time.perf_counter() - t0
        n = max(1, len(batches))
        history.append(
            {
                "epoch": epoch + 1,
                **{k: distributed.all_reduce_mean(v / n, info) for k, v in sums.items()},
            }
        )
        if info.is_main:
            out_dir.mkdir(parents=True, exist_ok=True)
            with atomic_path(ckpt_path) as tmp:
                torch.save(
                    {
                        "model": net.state_dict(),
                        "optim": opt.state_dict(),
                        "epoch": epoch + 1,
                        "step": step,
                        "seconds": seconds,
                        "config": json.dumps(cfg.to_json()),
                        "vocab": json.dumps(vocab.to_json()),
                        "history": json.dumps(history),
                    },
                    tmp,
                )
        distributed.barrier(info)
    net.eval()
    if info.is_main:
        save_model(
            out_dir,
            net,
            vocab,
            {
                "settings": asdict(settings),
                "history": history,
                "train_seconds": seconds,
                "steps": step,
                "world_size": info.world_size,
            },
        )
    return TrainOutcome(
        net=net,
        vocab=vocab,
        seconds=seconds,
        steps=step,
        history=history,
        scenes=len(scenes.scene_ids),
    )
