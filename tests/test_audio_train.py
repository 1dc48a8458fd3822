"""train-audio and eval-offline --audio-only on a tiny synthetic data set (CPU, one thread)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from avgcli.audio.classifier import AudioClassifier
from avgcli.audio.decision import decide
from avgcli.cli.main import app
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.pipeline.train_audio import TrainAudioConfig, run_train_audio
from tests.helpers import cli_json, one_error_line
from tests.test_audio_data import CLASSES, burst_clip, make_dataset

runner = CliRunner()
SR_TEST = 16000


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return make_dataset(tmp_path_factory.mktemp("tiny"), takes=6)


def _train(ds: Path, *args: str) -> dict:
    r = runner.invoke(app, ["train-audio", "-d", str(ds), "--json", *args])
    assert r.exit_code == 0, r.output
    return cli_json(r.stdout)


def _weights(folder: str) -> dict[str, torch.Tensor]:
    return torch.load(Path(folder) / "weights.pt", weights_only=True)


def test_paper_recipe_learns_and_registers(tiny: Dataset) -> None:
    out = _train(tiny.root, "--recipe", "paper", "--epochs", "12", "--seed", "1")
    assert set(out) == {"model_dir", "val_accuracy", "val_accuracy_ci", "train_seconds", "unknown"}
    assert 0.0 <= out["val_accuracy"] <= 1.0 and out["val_accuracy"] >= 2 / 3  # chance is 1/3
    low, high = out["val_accuracy_ci"]
    assert 0.0 <= low <= out["val_accuracy"] <= high <= 1.0
    m = Dataset.open(tiny.root).manifest
    assert m.active_models["audio"] == "audio-paper-1" and m.audio.decision == "vote"
    folder = Path(out["model_dir"])
    for name in (
        "weights.pt",
        "config.json",
        "normalisation.json",
        "metrics.json",
        "MODEL_CARD.md",
    ):
        assert (folder / name).is_file()
    assert m.tables["audio"].sha256[:16] in (folder / "MODEL_CARD.md").read_text()
    clf = AudioClassifier.load(folder)
    assert clf.classes == ["beads", "nails", "rice"]
    rng = np.random.default_rng(99)
    clips = [burst_clip(rng, CLASSES["nails"], sr=44100) for _ in range(4)]  # another rate
    probs = clf.predict_proba(clips, 44100)
    assert probs.shape == (4, 3) and np.allclose(probs.sum(1), 1)
    assert clf.classes[decide(probs, "fusion")[0]] == "nails"
    # a clip heard before is answered from the cache: the same numbers, no network run
    fresh = AudioClassifier.load(folder)
    calls = []
    real = fresh.model.forward
    fresh.model.forward = lambda *a: calls.append(1) or real(*a)  # type: ignore[method-assign]
    again = fresh.predict_proba([clips[2], clips[0]], 44100)
    assert np.allclose(again, probs[[2, 0]], atol=1e-6) and len(calls) == 1
    assert np.array_equal(fresh.predict_proba([clips[0], clips[2]], 44100), again[[1, 0]])
    assert len(calls) == 1


def test_deterministic_for_a_seed_and_resume_continues(tiny: Dataset) -> None:
    # best-gru trains at a constant rate, so a run may also be resumed for more epochs
    args = ("--recipe", "best-gru", "--seed", "3")
    a = _train(tiny.root, *args, "--epochs", "4", "--out", "a")
    b = _train(tiny.root, *args, "--epochs", "4", "--out", "b")
    wa, wb = _weights(a["model_dir"]), _weights(b["model_dir"])
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    _train(tiny.root, *args, "--epochs", "2", "--out", "c")
    c = _train(tiny.root, *args, "--epochs", "4", "--out", "c", "--resume")
    wc = _weights(c["model_dir"])
    assert all(torch.equal(wa[k], wc[k]) for k in wa)
    hist = json.loads((Path(c["model_dir"]) / "metrics.json").read_text())["history"]
    assert [h["epoch"] for h in hist if h.get("member", 0) == 0] == [0, 1, 2, 3]


def test_interrupted_one_cycle_run_resumes_to_the_same_weights(tiny: Dataset) -> None:
    """best: the one-cycle schedule's position travels in the checkpoint."""
    cfg = TrainAudioConfig(tiny.root, recipe="best", epochs=4, seed=5, members=1, out="oc")
    whole = run_train_audio(cfg)
    wa = _weights(whole["model_dir"])

    def stop_after_two(done: int, total: int, what: str) -> None:
        if done == 2:
            raise KeyboardInterrupt

    cut = dataclasses.replace(cfg, out="oc-cut")
    with pytest.raises(KeyboardInterrupt):
        run_train_audio(cut, progress=stop_after_two)
    with pytest.raises(UsageError, match="drop --resume"):  # another plan: refused
        run_train_audio(dataclasses.replace(cut, epochs=6, resume=True))
    again = run_train_audio(dataclasses.replace(cut, resume=True))
    wc = _weights(again["model_dir"])
    assert all(torch.equal(wa[k], wc[k]) for k in wa)
    # the one-cycle validates its second half only, and keeps its best epoch from there
    metrics = json.loads((Path(whole["model_dir"]) / "metrics.json").read_text())
    assert ["val_accuracy" in h for h in metrics["history"]] == [False, False, True, True]
    assert metrics["best_epoch"] >= 2


def test_folds_and_windows(tiny: Dataset) -> None:
    out = _train(
        tiny.root,
        "--recipe",
        "paper",
        "--epochs",
        "3",
        "--folds",
        "3",
        "--window",
        "0.3",
        "--out",
        "cv",
    )
    assert 0.0 <= out["cv_accuracy"] <= 1.0
    low, high = out["cv_accuracy_ci"]
    assert low <= out["cv_accuracy"] <= high
    metrics = json.loads((Path(out["model_dir"]) / "metrics.json").read_text())
    assert metrics["folds"] == 3 and len(metrics["cv_folds"]) == 3


def test_eval_offline_table1_and_report(tiny: Dataset, tmp_path: Path) -> None:
    _train(tiny.root, "--recipe", "paper", "--epochs", "6", "--seed", "1")
    r = runner.invoke(
        app,
        [
            "eval-offline",
            "-d",
            str(tiny.root),
            "--audio-only",
            "--report",
            str(tmp_path / "rep"),
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    out = cli_json(r.stdout)
    assert out["report_dir"] == str(tmp_path / "rep")
    rows = out["table1"]["rows"]
    assert set(rows) == {"beads", "nails", "rice"}
    assert set(rows["beads"]) == {"all", "roll", "shake", "all_ci", "roll_ci", "shake_ci"}
    avg = out["table1"]["average"]
    assert np.isclose(avg["all"], np.mean([r["all"] for r in rows.values()]))
    for row in [*rows.values(), avg]:  # a 95 % interval beside every accuracy, around it
        for k in ("all", "roll", "shake"):
            low, high = row[f"{k}_ci"]
            assert 0.0 <= low <= row[k] <= high <= 1.0
    for name in ("report.md", "report.json", "audio_confusion.png", "audio_per_action.png"):
        assert (tmp_path / "rep" / name).is_file()
    assert "Table I" in (tmp_path / "rep" / "report.md").read_text()
    r = runner.invoke(app, ["eval-offline", "-d", str(tiny.root), "--audio-only"])
    assert r.exit_code == 0 and "| **Average** |" in r.stdout


@pytest.mark.parametrize(
    ("args", "code", "needle"),
    [
        (["eval-offline", "--audio-only", "--model", "nope"], 2, "no such audio model"),
        (["eval-offline", "--grounding-only"], 2, "has no grounding model"),
        (["train-audio", "--recipe", "papr"], 2, "did you mean 'paper'"),
        (["train-audio", "--folds", "1"], 2, "at least 2"),
        (
            ["train-audio", "--device", "cuda"]
            if not torch.cuda.is_available()
            else ["train-audio", "--window", "-1"],
            2,
            "cuda" if not torch.cuda.is_available() else "window",
        ),
    ],
)
def test_bad_input(tiny: Dataset, args: list[str], code: int, needle: str) -> None:
    r = runner.invoke(app, [args[0], "-d", str(tiny.root), *args[1:]])
    assert r.exit_code == code
    assert needle in one_error_line(r.output)


def test_unknown_and_damaged_model_folders(tmp_path: Path) -> None:
    from avgcli.errors import UsageError

    with pytest.raises(UsageError, match="not an audio model folder"):
        AudioClassifier.load(tmp_path)
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "weights.pt").write_bytes(b"not a torch file")
    with pytest.raises(UsageError, match="damaged"):
        AudioClassifier.load(tmp_path)


def test_train_without_table_is_one_line(paper_ds: Dataset) -> None:
    r = runner.invoke(app, ["train-audio", "-d", str(paper_ds.root)])
    assert r.exit_code == 2 and "build-dataset" in one_error_line(r.output)


@pytest.mark.slow
def test_ddp_two_cpu_processes(tiny: Dataset) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        "29533",
        "-m",
        "avgcli",
        "train-audio",
        "-d",
        str(tiny.root),
        "--recipe",
        "paper",
        "--epochs",
        "2",
        "--out",
        "ddp",
        "--json",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert p.returncode == 0, p.stderr[-3000:]
    out = cli_json(p.stdout)
    assert Path(out["model_dir"]).name == "ddp"
    assert "ddp" in Dataset.open(tiny.root).manifest.models
    AudioClassifier.load(out["model_dir"])


def test_ensemble_recipe_saves_and_loads(tiny: Dataset, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from avgcli.audio import recipes

    small = dataclasses.replace(recipes.RECIPES["best"], name="duo", members=2, epochs=2)
    monkeypatch.setitem(recipes.RECIPES, "duo", small)
    out = _train(tiny.root, "--recipe", "duo", "--out", "duo")
    clf = AudioClassifier.load(out["model_dir"])
    assert type(clf.model).__name__ == "Ensemble" and len(clf.model.members) == 2
    rng = np.random.default_rng(5)
    probs = clf.predict_proba([burst_clip(rng, CLASSES["rice"])], SR_TEST)
    assert probs.shape == (1, 3) and np.isclose(probs.sum(), 1)


def test_band_recipe_trains_a_band_network_that_loads_as_it_was(
    tiny: Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dataclasses

    from avgcli.audio import recipes

    bands = recipes.get_recipe("best-bands")
    assert bands.freq_pool == "bands" and recipes.get_recipe("best").freq_pool == "mean"
    assert dataclasses.replace(bands, name="best", freq_pool="mean") == recipes.RECIPES["best"]
    small = dataclasses.replace(bands, name="bands-small", members=1, epochs=2)
    monkeypatch.setitem(recipes.RECIPES, "bands-small", small)
    out = _train(tiny.root, "--recipe", "bands-small", "--out", "bands")
    clf = AudioClassifier.load(out["model_dir"])
    assert clf.model.cfg.freq_pool == "bands"
    assert clf.model.head.in_features == 8 * 16 * 8  # 64 mel bands / 8 after three blocks


@pytest.mark.parametrize("layers", [1, 2])
def test_padded_bigru_equals_packed_nn_gru(layers: int) -> None:
    """BiGRU on a padded batch gives the numbers of nn.GRU(bidirectional) on a packed one, and
    loads its state dict (older model folders)."""
    from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

    from avgcli.audio.model import BiGRU

    torch.manual_seed(0)
    ref = torch.nn.GRU(5, 7, num_layers=layers, batch_first=True, bidirectional=True)
    new = BiGRU(5, 7, layers, dropout=0.0)
    new.load_state_dict(ref.state_dict())
    lengths = torch.tensor([9, 4, 1, 6])
    x = torch.randn(4, 9, 5)
    mask = torch.arange(9)[None, :] < lengths[:, None]
    x = x * mask[:, :, None]
    out, h_n = ref(pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False))
    seq_ref, _ = pad_packed_sequence(out, batch_first=True, total_length=9)
    seq, last = new(x, lengths, mask)
    assert torch.allclose(seq, seq_ref, atol=1e-6)
    assert torch.allclose(last, torch.cat([h_n[-2], h_n[-1]], dim=1), atol=1e-6)
