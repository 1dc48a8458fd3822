"""Where inference runs: the torch device a command chose with ``--device`` (default CPU).

``eval-offline`` and ``run-task`` call :func:`use` once at their start; the model loaders
(:meth:`avgcli.audio.classifier.AudioClassifier.load`, :meth:`avgcli.grounding.infer.Grounder.load`)
put a network on :func:`current`, and the inference functions move their inputs to the network's
device and their results back to the CPU. Training takes its device explicitly
(:mod:`avgcli.distributed`).
"""

from __future__ import annotations

import torch

from avgcli.distributed import DistInfo, device_for

_current = torch.device("cpu")


def use(device: str) -> torch.device:
    """Make ``device`` (cpu, cuda, cuda:N or auto) the inference device of this process.

    Raises:
        UsageError: an unknown name, or CUDA asked for where none is at hand.
    """
    global _current
    _current = device_for(device, DistInfo())
    return _current


def current() -> torch.device:
    """The inference device (CPU unless :func:`use` chose another)."""
    return _current
