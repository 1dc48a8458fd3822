"""Shared fixtures: tiny data sets in temporary folders, one torch thread, fixed seeds."""

from __future__ import annotations

from pathlib import Path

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
