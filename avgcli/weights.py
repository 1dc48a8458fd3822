"""The one way avg reads torch files (weights, checkpoints): tensors and plain values, never code.

Every ``weights.pt`` and checkpoint goes through :func:`load_torch_file` (``torch.load`` with
``weights_only=True``: tensors, numbers, strings, lists and dicts, no pickled objects), and a
network's weights through :func:`load_weights_into`, which also checks that the file is a
state dict *of that network* (the same tensor names and shapes). Whatever is wrong with the
file (a pickle with code in it, a truncated copy, a file of another model) becomes one
:class:`~avgcli.errors.UsageError` line that names the file and says it was refused; never
torch's advice to load it again with ``weights_only=False``, which would run its code.
"""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from avgcli.errors import UsageError


def refused(path: Path | str, reason: str) -> UsageError:
    """The one-line error for a torch file avg will not load."""
    return UsageError(f"refused weights file {path}: {reason}")


def load_torch_file(path: Path | str) -> dict[str, Any]:
    """Read a torch file written by avg (``torch.save`` of a dict) onto the CPU.

    Returns:
        The dict it holds (a state dict, or a checkpoint of state dicts and plain values).

    Raises:
        UsageError: the file is missing, unreadable, truncated, not a torch file, holds
            anything but tensors and plain values, or is not a dict.
    """
    try:
        with warnings.catch_warnings():  # e.g. "pickle protocol 4": the refusal says enough
            warnings.simplefilter("ignore")
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise refused(
            path, "it holds pickled objects or code, not only tensors (avg never unpickles)"
        ) from None
    except FileNotFoundError:
        raise refused(path, "no such file") from None
    except IsADirectoryError:
        raise refused(path, "it is a folder") from None
    except PermissionError:
        raise refused(path, "permission denied") from None
    except Exception:  # torch raises RuntimeError, EOFError, KeyError, ... on a damaged file
        raise refused(path, "it is truncated or not a torch weights file") from None
    if not isinstance(obj, dict):
        raise refused(path, f"it holds a {type(obj).__name__}, not a dict of tensors")
    return obj


def check_state_dict(net: nn.Module, state: Any, path: Path | str) -> dict[str, torch.Tensor]:
    """``state`` if it is a plain state dict with exactly ``net``'s tensor names and shapes.

    Raises:
        UsageError: a value is not a tensor, or names or shapes differ (another model's file).
    """
    if not isinstance(state, Mapping) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise refused(path, "it is not a plain state dict (names -> tensors)")
    want = net.state_dict()
    missing = [k for k in want if k not in state]
    extra = [k for k in state if k not in want]
    shape = [k for k in want if k in state and tuple(state[k].shape) != tuple(want[k].shape)]
    if missing or extra or shape:
        parts = []
        if missing:
            parts.append(f"{len(missing)} tensors missing (e.g. {missing[0]!r})")
        if extra:
            parts.append(f"{len(extra)} unexpected (e.g. {extra[0]!r})")
        if shape:
            k = shape[0]
            got, exp = tuple(state[k].shape), tuple(want[k].shape)
            parts.append(f"{len(shape)} of another shape (e.g. {k!r}: {got}, expected {exp})")
        raise refused(
            path, f"it holds the weights of another model ({type(net).__name__}: "
            + "; ".join(parts) + ")"
        )
    return dict(state)


def load_weights_into(net: nn.Module, path: Path | str) -> nn.Module:
    """Load the state dict in ``path`` into ``net`` after :func:`check_state_dict`."""
    net.load_state_dict(check_state_dict(net, load_torch_file(path), path))
    return net
