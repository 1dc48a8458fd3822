"""Shared fixtures: tiny data sets in temporary folders, one torch thread, fixed seeds."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from avgcli.manifest.io import Dataset
from avgcli.pipeline.init import run_init

from .helpers import cli_json

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "datasets" / "paper"


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)  # as every avg command (avgcli.compute.cpu_math)
    torch.manual_seed(0)


@pytest.fixture(autouse=True)
def _denormals_back() -> Iterator[None]:
    """A command run in-process (CliRunner) flushes denormals for the rest of the process, as
    its own process would (avgcli.compute.cpu_math); the next test starts with IEEE floats
    again (hypothesis, for one, refuses to draw floats where subnormals are flushed)."""
    yield
    import torch

    torch.set_flush_denormal(False)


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
    return cli_json(result.stdout)


@pytest.fixture(scope="session")
def sim_system(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny simulated data set with both recipes' audio models (best active) and a grounding
    model, trained once per test process (about 20 s): every ``record`` → ``build-dataset`` →
    ``train-*`` step has run on it. Never change it: take :func:`copy_system` of it."""
    root = tmp_path_factory.mktemp("sim-system") / "ds"
    run_init(root, PAPER, seed=3)
    avg("record", "-d", str(root), "--all", "--takes", "5")
    for scene in ("1", "3", "5"):
        avg("record", "-d", str(root), "--scene", scene, "--count", "12")
    tables = avg("build-dataset", "-d", str(root))["tables"]
    assert {"audio", "scenes", "instructions"} <= set(tables)
    train = ("train-audio", "-d", str(root), "--epochs", "2")
    avg(*train, "--recipe", "paper", "--out", "audio-paper")
    avg(*train, "--recipe", "best", "--members", "1", "--out", "audio-best")
    avg("train-grounding", "-d", str(root), "--epochs", "1")
    return root


def copy_system(system: Path, folder: Path) -> Path:
    """A copy of the shared trained data set in ``folder`` (a test module's own, to change)."""
    return Path(shutil.copytree(system, folder / "ds"))
