"""Shared fixtures: tiny data sets in temporary folders, one torch thread, fixed seeds."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from avgcli.manifest.io import Dataset
from avgcli.pipeline.init import run_init

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "datasets" / "paper"


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)
    torch.manual_seed(0)


@pytest.fixture
def paper_ds(tmp_path: Path) -> Dataset:
    """A fresh data set folder with the paper's settings and nothing recorded."""
    folder = tmp_path / "ds"
    run_init(folder, PAPER, seed=7)
    return Dataset.open(folder)


def avg(*args: str) -> dict[str, Any]:
    """Run ``avg ARGS --json`` in-process; it must exit 0; its JSON object."""
    from typer.testing import CliRunner

    from avgcli.cli.main import app

    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    return json.loads(out[out.index("{") :])
