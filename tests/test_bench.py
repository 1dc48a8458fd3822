"""The paper's system and ours side by side, and a 95 % interval beside every
figure. A tiny simulated data set with both recipes' models (sizes mean nothing; the tests
check the JSON shape, the pairing and the intervals)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.task.trace import read_trace

from .conftest import avg, copy_system

runner = CliRunner()


def _ordered(row: dict[str, Any], *keys: str) -> None:
    """``x_ci`` sits right after ``x`` and ``0 <= low <= x <= high <= 1`` (or both are null)."""
    names = list(row)
    for k in keys:
        assert names.index(f"{k}_ci") == names.index(k) + 1, (k, names)
        x, ci = row[k], row[f"{k}_ci"]
        if x is None:
            assert ci is None
            continue
        low, high = ci
        assert 0.0 <= low <= x <= high <= 1.0, (k, x, ci)


@pytest.fixture(scope="module")
def both(sim_system: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared tiny data set with both recipes' models (paper, best), copied."""
    return copy_system(sim_system, tmp_path_factory.mktemp("bench"))


class _Oracle:
    """A grounder that knows the true layout last seen (``seen["layout"]``)."""

    def __init__(self, seen: dict[str, Any]) -> None:
        self.seen = seen

    def ground(self, rgb: Any, depth: Any, text: str) -> Any:
        from .test_task import OracleGrounder

        return OracleGrounder(self.seen["layout"]).ground(rgb, depth, text)

    def from_scores(self, scores: Any, j: int, parsed: Any, depth: Any, rgb: Any = None) -> Any:
        # Table III reuses the grounding evaluation's scores; the oracle ignores them.
        return self.ground(None, depth, parsed.text)


def _oracle_grounding(monkeypatch: pytest.MonkeyPatch) -> None:
    """Table III with a grounder that knows the true layout (a one-epoch model finds nothing,
    and then no bottle is ever heard)."""
    from avgcli.grounding import infer, tables


    seen: dict[str, Any] = {}
    layout_from_objects = tables.layout_from_objects

    def spy(*args: Any) -> Any:
        seen["layout"] = layout_from_objects(*args)
        return seen["layout"]

    monkeypatch.setattr(tables, "layout_from_objects", spy)
    monkeypatch.setattr(infer.Grounder, "load", classmethod(lambda cls, d, m: _Oracle(seen)))


@pytest.mark.slow
def test_eval_offline_compare_pairs_the_systems(
    both: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from avgcli.drivers.replay import ReplayDriver

    _oracle_grounding(monkeypatch)
    # An independent record of what each run heard: per use_scene call (one per instruction
    # and system), the clips served per (bottle, action).
    runs: list[tuple[int, dict[tuple[str, str], list[str]]]] = []
    use_scene, perform = ReplayDriver.use_scene, ReplayDriver.perform

    def spy_use(self: ReplayDriver, rgb: Any, depth: Any, layout: Any, seed: int) -> None:
        runs.append((seed, {}))
        use_scene(self, rgb, depth, layout, seed)

    def spy_perform(self: ReplayDriver, action: Any) -> Any:
        clip = perform(self, action)
        runs[-1][1].setdefault((self._held.id, action.name), []).append(clip.meta["source"])
        return clip

    monkeypatch.setattr(ReplayDriver, "use_scene", spy_use)
    monkeypatch.setattr(ReplayDriver, "perform", spy_perform)
    out = avg(
        "eval-offline", "-d", str(both), "--compare", "--limit", "12", "--device", "auto",
        "--report", str(tmp_path / "rep"),
    )
    assert len(runs) == 2 * out["table3_compare"]["paired"]["instructions"]
    shared = 0
    for (seed_p, heard_p), (seed_o, heard_o) in zip(runs[0::2], runs[1::2], strict=True):
        assert seed_p == seed_o  # the same instruction, the same start
        for key in set(heard_p) & set(heard_o):
            k = min(len(heard_p[key]), len(heard_o[key]))
            assert heard_p[key][:k] == heard_o[key][:k]
            shared += 1
    assert shared > 0
    cmp = out["table3_compare"]
    assert "table3" not in out
    paper, ours = cmp["paper"], cmp["ours"]
    assert [r["scene"] for r in paper] == [r["scene"] for r in ours] and paper
    for p, o in zip(paper, ours, strict=True):
        assert p["n"] == o["n"] > 0 and p["tra"] == o["tra"]  # one grounding per instruction
        for row in (p, o):
            assert {"scene", "type", "tra", "ara", "otsr", "n", "actions_per_task"} <= set(row)
            _ordered(row, "tra", "ara", "otsr")
    assert [s["system"] for s in cmp["systems"]] == ["paper", "ours"]
    assert [s["model"] for s in cmp["systems"]] == ["audio-paper", "audio-best"]
    assert [s["method"] for s in cmp["systems"]] == ["vote", "fusion"]
    assert cmp["paired"]["shared_clips"] > 0 and cmp["paired"]["mismatched_clips"] == 0
    for g, p, o in zip(cmp["ours_minus_paper"], paper, ours, strict=True):
        assert g["scene"] == p["scene"] and g["n"] == p["n"]
        assert g["otsr"] == pytest.approx(o["otsr"] - p["otsr"], abs=1e-3)
        low, high = g["otsr_ci"]
        assert -1.0 <= low <= g["otsr"] <= high <= 1.0
    # Table I side by side and the grounding, each figure with its interval.
    for t in out["compare"].values():
        _ordered(t["average"], "all")
        for row in t["rows"].values():
            _ordered(row, "all")
    g = out["grounding"]
    for k, x in g["tra"].items():
        low, high = g["tra_ci"][k]
        assert low <= x <= high
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "paper, published" in md and "paper's system, this data set" in md and "| ours |" in md
    assert "NaN" not in (tmp_path / "rep" / "report.json").read_text()


@pytest.mark.slow
def test_run_task_compare_runs_the_three_systems_on_the_same_episodes(
    both: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from avgcli.drivers.sim import SimDriver
    from avgcli.grounding import infer


    seen: dict[str, Any] = {}
    capture = SimDriver.capture

    def spying_capture(self: SimDriver) -> Any:
        frame = capture(self)
        seen["layout"] = frame.layout
        return frame

    monkeypatch.setattr(SimDriver, "capture", spying_capture)
    monkeypatch.setattr(infer.Grounder, "load", classmethod(lambda cls, d, m: _Oracle(seen)))
    trace = tmp_path / "trace"
    out = avg(
        "run-task", "-d", str(both), "--scene", "1", "--episodes", "2", "--compare",
        "--trace", str(trace), "--report", str(tmp_path / "rep"),
    )
    rows = out["compare"]
    assert [r["system"] for r in rows] == ["paper", "no-audio", "ours"]
    assert [r["model"] for r in rows] == ["audio-paper", None, "audio-best"]
    for r in rows:
        assert r["episodes"] == 2 and set(r) >= {"otsr", "otsr_ci", "actions_per_task"}
        _ordered(r, "otsr")
    assert rows[1]["actions_per_task"] == 0.0
    gain = out["ours_minus_paper"]
    assert gain["episodes"] == 2
    assert gain["otsr"] == pytest.approx(rows[2]["otsr"] - rows[0]["otsr"], abs=1e-3)
    assert gain["otsr_ci"][0] <= gain["otsr"] <= gain["otsr_ci"][1]
    assert rows[0]["actions_per_task"] >= 4.0  # the paper's system hears all four actions
    begins = [s for s in read_trace(trace / "trace.jsonl") if s["step"] == "episode"]
    by_system: dict[str, list[str]] = {}
    for s in begins:
        by_system.setdefault(s["policy"], []).append(s["text"])
    assert set(by_system) == {"paper", "no-audio", "ours"}
    assert by_system["paper"] == by_system["no-audio"] == by_system["ours"]
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "paper, published (audio-visual)" in md and "45.4 %" in md


@pytest.mark.slow
def test_compare_names_the_missing_recipe(both: Path, tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["run-task", "-d", str(both), "--scene", "1", "-k", "1", "--compare",
              "--paper-model", "nope"],
    )
    assert r.exit_code == 2 and "--paper-model 'nope'" in r.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["eval-offline", "--paper-model", "x"], "goes with --compare"),
        (["eval-offline", "--bench-seed", "3"], "go with --bench"),
        (["eval-offline", "--bench", "--bench-scale", "0"], "at least 1"),
        (["eval-offline", "--shift-seed", "3"], "goes with --shift"),
        (["eval-offline", "--shift", "--audio-only"], "does not go with"),
        (["eval-offline", "--shift", "--scene", "1"], "does not go with"),
        (["eval-offline", "--shift", "--phrasings", "mine.tsv"], "run --phrasings separately"),
        (["run-task", "-k", "1", "--paper-model", "x"], "goes with --compare"),
    ],
)
def test_flags_that_need_another_are_refused(paper_ds: Any, args: list[str], needle: str) -> None:
    r = runner.invoke(app, [*args, "-d", str(paper_ds.root)])
    assert r.exit_code == 2 and needle in r.output, r.output


def test_replay_draws_by_bottle_and_action_not_by_call_order(paper_ds: Any) -> None:
    """Two policies that listen in another order hear the same clip of a bottle and action."""
    from avgcli.drivers.base import ActionSpec, Target
    from avgcli.drivers.replay import ReplayDriver
    from avgcli.layout import Layout

    avg("record", "-d", str(paper_ds.root), "--object", "pill", "--object", "oyster",
        "--takes", "5")
    avg("build-dataset", "-d", str(paper_ds.root))
    layout = Layout.from_json(
        {
            "scene_type": 1,
            "image_size": [8, 8],
            "objects": [
                {"id": "b0", "cls": "bottle", "box": [0, 0, 2, 2], "centre": [1, 1],
                 "position": [0, 0, 0], "contents": "pill"},
                {"id": "b1", "cls": "bottle", "box": [4, 4, 6, 6], "centre": [5, 5],
                 "position": [0.1, 0, 0], "contents": "oyster"},
            ],
        }
    )
    acts = {a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
            for a in paper_ds.manifest.actions}
    img, dep = np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32)

    def heard(order: list[tuple[str, str]]) -> dict[tuple[str, str], str]:
        d = ReplayDriver({"dataset": str(paper_ds.root), "split": "all"})
        d.use_scene(img, dep, layout, 11)
        got = {}
        for bottle, action in order:
            d.pick(Target(object_id=bottle))
            got[(bottle, action)] = d.perform(acts[action]).meta["source"]
            d.put_back()
        return got

    names = list(acts)
    forward = [(b, a) for b in ("b0", "b1") for a in names]
    backward = [(b, a) for b in ("b1", "b0") for a in reversed(names)][:5]
    one, two = heard(forward), heard(backward)
    assert all(two[k] == one[k] for k in two)


def test_replay_serves_the_same_samples_from_its_clip_cache(paper_ds: Any) -> None:
    """A clip heard again comes from memory: the samples equal a fresh decode, each call gets
    its own copy, and the cache stays within its budget (evicting the oldest)."""
    import soundfile as sf

    from avgcli.drivers.replay import ReplayDriver

    avg("record", "-d", str(paper_ds.root), "--object", "pill", "--takes", "3")
    rels = sorted({r for pool in ReplayDriver({"dataset": str(paper_ds.root), "split": "all"})
                   .pools().values() for r in pool})[:6]  # fmt: skip
    one = sf.read(paper_ds.path(rels[0]), dtype="float32")[0]
    budget = 2.5 * one.nbytes / 2**20  # room for two clips
    d = ReplayDriver({"dataset": str(paper_ds.root), "split": "all", "clip_cache_mb": budget})
    first, sr = d._decode(rels[0])
    first[:] = 0.0  # the caller's copy; the cache keeps its own
    again, sr2 = d._decode(rels[0])
    assert sr == sr2 and np.array_equal(again, one) and again.dtype == np.float32
    for rel in rels:
        samples, _ = d._decode(rel)
        assert np.array_equal(samples, sf.read(paper_ds.path(rel), dtype="float32")[0])
    assert len(d._cache) == 2 and list(d._cache) == rels[-2:]
    assert d._cache_bytes <= budget * 2**20
    off = ReplayDriver({"dataset": str(paper_ds.root), "split": "all", "clip_cache_mb": 0})
    assert np.array_equal(off._decode(rels[1])[0], d._decode(rels[1])[0]) and not off._cache


@pytest.mark.slow
def test_eval_offline_bench_is_a_larger_fresh_test_set(both: Path, tmp_path: Path) -> None:
    from avgcli.manifest.io import Dataset
    from avgcli.tables import read_table

    parent = Dataset.open(both)
    before = (len(parent.manifest.recordings), dict(parent.manifest.tables))
    args = ("eval-offline", "-d", str(both), "--compare", "--bench", "--bench-scale", "2",
            "--limit", "6", "--report", str(tmp_path / "rep"))
    out = avg(*args)
    b = out["bench"]
    assert b["scale"] == 2 and b["dataset"] == str(both / "bench")
    test_bottles = out["compare"]["paper"]["rows"]  # one test take per content here
    assert b["bottles"] == 2 * len(test_bottles)
    for t in b["compare"].values():
        _ordered(t["average"], "all")
    paper, ours = b["table3_compare"]["paper"], b["table3_compare"]["ours"]
    assert [r["n"] for r in paper] == [r["n"] for r in ours] and paper
    for row in (*paper, *ours):
        _ordered(row, "tra", "ara", "otsr")
    # The data set's own split is untouched; the bench scenes come from other seeds.
    after = Dataset.open(both)
    assert (len(after.manifest.recordings), dict(after.manifest.tables)) == before
    bench = Dataset.open(both / "bench")
    own = set(read_table(parent, "scenes").column("seed").to_pylist())
    new = read_table(bench, "scenes").column("seed").to_pylist()
    assert len(new) == 2 * sum(1 for r in parent.manifest.recordings
                               if r.kind == "scene" and r.split == "test")
    assert not own & set(new)
    assert bench.manifest.provenance.seed != parent.manifest.provenance.seed
    # A second run reuses the set; another scale is refused (before anything is evaluated)
    # until the folder is removed.
    stamp = (both / "bench" / "bench.json").stat().st_mtime_ns
    again = avg("eval-offline", "-d", str(both), "--audio-only", "--bench", "--bench-scale", "2")
    assert again["bench"]["seed"] == b["seed"] and again["bench"]["bottles"] == b["bottles"]
    assert (both / "bench" / "bench.json").stat().st_mtime_ns == stamp
    report = tmp_path / "refused"
    r = runner.invoke(app, [*args[:6], "4", "--report", str(report)])
    assert r.exit_code == 2 and "remove the folder" in r.output and not report.exists()
    r = runner.invoke(app, [*args, "--bench-seed", str(parent.manifest.provenance.seed)])
    assert r.exit_code == 2 and "the data set's own seed" in r.output


@pytest.mark.slow
def test_eval_offline_bench_seed_makes_a_second_set(both: Path) -> None:
    out = avg("eval-offline", "-d", str(both), "--audio-only", "--compare", "--bench",
              "--bench-scale", "1", "--bench-seed", "1234")
    assert out["bench"]["seed"] == 1234 and out["bench"]["dataset"] == str(both / "bench-seed1234")
    _ordered(out["bench"]["compare"]["best"]["average"], "all")
    assert "table3_compare" not in out["bench"]


@pytest.mark.slow
def test_eval_offline_shift_scores_grounding_on_the_shifted_look(
    both: Path, tmp_path: Path
) -> None:
    """The same grounding model on the test split and on fresh shifted-look test
    scenes, side by side with the drop, recorded once into DATASET/shift/."""
    import json

    from avgcli.manifest.io import Dataset

    out = avg("eval-offline", "-d", str(both), "--grounding-only", "--shift",
              "--report", str(tmp_path / "rep"))
    sh, own = out["shift"], out["grounding"]
    folder = Path(sh["dataset"])
    assert folder == both / "shift" and sh["render"] == "shift"
    shifted = Dataset.open(folder)
    own_ds = Dataset.open(both)
    test = [r for r in own_ds.manifest.recordings if r.kind == "scene" and r.split == "test"]
    assert len([r for r in shifted.manifest.recordings if r.kind == "scene"]) == len(test)
    assert sh["seed"] not in (own_ds.manifest.provenance.seed,)
    assert sh["unshifted"]["tra"] == own["tra"] and set(sh["tra"]) == set(own["tra"])
    for k, x in sh["tra"].items():
        assert sh["drop"][k] == pytest.approx(own["tra"][k] - x, abs=1e-3)
        low, high = sh["tra_ci"][k]
        assert low <= x <= high
    assert sh["drop_all"] == pytest.approx(own["tra_all"] - sh["tra_all"], abs=1e-3)
    # The scenes were drawn with the shifted style: look-alike cans among the objects.
    sidecars = list((folder / "raw" / "scenes").rglob("*.json"))
    assert sidecars and any('"can"' in p.read_text() for p in sidecars)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Grounding under a domain shift" in md and "TRA, shifted look" in md
    stamp = json.loads((folder / "bench.json").read_text())
    assert stamp["built"] and stamp["render"] == "shift"
    again = avg("eval-offline", "-d", str(both), "--grounding-only", "--shift",
                "--report", str(tmp_path / "rep2"))
    assert again["shift"]["tra"] == sh["tra"]  # the set is reused, not recorded anew


def test_shift_refuses_a_data_set_not_recorded_by_the_simulator(tmp_path: Path) -> None:
    from avgcli.manifest.io import load_manifest, save_manifest
    from avgcli.pipeline.init import run_init

    from .conftest import PAPER

    root = tmp_path / "cell"
    run_init(root, PAPER, seed=3)
    m = load_manifest(root)
    m.driver.name = "ur"
    save_manifest(root, m)
    r = runner.invoke(app, ["eval-offline", "-d", str(root), "--grounding-only", "--shift"])
    assert r.exit_code == 2 and "'ur' driver" in r.output and "Traceback" not in r.output
    assert not (root / "shift").exists()
