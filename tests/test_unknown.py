"""'I don't know this sound': the open-set score, its threshold, hold-out training and
evaluation, and the task putting an unknown bottle back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from avgcli.audio.unknown import Bank, UnknownRule, agreement, auroc, fit_rule, penultimate
from avgcli.cli.main import app
from avgcli.manifest.io import Dataset
from avgcli.task.listen import ActiveListen

from .helpers import cli_json, one_error_line
from .test_audio_data import make_dataset
from .test_task import ACTIONS, CLASSES, FakeClassifier, _episode

runner = CliRunner()
N = len(CLASSES)


# -- the score and the threshold ------------------------------------------------------------
def test_nearness_is_the_cosine_to_the_nearest_training_clip_of_the_same_action() -> None:
    z = np.eye(3)  # three training clips: two of action 0, one of action 1
    bank = Bank(z, np.array([0, 0, 1]))
    q = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    sim = bank.similarity(q, np.array([0, 0, 1]))
    assert sim.tolist() == [1.0, 0.0, 1.0]  # the third clip's twin is of its own action
    assert bank.similarity(q[:1], np.array([5])).tolist() == [-1.0]  # an action it never heard
    back = Bank.from_tensors(bank.to_tensors())
    assert np.allclose(back.z, z) and back.actions.tolist() == [0, 0, 1]
    # the features are the output layer's input, unit length, one block per ensemble member
    net = torch.nn.Sequential()
    net.head = torch.nn.Linear(4, 2)  # type: ignore[assignment]
    net.forward = lambda x, lengths: net.head(x * 2)  # type: ignore[method-assign]
    zz = penultimate(net, torch.tensor([[3.0, 0.0, 4.0, 0.0]]), torch.tensor([1]))
    assert torch.allclose(zz, torch.tensor([[0.6, 0.0, 0.8, 0.0]], dtype=torch.float64))
    agree = np.full((4, 3), 0.05)
    agree[:, 0] = 0.9
    assert agreement(agree, "fusion") == pytest.approx(np.log(0.9))


def test_threshold_is_the_rate_quantile_of_known_validation_bottles() -> None:
    scores = -np.arange(100) / 10.0  # 0, -0.1, ..., -9.9
    rule = fit_rule(scores, rate=0.05)
    assert rule.val_called_unknown == pytest.approx(0.05) and rule.n_val == 100
    assert -9.5 < rule.threshold < -9.4  # between the 5th and 6th lowest
    assert UnknownRule.from_json(json.loads(json.dumps(rule.to_json()))) == rule
    assert fit_rule(scores, 0.05, ("yaw", "roll")).actions == ("yaw", "roll")
    # nothing to fit on: accept every bottle; rate 0: below the lowest score
    assert fit_rule([], 0.05).threshold == -np.inf
    assert fit_rule(scores, 0.0).threshold < scores.min()


def test_auroc_counts_unknown_below_known_and_ties_half() -> None:
    assert auroc([0.0, -1.0], [-2.0, -3.0]) == 1.0
    assert auroc([-2.0], [-1.0]) == 0.0
    assert auroc([-1.0], [-1.0]) == 0.5
    assert auroc([], [-1.0]) is None


# -- hold-out training and evaluation --------------------------------------------------------
@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return make_dataset(tmp_path_factory.mktemp("tiny-unknown"), takes=6)


def _avg(*args: str, code: int = 0) -> tuple[int, str]:
    r = runner.invoke(app, list(args))
    assert r.exit_code == code, r.output
    return r.exit_code, r.output


def test_hold_out_trains_without_the_contents_and_eval_reports_unknown(
    tiny: Dataset, tmp_path: Path
) -> None:
    d = str(tiny.root)
    _, out = _avg("train-audio", "-d", d, "--recipe", "paper", "--epochs", "8", "--json")
    full = cli_json(out)
    assert full["unknown"]["score"] == "nearest" and full["unknown"]["n_val"] > 0
    assert (Path(full["model_dir"]) / "unknown.pt").is_file()
    active = Dataset.open(tiny.root).manifest.active_models["audio"]
    _, out = _avg(
        "train-audio", "-d", d, "--recipe", "paper", "--epochs", "8", "--hold-out", "rice",
        "--json",
    )  # fmt: skip
    held = cli_json(out)
    assert held["held_out"] == "rice" and held["model_dir"].endswith("-without-rice")
    cfg = json.loads((Path(held["model_dir"]) / "config.json").read_text())
    assert cfg["classes"] == ["beads", "nails"] and cfg["held_out"] == "rice"
    assert cfg["unknown"]["threshold"] == held["unknown"]["threshold"]
    # a model that does not know every contents never becomes the active one
    assert Dataset.open(tiny.root).manifest.active_models["audio"] == active

    name = Path(held["model_dir"]).name
    _, out = _avg(
        "eval-offline", "-d", d, "--audio-only", "--hold-out", "rice", "--model", name,
        "--report", str(tmp_path / "rep"), "--json",
    )  # fmt: skip
    u = cli_json(out)["unknown"]
    assert u["held_out"] == "rice" and u["held_out_bottles"] > 0 and u["known_bottles"] > 0
    for k in ("held_out_called_unknown", "known_called_unknown", "auroc"):
        assert 0.0 <= u[k] <= 1.0
    assert set(cli_json(out)["table1"]["rows"]) == {"beads", "nails"}
    assert "Unknown sounds" in (tmp_path / "rep" / "report.md").read_text()
    # the full model reports how often it refuses known bottles
    _, out = _avg("eval-offline", "-d", d, "--audio-only", "--json")
    assert "held_out" not in cli_json(out)["unknown"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["train-audio", "--hold-out", "rise"], "did you mean 'rice'"),
        (["train-audio", "--unknown-rate", "0.7"], "--unknown-rate"),
        (["eval-offline", "--hold-out", "rice"], "goes with --audio-only"),
        (["eval-offline", "--audio-only", "--compare", "--hold-out", "rice"], "--compare"),
    ],
)
def test_hold_out_refusals(tiny: Dataset, args: list[str], needle: str) -> None:
    r = runner.invoke(app, [args[0], "-d", str(tiny.root), *args[1:]])
    assert r.exit_code != 0
    assert needle in one_error_line(r.output)


def test_hold_out_of_a_model_trained_on_everything_is_refused(tiny: Dataset) -> None:
    d = str(tiny.root)
    _avg("train-audio", "-d", d, "--recipe", "paper", "--epochs", "1", "--out", "everything")
    args = ["eval-offline", "-d", d, "--audio-only", "--hold-out", "rice"]
    r = runner.invoke(app, [*args, "--model", "everything"])
    assert r.exit_code != 0
    assert "trained every contents" in one_error_line(r.output)


# -- the task --------------------------------------------------------------------------------
def test_an_unknown_sound_is_put_back_and_said_while_known_ones_are_placed() -> None:
    text = "Find the bottle with the hawthorn, put it in the green bowl."
    conf = {a: np.eye(N) * 5 + 1 for a in ACTIONS}
    def rule(clips: list[np.ndarray], actions: list[str]) -> bool:
        """The hawthorn filling is one the model never heard."""
        assert len(clips) == len(actions) >= 1
        return bool(round(float(clips[0].mean()) * 100) - 1 == CLASSES.index("hawthorn"))

    act = ActiveListen(
        FakeClassifier(), list(ACTIONS), 16000, conf, threshold=0.97, max_actions=8,
        unknown=rule,
    )  # fmt: skip
    ep, cell = _episode(["pill", "hawthorn", "oyster"], text, act)
    assert ep.unknown == [1] and ep.placed == [] and not ep.success
    assert ep.examined[1].heard.decided == "unknown" and ep.examined[1].heard.unknown
    assert len(ep.examined[1].heard.actions) == 8  # a doubtful sound listens to the budget
    assert cell.world.get("bottle_1").in_bowl is None  # never placed, not even as fall-back
    assert ep.fallback is None
    # without the rule the same bottle is taken
    plain = ActiveListen(FakeClassifier(), list(ACTIONS), 16000, conf, threshold=0.97)
    ep2, _ = _episode(["pill", "hawthorn", "oyster"], text, plain)
    assert ep2.placed == ["bottle_1"] and ep2.unknown == []
    # a known holder passes the rule and is placed after the usual few actions
    ok = ActiveListen(FakeClassifier(), list(ACTIONS), 16000, conf, threshold=0.97, unknown=rule)
    ep3, _ = _episode(["oyster", "pill"], text.replace("hawthorn", "pill"), ok)
    assert ep3.placed == ["bottle_1"] and ep3.unknown == []
    assert len(ep3.examined[1].heard.actions) < 8
