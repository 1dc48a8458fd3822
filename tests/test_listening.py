"""Listening that keeps going while unsure: calibration, the budget, repeated actions, the
confidence stop, and the scene rules of the task logic."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from avgcli.audio.calibration import (
    apply_temperature,
    fit_temperature,
    nll,
    reliability,
)
from avgcli.task.listen import ActiveListen, classification_prior

from .conftest import avg
from .test_task import ACTIONS, CLASSES, FakeClassifier, M, _episode

N = len(CLASSES)


def _clip(contents: str) -> np.ndarray:
    return np.full(10, (CLASSES.index(contents) + 1) / 100, np.float32)


def _active(**kw: Any) -> ActiveListen:
    eye = {a: np.eye(N) * 5 + 1 for a in ACTIONS}
    return ActiveListen(FakeClassifier(), list(ACTIONS), 16000, eye, **kw)


# -- calibration ----------------------------------------------------------------------------
def test_temperature_is_recovered_from_clips_drawn_at_a_known_one() -> None:
    rng = np.random.default_rng(0)
    logits = rng.normal(0, 3, size=(4000, 6))
    true_t = 2.0
    p_true = apply_temperature(np.exp(logits) / np.exp(logits).sum(1, keepdims=True), true_t)
    labels = np.array([rng.choice(6, p=p) for p in p_true])
    # the "model" says softmax(logits): over-confident by a factor 2 in log space
    model = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    t = fit_temperature(model, labels)
    assert t == pytest.approx(true_t, rel=0.08)
    assert nll(model, labels, t) < nll(model, labels, 1.0)
    # calibration never moves the arg-max
    assert (apply_temperature(model, t).argmax(1) == model.argmax(1)).all()
    before, after = reliability(model, labels), reliability(apply_temperature(model, t), labels)
    assert after.ece < before.ece and after.ece < 0.03


def test_reliability_bins_and_ece_by_hand() -> None:
    post = np.array([[0.95, 0.05], [0.95, 0.05], [0.55, 0.45], [0.55, 0.45]])
    labels = np.array([0, 1, 0, 0])
    r = reliability(post, labels, bins=10)
    assert r.count[9] == 2 and r.count[5] == 2 and sum(r.count) == 4
    assert r.accuracy[9] == 0.5 and r.accuracy[5] == 1.0
    # ECE = 0.5 |0.5 - 0.95| + 0.5 |1 - 0.55|
    assert r.ece == pytest.approx(0.5 * 0.45 + 0.5 * 0.45)
    assert fit_temperature(post[:1], labels[:1]) == 1.0  # nothing to fit on one clip


# -- the budget, repeats and the confidence stop --------------------------------------------
def test_without_a_larger_budget_no_action_is_repeated() -> None:
    seq = iter(["pill", "hawthorn"] * 10)  # clips that contradict each other: never sure
    act = _active(threshold=0.9999)
    heard = act.listen(lambda a: _clip(next(seq)), "pill", prior_target=0.5)
    assert sorted(heard.actions) == sorted(ACTIONS)  # the four, each once


def test_a_larger_budget_repeats_actions_up_to_its_share() -> None:
    """Clips that contradict each other keep the policy unsure: it spends the whole budget,
    no action more than ceil(N / 4) times."""
    seq = iter(["pill", "hawthorn"] * 10)
    act = _active(threshold=0.9999, max_actions=7)
    heard = act.listen(lambda a: _clip(next(seq)), "pill", prior_target=0.5)
    assert len(heard.actions) == 7
    assert max(heard.actions.count(a) for a in ACTIONS) == 2  # ceil(7 / 4)
    assert len(heard.beliefs) == 7 == len(heard.posteriors)


def test_the_confidence_stop_ends_listening_once_sure() -> None:
    lax, strict = _active(threshold=0.8, max_actions=8), _active(threshold=0.999, max_actions=8)
    a = lax.listen(lambda x: _clip("pill"), "pill", prior_target=0.5)
    b = strict.listen(lambda x: _clip("pill"), "pill", prior_target=0.5)
    assert len(a.actions) < len(b.actions) <= 8
    assert a.p_target is not None and a.p_target >= 0.8
    assert b.p_target is not None and b.p_target >= 0.999 and b.is_target


def test_a_calibration_temperature_scales_the_belief_update() -> None:
    """T < 1 sharpens the posterior (an under-confident model), so fewer clips are needed."""
    sharp = _active(threshold=0.99, max_actions=8, temperature=0.5)
    plain = _active(threshold=0.99, max_actions=8)
    a = sharp.listen(lambda x: _clip("pill"), "pill", prior_target=0.5)
    b = plain.listen(lambda x: _clip("pill"), "pill", prior_target=0.5)
    assert len(a.actions) < len(b.actions)
    post = np.array([0.6, 0.3, 0.1])
    assert sharp.calibrated(post) == pytest.approx(apply_temperature(post[None], 0.5)[0])


@pytest.mark.parametrize(
    "kw", [{"threshold": 1.0}, {"threshold": 0.4}, {"max_actions": 0}, {"temperature": 0.0}]
)
def test_settings_no_policy_can_use_are_refused(kw: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        _active(**kw)


# -- scene rules ----------------------------------------------------------------------------
class Confused(FakeClassifier):
    """Hears every clip of ``contents`` mostly as ``heard_as`` (posterior ``weight`` against
    0.2 for the truth): a model that rejects the one holder."""

    def __init__(self, contents: str, heard_as: str, weight: float) -> None:
        super().__init__()
        self.k, self.j, self.weight = CLASSES.index(contents), CLASSES.index(heard_as), weight

    def predict_proba(self, clips: list[np.ndarray], sample_rate: int) -> np.ndarray:
        out = super().predict_proba(clips, sample_rate)
        for i, c in enumerate(clips):
            if round(float(c.mean()) * 100) - 1 == self.k:
                out[i] = 0.01
                out[i, self.j], out[i, self.k] = self.weight, 0.2
                out[i] /= out[i].sum()
        return out


def test_classification_prior_presupposes_at_least_one_holder() -> None:
    q = 1 / 12
    first = classification_prior([], 5, 12)
    assert first == pytest.approx(q / (1 - (1 - q) ** 5))  # about 0.24, not 1/12
    # confident rejections move the share to the bottles left; the last is nearly certain
    ruled_out = classification_prior([1e-4] * 4, 1, 12)
    assert first < classification_prior([1e-4], 4, 12) < ruled_out and ruled_out > 0.99
    # a bottle heard to hold it already satisfies the premise: the rest fall back towards q
    assert classification_prior([1e4], 4, 12) == pytest.approx(q, rel=0.01)


def test_every_bottle_rejected_the_most_likely_goes_to_the_bowl() -> None:
    """Existence: a model that never hears the hawthorn rejects all three bottles; the scene
    rule picks the one whose clips spoke most for it again and places it; without the rules
    the episode ends with none_found."""
    text = "Find the bottle with the hawthorn, put it in the green bowl."

    conf = {a: np.eye(N) * 5 + 1 for a in ACTIONS}
    deaf = Confused("hawthorn", "pill", 0.5)  # the holder sounds half like pill
    with_rules = ActiveListen(deaf, list(ACTIONS), 16000, conf, threshold=0.97)
    ep, cell = _episode(["pill", "hawthorn", "oyster"], text, with_rules)
    assert ep.fallback == 1 and ep.placed == ["bottle_1"] and not ep.none_found
    assert cell.log.count("pick") == 4  # three heard, the most likely picked again
    assert cell.world.get("bottle_1").in_bowl == "bowl_0"
    without = ActiveListen(deaf, list(ACTIONS), 16000, conf, threshold=0.97, scene_rules=False)
    ep2, _ = _episode(["pill", "hawthorn", "oyster"], text, without)
    assert ep2.fallback is None and ep2.none_found and ep2.placed == []


def test_classification_with_every_bottle_rejected_places_the_most_likely() -> None:
    """"Find all the pills": a model that hears the one pill bottle as half tablet rejects
    every bottle; at least one holds pills, so the most likely one goes to the bowl."""
    text = f"Find all the {M.content('pill').plural} and put them in the green bowl."

    conf = {a: np.eye(N) * 5 + 1 for a in ACTIONS}
    act = ActiveListen(Confused("pill", "tablet", 0.6), list(ACTIONS), 16000, conf, threshold=0.97)
    ep, cell = _episode(["oyster", "pill", "hawthorn"], text, act)
    assert ep.type == "classification"
    assert cell.world.get("bottle_1").in_bowl == "bowl_0"
    assert ep.fallback == 1 and ep.placed == ["bottle_1"] and not ep.none_found
    off = ActiveListen(Confused("pill", "tablet", 0.6), list(ACTIONS), 16000, conf, threshold=0.97,
                       scene_rules=False)  # fmt: skip
    ep2, _ = _episode(["oyster", "pill", "hawthorn"], text, off)
    assert ep2.fallback is None and ep2.none_found and ep2.placed == []


def test_classification_uses_the_at_least_one_prior() -> None:
    text = f"Find all the {M.content('pill').display} and put them in the green bowl."
    act = _active(threshold=0.97, max_actions=8)
    ep, _ = _episode(["pill", "tablet", "pill", "oyster"], text, act)
    assert ep.type == "classification"
    assert sorted(ep.placed) == ["bottle_0", "bottle_2"]
    priors = [ex.heard.prior_target for ex in ep.examined]
    assert priors[0] == pytest.approx(classification_prior([], 4, N))
    off = _active(threshold=0.97, max_actions=8, scene_rules=False)
    ep2, _ = _episode(["pill", "tablet", "pill", "oyster"], text, off)
    assert ep2.examined[0].heard.prior_target == pytest.approx(1 / N)


def test_an_exploratory_question_starts_even() -> None:
    from avgcli.drivers.base import Driver
    from avgcli.grounding.infer import GroundedObject, Grounding
    from avgcli.grounding.parse import parse_instruction
    from avgcli.task.episode import run_episode

    from .test_task import FakeCell, table

    text = f"Is there {M.content('pill').display} in the bottle on the banana?"
    parsed = parse_instruction(text, M)
    assert parsed.type == "exploratory"
    lay = table(["pill"])
    b = lay.get("bottle_0")

    class OneBottle:
        def ground(self, rgb: np.ndarray, depth: np.ndarray, text: str) -> Grounding:
            return Grounding(parsed, [GroundedObject("bottle", b.box, b.centre, b.position, 1.0)],
                             None)  # fmt: skip

    cell: Driver = FakeCell(lay)
    cell.connect()
    for rules, prior in ((True, 0.5), (False, 1 / N)):
        act = _active(threshold=0.97, max_actions=8, scene_rules=rules)
        ep = run_episode(cell, OneBottle(), act, ACTIONS, text, np.random.default_rng(0))
        assert ep.examined[0].heard.prior_target == pytest.approx(prior)
        assert ep.answer is True


# -- offline: a repeated action hears another recording -------------------------------------
def test_replay_serves_unheard_clips_for_a_repeated_action(paper_ds: Any) -> None:
    from avgcli.drivers.base import ActionSpec, Target
    from avgcli.drivers.replay import ReplayDriver
    from avgcli.layout import Layout
    from avgcli.seeding import stable_seed

    avg("record", "-d", str(paper_ds.root), "--object", "pill", "--takes", "3")
    avg("build-dataset", "-d", str(paper_ds.root))
    layout = Layout.from_json(
        {"scene_type": 1, "image_size": [8, 8], "objects": [
            {"id": "b0", "cls": "bottle", "box": [0, 0, 2, 2], "centre": [1, 1],
             "position": [0, 0, 0], "contents": "pill"}]}
    )  # fmt: skip
    shake = next(a for a in paper_ds.manifest.actions if a.name == "shake")
    spec = ActionSpec(shake.name, shake.angular_velocity, shake.angular_acceleration, 0.1)
    d = ReplayDriver({"dataset": str(paper_ds.root), "split": "all"})
    d.use_scene(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32), layout, 5)
    d.pick(Target(object_id="b0"))
    clips = [d.perform(spec).meta for _ in range(4)]
    pool = d.pools()[("pill", "shake")]
    assert len(pool) == 3
    assert len({c["source"] for c in clips[:3]}) == 3  # the pool heard once each
    assert [c["replayed"] for c in clips] == [False, False, False, True]
    # the first draw is the one a policy that never repeats hears (unchanged protocol)
    first = pool[int(np.random.default_rng(stable_seed(5, "b0", "shake", 0)).integers(3))]
    assert clips[0]["source"] == first


# -- the cached validation view ---------------------------------------------------------------
def test_validation_cache_holds_posteriors_and_the_temperature(sim_system: Path,
                                                               tmp_path: Path) -> None:
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.systems import latest_of_recipe
    from avgcli.task.confusions import CACHE, load_validation

    from .conftest import copy_system

    root = copy_system(sim_system, tmp_path)
    ds = Dataset.open(root)
    found = latest_of_recipe(ds, "best")
    assert found is not None
    folder = found[1]
    (folder / CACHE).unlink(missing_ok=True)
    view = load_validation(folder, ds)
    cached = json.loads((folder / CACHE).read_text())
    assert cached["temperature"] == view.temperature() > 0
    assert set(cached["posteriors"]) == set(ds.manifest.action_names)
    # an older cache (confusions only) is computed again, not trusted
    del cached["posteriors"]
    (folder / CACHE).write_text(json.dumps(cached))
    again = load_validation(folder, ds)
    assert again.temperature() == view.temperature()
    assert "posteriors" in json.loads((folder / CACHE).read_text())


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--confidence", "1.5"], "--confidence 1.5 is not in (0.5, 1)"),
     (["--max-actions", "0"], "--max-actions 0 is not in 1..32")],
)  # fmt: skip
def test_run_task_refuses_listening_settings_in_one_line(
    sim_system: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    from typer.testing import CliRunner

    from avgcli.cli.main import app

    from .conftest import copy_system

    root = copy_system(sim_system, tmp_path)
    r = CliRunner().invoke(app, ["run-task", "-d", str(root), "--scene", "1", "-k", "1", *args])
    assert r.exit_code != 0 and needle in r.output, r.output
    assert "Traceback" not in r.output


def test_eval_offline_compare_reports_listening_and_calibration(sim_system: Path,
                                                                tmp_path: Path) -> None:
    from .conftest import copy_system

    root = copy_system(sim_system, tmp_path)
    rep = tmp_path / "rep"
    out = avg("eval-offline", "-d", str(root), "--audio-only", "--compare", "--report", str(rep),
              "--confidence", "0.99", "--max-actions", "6")  # fmt: skip
    lis = out["listening"]
    assert lis["temperature"] > 0 and lis["bottles"] > 0
    assert {"val", "test"} <= set(lis["reliability"])
    for part in lis["reliability"].values():
        assert 0 <= part["raw"]["ece"] <= 1 and 0 <= part["calibrated"]["ece"] <= 1
    labels = [r["policy"] for r in lis["curve"]]
    assert labels[0] == "paper's system" and any(lab.startswith("sweep") for lab in labels)
    paper = lis["curve"][0]
    assert paper["actions_per_bottle"] == 4.0  # the paper's policy: all four, every bottle
    ours = next(r for r in lis["curve"] if r["policy"].startswith("ours ("))
    assert ours["confidence"] == 0.99 and ours["max_actions"] == 6
    assert all(0 <= r["accuracy"] <= 1 and r["actions_per_bottle"] <= 6 for r in lis["curve"])
    for png in ("listening_curve.png", "reliability.png"):
        assert (rep / png).stat().st_size > 0
    assert "Listening" in (rep / "report.md").read_text()


def test_ours_takes_the_active_best_model_and_never_a_held_out_one(sim_system: Path,
                                                                   tmp_path: Path) -> None:
    """A benchmark that trains 'best' models beside the demo's (a hold-out one, a smaller full
    one) must not change which model 'ours' listens with."""
    import shutil
    from datetime import UTC, datetime, timedelta

    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.systems import latest_of_recipe, pick_system

    from .conftest import copy_system

    root = copy_system(sim_system, tmp_path)
    ds = Dataset.open(root)
    key, folder = latest_of_recipe(ds, "best") or ("", Path())
    assert ds.manifest.active_models["audio"] == key
    entry = ds.manifest.models[key]
    later = datetime.now(UTC) + timedelta(hours=1)
    for name, held_out in (("audio-small", None), ("audio-unknown-x", "x")):
        shutil.copytree(folder, root / "models" / name)
        if held_out:
            cfg = json.loads((root / "models" / name / "config.json").read_text())
            (root / "models" / name / "config.json").write_text(
                json.dumps({**cfg, "held_out": held_out}))
        with ds.transaction() as m:
            m.models[name] = entry.model_copy(update={"path": f"models/{name}", "created": later})
        later += timedelta(hours=1)
    ds = Dataset.open(root)
    assert latest_of_recipe(ds, "best") == (key, folder)  # the active one, though older
    assert pick_system(ds, "ours", None, "--model").chosen_by == "active 'best' model"
    with ds.transaction() as m:  # another recipe active: the newest best, never the hold-out
        m.active_models["audio"] = next(k for k in m.models if k.startswith("audio-paper"))
    ds = Dataset.open(root)
    found = latest_of_recipe(ds, "best")
    assert found is not None and found[0] == "audio-small"
