"""Grounding benchmark: training time, images per second, single-image latency, size and FLOPs.

    .venv/bin/python benchmarks/grounding.py [--model-dir D] [--threads 1] [--steps 10] [--tiny]

* training throughput: ``--steps`` training steps of the default CPU configuration on random
  tensors (16 images x 4 instructions per step, 256 x 256, 12 candidates per image);
* latency: one 256 x 256 image and one sentence through ``Grounder.ground`` (candidate head,
  NMS, language model, fusion, region attention), median of 20 after 3 warm-ups;
* parameters and multiply-accumulates (MACs, counted with forward hooks on every conv, linear
  and GRU layer) of the default and the full configuration for one image and one sentence;
* with ``--model-dir``, the measured ``train_seconds`` of that model (its ``train.json``).

``--tiny``: one training step of 2 images, one latency run: checks that the script runs
(the test suite does this), its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from avgcli.compute import cpu_math
from avgcli.grounding.infer import Grounder
from avgcli.grounding.model import FULL, SMALL, GroundingConfig, GroundingNet, count_parameters
from avgcli.grounding.train import TrainSettings, TrainStep
from avgcli.grounding.vocab import Vocab
from avgcli.manifest.paper import paper_manifest

CLASSES = ["bottle", "bowl", "apple", "banana", "block", "book", "box", "cup", "marker", "pen",
           "sponge", "tape"]  # fmt: skip
ANCHORS = [[28.0, 28.0], [40.0, 52.0], [56.0, 56.0]]


def macs(net: GroundingNet, size: int = 256) -> int:
    """Multiply-accumulates of one image and one 12-word sentence (visual + text + ground)."""
    total = 0

    def hook(mod: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal total
        if isinstance(mod, nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.in_channels // mod.groups
            total += out.numel() * k
        elif isinstance(mod, nn.Linear):
            total += out.numel() * mod.in_features
        elif isinstance(mod, nn.GRU):
            t = inp[0].data.shape[0]  # packed: rows = total time steps
            per = 3 * (mod.input_size + mod.hidden_size) * mod.hidden_size
            total += 2 * t * per

    hs = [m.register_forward_hook(hook) for m in net.modules()
          if isinstance(m, nn.Conv2d | nn.Linear | nn.GRU)]  # fmt: skip
    with torch.no_grad():
        vis = net.visual(torch.rand(1, 3, size, size))
        f_t = net.text(torch.randint(2, net.cfg.vocab_size, (1, 12)), torch.tensor([12]))
        boxes = torch.tensor([[[10.0 + 20 * i, 10, 40 + 20 * i, 40] for i in range(10)]])
        net.ground(vis, f_t, torch.tensor([0]), boxes, torch.zeros(1, 10, dtype=torch.long))
    for h in hs:
        h.remove()
    return total


def random_batch(images: int, exprs: int, n: int = 12) -> tuple[torch.Tensor, ...]:
    """One training step's inputs on random tensors, in ``TrainStep``'s order: ``images``
    scenes (3 x 256 x 256) of ``n`` objects each, ``exprs`` instructions per scene of 14 tokens.
    """
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(images, n, 2, generator=g) * 220
    return (
        torch.rand(images, 3, 256, 256, generator=g),
        torch.cat([xy, xy + 30], -1),
        torch.randint(0, len(CLASSES), (images, n), generator=g),
        torch.ones(images, n, dtype=torch.bool),
        torch.randint(2, 90, (images * exprs, 14), generator=g),
        torch.full((images * exprs,), 14),
        torch.arange(images).repeat_interleave(exprs),
        torch.rand(images * exprs, n, generator=g) > 0.5,
        torch.randint(0, n, (images * exprs,), generator=g),
        # landmark: the object a relational expression names (-1: none), a third of them
        torch.where(
            torch.rand(images * exprs, generator=g) < 1 / 3,
            torch.randint(0, n, (images * exprs,), generator=g),
            -1,
        ),
    )


def train_throughput(steps: int, images: int = 16, exprs: int = 4, warmup: int = 2) -> float:
    """Training images per second of the default configuration on random tensors."""
    cfg = GroundingConfig(vocab_size=90, classes=CLASSES, anchors=ANCHORS)
    net = GroundingNet(cfg)
    step = TrainStep(net, TrainSettings())
    opt = torch.optim.AdamW(net.parameters(), 2e-3)
    batch = random_batch(images, exprs)
    times = []
    for i in range(steps + warmup):
        t0 = time.perf_counter()
        loss, _ = step(*batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return images / statistics.median(times)


def latency(net: GroundingNet, repeats: int = 20, warmup: int = 3) -> float:
    """Median seconds of ``Grounder.ground`` on one 256 x 256 image."""
    m = paper_manifest()
    words = sorted({w for t in m.instructions.templates for w in t.text.lower().split()})  # type: ignore[union-attr]
    vocab = Vocab(["<pad>", "<unk>", *words][: net.cfg.vocab_size])
    g = Grounder(net, vocab, m)
    rgb = np.random.default_rng(0).integers(0, 255, (256, 256, 3), dtype=np.uint8)
    depth = np.full((256, 256), 0.9, np.float32)
    text = "Find the bottle with the hawthorn, put it in the left bowl."
    ts = []
    for i in range(repeats + warmup):
        t0 = time.perf_counter()
        g.ground(rgb, depth, text)
        if i >= warmup:
            ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model-dir", type=Path)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--tiny", action="store_true", help="a few repeats: does it run at all")
    a = ap.parse_args()
    reps = {"repeats": 1, "warmup": 0} if a.tiny else {}
    cpu_math(a.threads)  # what train-grounding runs with
    torch.manual_seed(0)
    out: dict[str, object] = {"threads": a.threads}
    for name, arch in (("default", SMALL), ("full", FULL)):
        cfg = GroundingConfig(vocab_size=90, classes=CLASSES, anchors=ANCHORS, **arch)  # type: ignore[arg-type]
        net = GroundingNet(cfg).eval()
        out[f"{name}_params"] = count_parameters(net)
        out[f"{name}_backbone_params"] = count_parameters(net.backbone)
        out[f"{name}_gmacs"] = round(macs(net) / 1e9, 3)
        out[f"{name}_latency_ms"] = round(1000 * latency(net, **reps), 1)
    if a.tiny:
        out["train_images_per_s"] = round(train_throughput(1, images=2, exprs=2, warmup=0), 2)
    else:
        out["train_images_per_s"] = round(train_throughput(a.steps), 2)
    if a.model_dir is not None:
        info = json.loads((a.model_dir / "train.json").read_text())
        out["train_seconds"] = info["train_seconds"]
        out["train_steps"] = info["steps"]
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")


if __name__ == "__main__":
    main()
