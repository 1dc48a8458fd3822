"""What one training step of each network costs, against what this CPU can do, in one run.

    .venv/bin/python benchmarks/train_cost.py [--threads 1] [--steps 10] [--device cpu] [--tiny]

For the paper's Bi-GRU (recipe ``paper``), one CNN of our ensemble (recipe ``best``) and the
grounding network (the default width), each on random inputs of the real shapes (2-s clips'
features at the recipe's batch size; 16 images x 4 instructions of 256 x 256 per step):

* seconds per step and samples per second (median of ``--steps`` after two warm-ups);
* FLOPs per step (forward + backward, counted by ``torch.utils.flop_counter``) and the
  achieved GFLOP/s;
* the machine's peak measured in the same run, on the same thread count: a large matmul
  (1024^3) and the network's own largest convolution, forward + backward; utilisation is the
  step's GFLOP/s over the convolution's (and over the matmul's);
* the CNN again with the stride over frames of its first convolution at 1 (how it trained
  before the ``best`` recipe set 2), for reference;
* the grounding step again with the backbone's stem at stride 1 (how it trained before new
  models set 2, ``avgcli.grounding.darknet``), for reference;
* the grounding step of a coarse epoch (``train-grounding``'s first half: the pictures scaled
  to 192 x 192, ``avgcli.grounding.train.rescale``);
* the grounding step again with its convolutions' weights in the contiguous (NCHW) order, for
  reference: the network keeps them, and its images, in ``channels_last`` order (what
  training runs); and once more with the fusion computed as its equations read (every level
  per expression, each merge a conv over the concatenation), how it ran before
  ``avgcli.grounding.fusion.merge``;
* where the time goes: forward, backward, optimiser, the data preparation of a batch (the
  recipe's augmentation; the photometric redraw for the grounding), and the audio front end
  (features of one batch of 2-s clips, computed once per training run, not per epoch); plus
  the five operators with the most self time (torch profiler).

Prints a Markdown table and, with ``--json``, one JSON object. ``--tiny``: one step each, tiny
peaks: checks that the script runs (the test suite does this), its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from grounding import ANCHORS, CLASSES, random_batch  # the sibling benchmarks/grounding.py
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from avgcli.audio.augment import augment_mfcc, augment_spectrogram
from avgcli.audio.frontend import FeatureExtractor, n_maps
from avgcli.audio.netconfig import ModelConfig
from avgcli.audio.networks import build_one, pad_batch
from avgcli.audio.recipes import get_recipe
from avgcli.compute import cpu_math
from avgcli.grounding.augment import Photometric, photometric
from avgcli.grounding.model import GroundingConfig, GroundingNet
from avgcli.grounding.train import TrainSettings, TrainStep, rescale
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest
from avgcli.pipeline.train_audio import feature_spec


def median_seconds(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def flops_of(fn: Callable[[], Any]) -> int:
    """FLOPs of one call (forward + backward where ``fn`` does both)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def peak_matmul(n: int, repeats: int, device: torch.device) -> float:
    """GFLOP/s of an ``n x n`` by ``n x n`` float32 matmul."""
    a, b = torch.rand(n, n, device=device), torch.rand(n, n, device=device)
    t = median_seconds(lambda: _sync(a @ b, device), repeats)
    return 2 * n**3 / t / 1e9


def peak_conv(shape: tuple[int, int, int, int, int, int], repeats: int, device: torch.device
              ) -> float:  # fmt: skip
    """GFLOP/s of one convolution, forward + backward: ``(batch, in, out, h, w, kernel)``."""
    bsz, cin, cout, h, w, k = shape
    conv = nn.Conv2d(cin, cout, k, padding=k // 2, bias=False).to(device)
    x = torch.rand(bsz, cin, h, w, device=device, requires_grad=True)

    def step() -> None:
        conv.zero_grad(set_to_none=True)
        y = conv(x)
        y.sum().backward()
        _sync(y, device)

    return flops_of(step) / median_seconds(step, repeats) / 1e9


def largest_conv(net: nn.Module, run: Callable[[], Any]) -> tuple[int, int, int, int, int, int]:
    """The convolution of ``net`` with the most multiply-accumulates in one forward ``run``."""
    best: tuple[int, tuple[int, int, int, int, int, int]] = (0, (1, 1, 1, 1, 1, 1))

    def hook(mod: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal best
        assert isinstance(mod, nn.Conv2d)
        macs = out.numel() * mod.in_channels * mod.kernel_size[0] * mod.kernel_size[1]
        if macs > best[0] and mod.groups == 1 and mod.stride == (1, 1):
            x = inp[0]
            best = (macs, (x.shape[0], mod.in_channels, mod.out_channels, x.shape[2],
                           x.shape[3], mod.kernel_size[0]))  # fmt: skip

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        run()
    for h in hs:
        h.remove()
    return best[1]


def _sync(x: Any, device: torch.device) -> Any:
    if device.type == "cuda":
        torch.cuda.synchronize()
    return x


class Step:
    """One network's training step split into its phases, on fixed random inputs."""

    def __init__(self, name: str, net: nn.Module, batch: int, prepare: Callable[[], Any],
                 forward: Callable[[Any], torch.Tensor], lr: float,
                 device: torch.device) -> None:  # fmt: skip
        self.name, self.net, self.batch, self.device = name, net, batch, device
        self.prepare, self.forward = prepare, forward
        self.opt = torch.optim.AdamW(net.parameters(), lr)
        self.inputs = prepare()

    def full(self) -> None:
        loss = self.forward(self.prepare())
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        _sync(loss, self.device)

    def compute(self) -> None:
        loss = self.forward(self.inputs)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        _sync(loss, self.device)

    def phases(self, repeats: int) -> dict[str, float]:
        """Median seconds of data preparation, forward, backward and optimiser."""
        out: dict[str, list[float]] = {"data": [], "forward": [], "backward": [], "optimiser": []}
        for i in range(max(1, repeats) + 1):
            t0 = time.perf_counter()
            inputs = self.prepare()
            t1 = time.perf_counter()
            loss = self.forward(inputs)
            _sync(loss, self.device)
            t2 = time.perf_counter()
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            _sync(loss, self.device)
            t3 = time.perf_counter()
            self.opt.step()
            _sync(loss, self.device)
            t4 = time.perf_counter()
            if i:  # the first is a warm-up
                for k, v in zip(out, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                    out[k].append(v)
        return {k: statistics.median(v) for k, v in out.items()}

    def top_ops(self, n: int = 5) -> list[dict[str, Any]]:
        """The ``n`` operators with the most self CPU time in one step (torch profiler)."""
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            self.compute()
        rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
        total = sum(e.self_cpu_time_total for e in rows) or 1.0
        return [{"op": e.key, "share": round(e.self_cpu_time_total / total, 3)} for e in rows[:n]]


@functools.cache
def front_end(recipe_name: str, clips: int) -> tuple[list[np.ndarray], float]:
    """The recipe's features of ``clips`` random 2-s clips and the seconds they took, computed
    once per recipe and batch (the CNN's rows at both time strides read the same features)."""
    m = paper_manifest()
    fx = FeatureExtractor(feature_spec(Dataset(Path("."), m), get_recipe(recipe_name), None))
    rng = np.random.default_rng(0)
    sr = m.audio.sample_rate
    waves = [rng.standard_normal(2 * sr).astype(np.float32) * 0.05 for _ in range(clips)]
    t0 = time.perf_counter()
    feats, _ = fx.clips(waves)
    return feats, time.perf_counter() - t0


def audio_step(recipe_name: str, device: torch.device, clips: int | None,
               time_stride: int | None = None) -> tuple[Step, float, int]:  # fmt: skip
    """The recipe's network on a batch of 2-s clips' features; also the front end's seconds
    for the batch (computed once per run in training) and the batch size. ``time_stride``
    overrides the recipe's (the CNN's stride over frames; 1 is how it trained before)."""
    recipe = get_recipe(recipe_name)
    bsz = clips or recipe.batch_size
    feats, front = front_end(recipe_name, bsz)
    rng = np.random.default_rng(0)
    maps = n_maps(recipe.features, recipe.floor)
    stride = recipe.time_stride if time_stride is None else time_stride
    cfg = ModelConfig(n_features=feats[0].shape[1], n_classes=12, hidden=recipe.hidden,
                      layers=recipe.layers, dropout=recipe.dropout, frontend=recipe.frontend,
                      pooling=recipe.pooling, arch=recipe.model, n_maps=maps,
                      channels=recipe.channels,
                      time_stride=stride)  # fmt: skip
    torch.manual_seed(0)
    net = build_one(cfg).to(device).train()
    labels = torch.as_tensor(rng.integers(0, 12, bsz), device=device)
    aug = np.random.default_rng(1)

    def prepare() -> tuple[torch.Tensor, torch.Tensor]:
        if not recipe.augment:
            seqs = feats
        elif recipe.features == "logmel":
            seqs = [augment_spectrogram(f, aug, maps) for f in feats]
        else:
            seqs = [augment_mfcc(f, aug) for f in feats]
        x, lengths = pad_batch(seqs)
        return x.to(device), lengths

    def forward(inputs: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        logits = net(*inputs)
        return F.cross_entropy(logits, labels, label_smoothing=recipe.label_smoothing)

    label = {"paper": "paper Bi-GRU (MFCC)", "best": "best CNN (log-mel), one member"}
    name = label[recipe_name] + ("" if time_stride is None else f", time stride {time_stride}")
    return Step(name, net, bsz, prepare, forward, recipe.lr, device), front, bsz


def grounding_step(
    device: torch.device, images: int, exprs: int = 4, contiguous: bool = False,
    as_written: bool = False, stem_stride: int | None = None, side: int = 256,
) -> Step:
    """The default grounding network's whole loss on random scenes of 256 x 256, as training
    runs it (weights and images in NHWC order); ``contiguous``: the weights in NCHW order;
    ``as_written``: the fusion computed as its equations read (``PyramidFusion.as_written``);
    ``stem_stride``: the backbone's stem at this stride instead of the default's; ``side``:
    the pictures scaled to ``side`` x ``side`` pixels, as in a coarse epoch."""
    cfg = GroundingConfig(vocab_size=90, classes=CLASSES, anchors=ANCHORS)
    if stem_stride is not None:
        cfg.stem_stride = stem_stride
    torch.manual_seed(0)
    net = GroundingNet(cfg).to(device).train()
    layout = torch.contiguous_format if contiguous else torch.channels_last
    net = net.to(memory_format=layout)
    if as_written:
        net.fusion.forward = net.fusion.as_written  # type: ignore[method-assign]
    step = TrainStep(net, TrainSettings())
    raw, boxes, *rest = random_batch(images, exprs)  # the images, boxes, the rest of the inputs
    raw, boxes = rescale(raw, boxes, side)
    rest = [boxes, *rest]
    fixed = [t.to(device) for t in rest]
    aug, gen = Photometric(), torch.Generator().manual_seed(1)

    def prepare() -> torch.Tensor:
        return photometric(raw, aug, gen).to(device).contiguous(memory_format=layout)

    def forward(imgs: torch.Tensor) -> torch.Tensor:
        loss, _ = step(imgs, *fixed)
        return loss

    name = "grounding (width 1/8)" + (", contiguous weights" if contiguous else "") + (
        ", fusion as written" if as_written else "") + (
        "" if stem_stride is None else f", stem stride {stem_stride}") + (
        "" if side == 256 else f", {side} px (coarse epoch)")
    return Step(name, net, images, prepare, forward, 2e-3, device)


def measure(step: Step, repeats: int, conv_gflops: float, mm_gflops: float) -> dict[str, Any]:
    seconds = median_seconds(step.full, repeats)
    flops = flops_of(step.compute)
    compute = median_seconds(step.compute, repeats)
    gflops = flops / compute / 1e9
    return {
        "network": step.name,
        "batch": step.batch,
        "step_s": round(seconds, 4),
        "samples_per_s": round(step.batch / seconds, 1),
        "gflop_per_step": round(flops / 1e9, 3),
        "gflops": round(gflops, 2),
        "of_conv_peak": round(gflops / conv_gflops, 3),
        "of_matmul_peak": round(gflops / mm_gflops, 3),
        "phases_s": {k: round(v, 4) for k, v in step.phases(repeats).items()},
        "top_ops": step.top_ops(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--tiny", action="store_true", help="one step each: does it run at all")
    a = ap.parse_args()
    cpu_math(a.threads)  # what the training commands run with
    device = torch.device(a.device)
    repeats = 1 if a.tiny else a.steps
    mm = peak_matmul(128 if a.tiny else 1024, repeats, device)
    images = 2 if a.tiny else 16
    clips = 4 if a.tiny else None
    g = grounding_step(device, images)
    g_coarse = grounding_step(device, images, side=192)  # a coarse epoch's step
    g_s1 = grounding_step(device, images, stem_stride=1)  # as it trained before
    g_nchw = grounding_step(device, images, contiguous=True)
    g_written = grounding_step(device, images, as_written=True)
    paper, front_paper, _ = audio_step("paper", device, clips)
    best, front_best, _ = audio_step("best", device, clips)
    best_s1, _, _ = audio_step("best", device, clips, time_stride=1)  # as it trained before
    rows = []
    for step, front in ((paper, front_paper), (best, front_best), (best_s1, front_best), (g, None),
                        (g_coarse, None), (g_s1, None), (g_nchw, None), (g_written, None)):
        shape = largest_conv(step.net, lambda s=step: s.forward(s.inputs))
        if a.tiny:
            shape = (1, min(shape[1], 8), min(shape[2], 8), 16, 16, shape[5])
        conv = peak_conv(shape, repeats, device) if shape[1] > 1 else float("nan")
        row = measure(step, repeats, conv if conv == conv else mm, mm)
        row["conv_peak_gflops"] = round(conv, 2) if conv == conv else None
        row["conv_shape"] = list(shape) if shape[1] > 1 else None
        row["front_end_s_per_batch"] = None if front is None else round(front, 4)
        rows.append(row)
    out = {"device": str(device), "threads": a.threads, "matmul_peak_gflops": round(mm, 2),
           "rows": rows}  # fmt: skip
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"device {device}, {a.threads} thread(s); matmul 1024^3: {mm:.1f} GFLOP/s\n")
    print("| network | batch | s / step | samples / s | GFLOP / step | GFLOP/s | of its conv's "
          "peak | of matmul peak | forward / backward / optimiser / data, s | front end, s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        p = r["phases_s"]
        conv = "—" if r["conv_peak_gflops"] is None else (
            f"{100 * r['of_conv_peak']:.0f} % (of {r['conv_peak_gflops']:.1f})")
        front = "—" if r["front_end_s_per_batch"] is None else f"{r['front_end_s_per_batch']:.3f}"
        print(f"| {r['network']} | {r['batch']} | {r['step_s']:.3f} | {r['samples_per_s']:.0f} | "
              f"{r['gflop_per_step']:.2f} | {r['gflops']:.1f} | {conv} | "
              f"{100 * r['of_matmul_peak']:.0f} % | {p['forward']:.3f} / {p['backward']:.3f} / "
              f"{p['optimiser']:.3f} / {p['data']:.3f} | {front} |")  # fmt: skip
    for r in rows:
        ops = ", ".join(f"{o['op']} {100 * o['share']:.0f} %" for o in r["top_ops"])
        print(f"\n{r['network']}: {ops}")


if __name__ == "__main__":
    main()
