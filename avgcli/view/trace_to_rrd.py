"""``avg view``: a saved trace folder (any policy, any driver) -> the run's Rerun recording.

The lines of ``trace.jsonl`` go through the same :class:`avgcli.view.recorder.RunRecorder` as
a live ``run-task --rrd``, with the frames and clips the lines name read back from the folder
(PNG depth in millimetres -> metres, FLAC -> float samples), so both give the same recording.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import soundfile as sf

from avgcli.errors import UsageError
from avgcli.fsio import resolve_inside
from avgcli.task.trace import read_trace


def check_trace(folder: Path) -> Path:
    """The ``trace.jsonl`` of ``folder``, or a one-line error saying what is wrong."""
    if not folder.is_dir():
        raise UsageError(f"no trace folder {folder}; give the folder `avg run-task` printed")
    path = folder / "trace.jsonl"
    if not path.is_file():
        raise UsageError(f"{folder} holds no trace.jsonl; is it a run-task trace folder?")
    steps = read_trace(path)
    if not steps:
        raise UsageError(f"{path} holds no readable step")
    if not all(isinstance(s, dict) and "step" in s for s in steps):
        raise UsageError(f"{path} is not a run-task trace (lines without a 'step')")
    return path


def _png(path: Path, flags: int) -> np.ndarray | None:
    if not path.is_file():
        return None
    img = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), flags)
    return img


def load_data(folder: Path, line: dict[str, Any]) -> dict[str, Any]:
    """The arrays a trace line refers to (what the live trace handed its observer)."""
    if line.get("step") == "capture" and line.get("frame"):
        png = resolve_inside(folder, str(line["frame"]))
        bgr = _png(png, cv2.IMREAD_COLOR)
        dep = _png(png.parent / f"{png.stem}_depth.png", cv2.IMREAD_UNCHANGED)
        return {
            "rgb": None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
            "depth": None if dep is None else dep.astype(np.float32) / 1000.0,  # mm -> m
        }
    if line.get("step") == "perform" and line.get("clip"):
        flac = resolve_inside(folder, str(line["clip"]))
        if not flac.is_file():
            return {}
        samples, sr = sf.read(str(flac), dtype="float32", always_2d=False)
        side = flac.with_suffix(".json")
        meta = json.loads(side.read_text()).get("meta", {}) if side.is_file() else {}
        if samples.ndim == 2:
            samples = samples.mean(axis=1)
        return {"samples": samples, "sample_rate": int(sr), "meta": meta}
    return {}


def replay(folder: Path) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """Every ``(line, data)`` of a trace folder, in order."""
    for line in read_trace(check_trace(folder)):
        yield line, load_data(folder, line)


def convert(
    folder: Path, on_step: Callable[[dict[str, Any], dict[str, Any]], None]
) -> dict[str, int]:
    """Feed a trace folder to ``on_step`` (a recorder's); returns counts per step kind."""
    counts: dict[str, int] = {}
    for line, data in replay(folder):
        on_step(line, data)
        k = str(line.get("step"))
        counts[k] = counts.get(k, 0) + 1
    return counts
