"""Helpers that several test files share: reading a command's ``--json`` output, checking a
one-line refusal, and a tiny data set of synthetic scenes with its tables built."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from avgcli.grounding.synthetic import write_toy_scenes
from avgcli.grounding.tables import build_scene_tables
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest
from avgcli.manifest.schema import SplitCounts


def cli_json(stdout: str) -> dict[str, Any]:
    """The JSON object a command printed with ``--json`` (after any progress lines)."""
    return json.loads(stdout[stdout.index("{") :])


def one_error_line(output: str) -> str:
    """A refusal is one ``error:`` line and no traceback; the line."""
    lines = [ln for ln in output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), output
    assert "Traceback" not in output
    return lines[0]


def toy_scenes(folder: Path, per_split: dict[str, int]) -> Dataset:
    """A data set in ``folder`` with ``per_split`` synthetic scenes of every type per split
    (24 / 6 / 6 instructions per type and split) and its scene tables built."""
    ds = Dataset(folder, paper_manifest(seed=3))
    assert ds.manifest.instructions is not None
    for k in ds.manifest.instructions.counts:
        ds.manifest.instructions.counts[k] = SplitCounts(train=24, val=6, test=6)
    write_toy_scenes(ds, per_split)
    build_scene_tables(ds)
    ds.save()
    return Dataset.open(folder)
