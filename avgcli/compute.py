"""Where inference runs: the torch device a command chose with ``--device`` (default CPU).

``eval-offline`` and ``run-task`` run inside :func:`using` (the device for the call, the
previous one after it); the model loaders
(:meth:`avgcli.audio.classifier.AudioClassifier.load`, :meth:`avgcli.grounding.infer.Grounder.load`)
put a network on :func:`current`, and the inference functions move their inputs to the network's
device and their results back to the CPU. Training takes its device explicitly
(:mod:`avgcli.distributed`).

:func:`cpu_math` is the CPU setting every torch command starts with: one thread (small
networks run fastest on one here, and two jobs share the two cores without fighting) and
denormal floats flushed to zero.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from avgcli.distributed import DistInfo, device_for

_current = torch.device("cpu")


def cpu_math(threads: int = 1) -> None:
    """Run torch on ``threads`` CPU threads, with denormal floats flushed to zero.

    Denormals (magnitudes under ~1.2e-38 in float32) turn up in training as tiny gradients
    and Adam moments; an x86 core computes on them tens of times slower than on normal
    floats. Flushing them to zero (the FTZ/DAZ flags) changes no figure a training run
    reports (the same losses to the last digit in the runs measured, docs/results.md) and
    made a ``train-audio --recipe best`` epoch about a tenth faster on this project's CPUs.
    A CPU without the flags (``torch.set_flush_denormal`` returns False) runs as before. The
    flags belong to the calling thread and hold for the rest of the process, numpy's float
    arithmetic on that thread included (float64 denormals, under ~2.2e-308, become zero too):
    a command's own process ends with it; a library caller who needs IEEE subnormals later
    calls ``torch.set_flush_denormal(False)``.
    """
    torch.set_num_threads(max(1, threads))
    torch.set_flush_denormal(True)


def use(device: str) -> torch.device:
    """Make ``device`` (cpu, cuda, cuda:N or auto) the inference device of this process.

    Raises:
        UsageError: an unknown name, or CUDA asked for where none is at hand.
    """
    global _current
    _current = device_for(device, DistInfo())
    return _current


@contextlib.contextmanager
def using(device: str) -> Iterator[torch.device]:
    """:func:`use` ``device`` for the length of a ``with`` block, and the device before it
    again after it (a library caller's later loads are not moved by an earlier command)."""
    global _current
    before = _current
    chosen = use(device)
    try:
        yield chosen
    finally:
        _current = before


def current() -> torch.device:
    """The inference device (CPU unless :func:`use` chose another)."""
    return _current
