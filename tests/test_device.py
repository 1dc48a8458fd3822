"""``--device``: cpu, cuda, cuda:N and auto; nothing needs a GPU."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from avgcli.distributed import DistInfo, device_for, resolve_device
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset


def test_auto_is_cuda_where_there_is_one_else_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu" and device_for("auto", DistInfo()).type == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda"


def test_named_devices_and_refusals(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_device("cpu") == "cpu" and resolve_device("cuda:1") == "cuda:1"
    with pytest.raises(UsageError, match="choose cpu, cuda, cuda:N or auto"):
        resolve_device("gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(UsageError, match="no CUDA device is available here"):
        device_for("cuda", DistInfo())
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert device_for("cuda:1", DistInfo()) == torch.device("cuda", 1)
    assert device_for("cuda", DistInfo(rank=1, world_size=2, local_rank=1)).index == 1


def test_inference_device_is_chosen_once_and_refused_in_one_line(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from avgcli import compute

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    try:
        assert compute.use("auto") == torch.device("cpu") == compute.current()
        with pytest.raises(UsageError, match="no CUDA device is available here"):
            compute.use("cuda")
        assert compute.current() == torch.device("cpu")  # a refusal changes nothing
    finally:
        compute.use("cpu")


def test_a_command_device_lasts_for_the_call_only(monkeypatch: pytest.MonkeyPatch) -> None:
    from avgcli import compute

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert compute.current() == torch.device("cpu")
    with compute.using("cuda:1") as dev:
        assert dev == compute.current() == torch.device("cuda", 1)
    assert compute.current() == torch.device("cpu")
    with pytest.raises(RuntimeError), compute.using("cuda"):  # restored after an error too
        raise RuntimeError("a failed command")
    assert compute.current() == torch.device("cpu")


@pytest.mark.parametrize(
    "args",
    [
        ["eval-offline", "--audio-only"],
        ["eval-offline", "--compare"],
        ["run-task", "--scene", "1", "--episodes", "1"],
    ],
)
def test_eval_and_run_task_refuse_a_missing_gpu_before_anything_runs(
    paper_ds: Any, args: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from typer.testing import CliRunner

    from avgcli.audio.classifier import AudioClassifier
    from avgcli.cli.main import app
    from avgcli.drivers.sim.driver import SimDriver
    from avgcli.grounding.infer import Grounder

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    started: list[str] = []  # nothing may connect, load a network or open the data set
    monkeypatch.setattr(SimDriver, "connect", lambda self: started.append("connect"))
    for cls in (Grounder, AudioClassifier):
        monkeypatch.setattr(cls, "load", lambda *a, **k: started.append("load"))
    monkeypatch.setattr(Dataset, "open", lambda *a, **k: started.append("open"))
    r = CliRunner().invoke(app, [*args, "-d", str(paper_ds.root), "--device", "cuda"])
    assert r.exit_code == 2 and "no CUDA device is available here" in r.output, r.output
    assert "Traceback" not in r.output and started == []


def test_model_loaders_put_the_network_on_the_inference_device(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any
) -> None:
    """The loaders ask compute.current(); a network on another device gets its inputs there."""
    from avgcli import compute
    from avgcli.grounding.model import GroundingConfig, GroundingNet
    from avgcli.grounding.scores import score_scenes
    from avgcli.grounding.vocab import Vocab

    asked: list[bool] = []
    monkeypatch.setattr(compute, "current", lambda: asked.append(True) or torch.device("cpu"))
    cfg = GroundingConfig(vocab_size=8, classes=["bottle", "bowl"], anchors=[[20, 20]] * 3,
                          image_size=64)  # fmt: skip
    net = GroundingNet(cfg).eval()
    vocab = Vocab.build(["find the bottle"])
    from avgcli.grounding.model_files import save_model

    save_model(tmp_path / "g", net, vocab, {})
    from avgcli.grounding.infer import Grounder
    from avgcli.manifest.schema import Manifest

    g = Grounder.load(tmp_path / "g", Manifest.model_construct())
    assert asked and next(g.net.parameters()).device.type == "cpu"
    images = torch.zeros(1, 3, 64, 64, dtype=torch.uint8)
    out = score_scenes(g.net, vocab, images, [["find the bottle"]])
    assert out[0].boxes.device.type == "cpu" and out[0].probs[0].device.type == "cpu"
    assert not out[0].probs[0].requires_grad  # inference keeps no graph


def test_cpu_math_pins_threads_and_flushes_denormals() -> None:
    """What every torch command starts with (the test session too, conftest.py)."""
    from avgcli.compute import cpu_math

    try:
        cpu_math(2)
        assert torch.get_num_threads() == 2
        tiny = torch.tensor([1e-39], dtype=torch.float32)  # a denormal float32
        if not torch.set_flush_denormal(True):
            pytest.skip("this CPU has no flush-to-zero flags; cpu_math leaves denormals be")
        assert (tiny * 1.0).item() == 0.0 and (torch.tensor([1e-30]) * 1.0).item() > 0
    finally:
        cpu_math(1)
    assert torch.get_num_threads() == 1
