"""Rerun recordings: run-task --rrd, avg view of a saved trace, record --rrd,
eval-offline --rrd, checked with Rerun's own tools (``rerun rrd verify`` and its chunk reader);
and, without rerun-sdk, the flags' one-line error.

The tests that need rerun-sdk skip visibly without it (install '.[view]').
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.manifest.io import Dataset
from avgcli.task.trace import Trace, read_trace
from avgcli.view import draw
from avgcli.view import paths as P

from .helpers import cli_json, one_error_line

runner = CliRunner()
REASON = "install '.[view]'"


def need_rerun() -> Any:
    return pytest.importorskip("rerun", reason=REASON)


# -- without rerun: one line, exit 2, nothing run --------------------------------------------
def _fake_trace(folder: Path) -> Path:
    with Trace(folder, {"policies": ["no-audio"], "contents": ["a", "b"]}) as t:
        t.begin_episode(0, text="Find the bottle with the a.")
        t.step("capture", rgb=np.zeros((32, 32, 3), np.uint8), depth=np.ones((32, 32), np.float32))
    return folder


def test_without_rerun_the_flags_say_what_to_install(
    paper_ds: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import avgcli.view

    monkeypatch.setattr(avgcli.view, "rerun_available", lambda: False)
    rrd = tmp_path / "x.rrd"
    trace = _fake_trace(tmp_path / "trace")
    d = str(paper_ds.root)
    for args in (
        ["run-task", "-d", d, "--scene", "1", "--episodes", "1", "--rrd", str(rrd)],
        ["run-task", "-d", d, "--scene", "1", "--episodes", "1", "--view"],
        ["record", "-d", d, "-o", "pill", "-a", "yaw", "-n", "1", "--rrd", str(rrd)],
        ["eval-offline", "-d", d, "--grounding-only", "--rrd", str(rrd)],
        ["view", str(trace), "--rrd", str(rrd)],
    ):
        r = runner.invoke(app, args)
        assert r.exit_code == 2, (args, r.output)
        line = one_error_line(r.output)
        assert "rerun-sdk" in line and "pip install -e '.[view]'" in line
    assert not rrd.exists() and not (paper_ds.root / "traces").exists()
    assert not (paper_ds.root / "raw").exists()  # record ran nothing


def test_analytics_switched_off_before_import(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from avgcli.view import disable_rerun_analytics

    monkeypatch.delenv("CI", raising=False)
    monkeypatch.setenv("FORCE_RERUN_ANALYTICS", "1")
    disable_rerun_analytics()
    assert os.environ["CI"] == "1" and "FORCE_RERUN_ANALYTICS" not in os.environ


def test_a_failing_observer_never_stops_the_trace(tmp_path: Path) -> None:
    class Broken:
        def on_step(self, line: dict[str, Any], data: dict[str, Any]) -> None:
            if line["step"] == "capture":
                raise RuntimeError("viewer gone")

    with Trace(tmp_path / "t", {"x": 1}, observer=Broken()) as t:
        t.step("capture", rgb=np.zeros((4, 4, 3), np.uint8))
        t.step("pick", candidate=0)
    steps = [s["step"] for s in read_trace(tmp_path / "t" / "trace.jsonl")]
    assert steps == ["start", "capture", "view_error", "pick"]


# -- pictures ---------------------------------------------------------------------------------
def test_drawing_helpers_units_and_shapes() -> None:
    sr = 16000
    y = np.sin(2 * np.pi * 440 * np.arange(sr) / sr).astype(np.float32) * 0.5
    strip = draw.waveform_strip(y, sr, columns=100)
    assert strip.shape == (200, 2)
    assert strip[:, 0].max() == pytest.approx((1 - 1 / 100) * P.X_PER_S)
    assert -strip[:, 1].max() == pytest.approx(-0.5 * P.Y_PER_UNIT, abs=1.0)  # y down
    spec = draw.spectrogram_image(y, sr)
    assert spec.dtype == np.uint8 and spec.shape[0] == 64 and spec.shape[2] == 3
    bins = spec.astype(float).sum(axis=(1, 2))
    assert np.argmax(bins) > 32  # 440 Hz is a low band: bottom half (rows flipped)
    ov = draw.attention_overlay(np.eye(4), (32, 32))
    assert ov.shape == (32, 32, 4) and ov[..., 3].max() > 0 and ov[0, -1, 3] == 0
    wr = draw.series_strip([[0.0, 0.0], [0.5, 3.0], [1.0, 0.0]])
    assert wr[1].tolist() == [0.5 * P.X_PER_S, -P.Y_PER_UNIT]


def test_grounder_outputs_region_attention_and_every_detection(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from avgcli.grounding import infer, scores
    from avgcli.grounding.model import GroundingConfig, GroundingNet
    from avgcli.grounding.vocab import Vocab
    from avgcli.manifest.io import load_manifest

    from .conftest import PAPER

    torch.manual_seed(0)
    cfg = GroundingConfig(vocab_size=40, classes=["bottle", "bowl", "banana"],
                          anchors=[[8, 8], [16, 16]], image_size=64)  # fmt: skip
    net = GroundingNet(cfg).eval()
    boxes = torch.tensor([[4.0, 4, 20, 30], [30, 8, 44, 36], [10, 40, 40, 60]])
    fixed = (boxes, torch.tensor([0.9, 0.7, 0.8]), torch.tensor([0, 0, 1]))  # two bottles, a bowl
    monkeypatch.setattr(scores, "detect", lambda head, raw, **kw: [fixed] * raw.shape[0])
    text = "Find the bottle with the pill, put it in the red bowl."
    vocab = Vocab.build([text])
    img = torch.randint(0, 255, (1, 3, 64, 64), dtype=torch.uint8)
    sc = scores.score_scenes(net, vocab, img, [[text, "the bottle"]])[0]
    assert sc.attention is not None and len(sc.attention) == 2
    assert sc.attention[0].shape == (3, cfg.heads, 4, 4)  # 64 px / stride 16
    assert torch.allclose(sc.attention[0].sum((-2, -1)), torch.ones(3, cfg.heads), atol=1e-5)
    g = infer.Grounder(net, vocab, load_manifest(PAPER)).ground(img[0].permute(1, 2, 0).numpy(),
                                                                None, text)  # fmt: skip
    assert [d["cls"] for d in g.detections] == ["bottle", "bottle", "bowl"]
    assert all(0 <= d["target"] <= 1 for d in g.detections)
    for obj in [*g.candidates, g.destination]:
        assert obj is not None and obj.attention is not None and obj.attention.shape == (4, 4)
        assert obj.attention.sum() == pytest.approx(1.0, abs=1e-5)


# -- with rerun -------------------------------------------------------------------------------
def _summary(path: Path) -> dict[str, Any]:
    from avgcli.view.readback import summary, verify

    ok, out = verify(path)
    assert ok, out
    return summary(path)


def _avg(*args: str) -> dict[str, Any]:
    r = runner.invoke(app, [*args, "--json"])
    assert r.exit_code == 0, r.output
    return cli_json(r.stdout)


@pytest.fixture(scope="module")
def trained(sim_system: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shared tiny data set with tiny trained models, copied (rerun needed)."""
    need_rerun()
    from .conftest import copy_system

    return copy_system(sim_system, tmp_path_factory.mktemp("view"))


@pytest.fixture
def oracle(monkeypatch: pytest.MonkeyPatch) -> None:
    """A grounder that finds the sim's true bottles (a tiny model finds none), with a
    region attention map and the detections, as the real one gives them."""
    from avgcli.drivers.sim import SimDriver
    from avgcli.grounding import infer

    from .test_task import OracleGrounder

    seen: dict[str, Any] = {}
    capture = SimDriver.capture

    def spying_capture(self: SimDriver) -> Any:
        frame = capture(self)
        seen["layout"] = frame.layout
        return frame

    class Oracle:
        def ground(self, rgb: Any, depth: Any, text: str) -> Any:
            g = OracleGrounder(seen["layout"]).ground(rgb, depth, text)
            att = np.zeros((16, 16))
            att[4:8, 4:8] = 1 / 16
            objs = [*g.candidates, *([g.destination] if g.destination else [])]
            cands = [
                infer.GroundedObject(c.cls, c.box, c.centre, c.position, 0.9, att)
                for c in g.candidates
            ]
            dets = [{"cls": o.cls, "box": list(o.box), "score": 0.8, "target": 0.9,
                     "destination": 0.1} for o in objs]  # fmt: skip
            return infer.Grounding(g.parsed, cands, g.destination, dets)

    monkeypatch.setattr(SimDriver, "capture", spying_capture)
    monkeypatch.setattr(infer.Grounder, "load", classmethod(lambda cls, d, m: Oracle()))


def _rows(s: dict[str, Any], entity: str) -> int:
    return int(s.get("/" + entity, {}).get("rows", 0))


def _steps(s: dict[str, Any], entity: str) -> list[int]:
    return list(s.get("/" + entity, {}).get("times", {}).get(P.STEP, []))


@pytest.mark.slow
def test_run_task_rrd_holds_the_run_and_avg_view_rebuilds_it(
    trained: Path, oracle: None, tmp_path: Path
) -> None:
    live = tmp_path / "live.rrd"
    trace = tmp_path / "trace"
    out = _avg("run-task", "-d", str(trained), "--scene", "1", "--episodes", "2",
               "--policy", "active", "--trace", str(trace), "--rrd", str(live))  # fmt: skip
    assert out["episodes"] == 2
    steps = read_trace(trace / "trace.jsonl")
    index = {k: [i for i, s in enumerate(steps) if s["step"] == k] for k in
             ("capture", "ground", "perform", "classify", "pick", "result")}  # fmt: skip
    s = _summary(live)
    # one frame (and depth) per capture, on the capture's step of the timeline
    assert _steps(s, P.RGB) == index["capture"] and _steps(s, P.DEPTH) == index["capture"]
    assert len(index["capture"]) == 2 and index["perform"]
    # boxes with scores, the attention map, the picked bottle
    for e in (P.DETECTIONS, P.CANDIDATES, P.ATTENTION):
        assert "Boxes2D:labels" in s["/" + e]["components"] or e == P.ATTENTION
    assert "Image:buffer" in s["/" + P.ATTENTION]["components"]
    assert set(index["pick"]) <= set(_steps(s, P.TARGET))
    # one waveform and one spectrogram per clip; one posterior per clip, at the clip's step
    assert _steps(s, P.WAVEFORM) == index["perform"]
    assert _steps(s, P.SPECTROGRAM) == index["perform"]
    assert _steps(s, P.POSTERIOR) == index["perform"]
    contents = steps[0]["contents"]
    assert _steps(s, f"{P.POSTERIOR_BY}/{contents[0]}") == index["perform"]
    # the active policy: belief P(target) after each clip, EIG of the actions before each
    assert _steps(s, P.P_TARGET) == index["perform"]
    first = next(c for c in steps if c["step"] == "classify")
    assert first["gains"] and set(first["gains"][0]) == {"yaw", "roll", "pitch", "shake"}
    assert index["perform"][0] in _steps(s, f"{P.EIG}/yaw")
    # the decision, every step as text, success per episode; and the wall-time timeline
    assert set(index["classify"]) <= set(_steps(s, P.DECISION))
    assert _rows(s, P.EVENTS) == len(steps)
    assert _steps(s, P.SUCCESS) == index["result"]
    assert P.WALL_TIME in s["/" + P.RGB]["times"] and P.EPISODE in s["/" + P.RGB]["times"]
    assert s["/" + P.RGB]["times"][P.EPISODE] == [0, 1]

    # avg view: the saved trace -> the same entities at the same time points
    again = tmp_path / "again.rrd"
    v = _avg("view", str(trace), "--rrd", str(again))
    assert v["steps"]["perform"] == len(index["perform"])
    s2 = _summary(again)
    assert set(s2) == set(s)
    for e in s:
        assert s2[e]["rows"] == s[e]["rows"], e
        assert s2[e]["times"].get(P.STEP) == s[e]["times"].get(P.STEP), e


@pytest.mark.slow
def test_avg_view_of_a_no_audio_trace_and_default_file(trained: Path, tmp_path: Path) -> None:
    trace = tmp_path / "trace"
    _avg("run-task", "-d", str(trained), "--scene", "1", "--episodes", "1",
         "--policy", "no-audio", "--trace", str(trace))  # fmt: skip
    v = _avg("view", str(trace))
    assert v["rrd"] == str(trace / "trace.rrd")
    s = _summary(trace / "trace.rrd")
    assert _rows(s, P.RGB) == 1 and _rows(s, P.WAVEFORM) == 0 and _rows(s, P.POSTERIOR) == 0


@pytest.mark.slow
def test_eval_offline_rrd_right_and_wrong_scenes(trained: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "eval.rrd"
    out = _avg("eval-offline", "-d", str(trained), "--grounding-only", "--rrd", str(rrd))
    s = _summary(rrd)
    n = sum(out["grounding"]["n"].values())
    assert _rows(s, P.EVAL_TEXT) == n and _rows(s, P.EVAL_TRA) == n
    right = _rows(s, f"{P.EVAL_RIGHT}/predicted")
    wrong = _rows(s, f"{P.EVAL_WRONG}/predicted")
    assert right + wrong == n
    assert round(right / n, 4) == round(out["grounding"]["tra_all"], 4)
    assert _rows(s, f"{P.EVAL_WRONG}/truth") == wrong
    assert 1 <= _rows(s, f"{P.EVAL_WRONG}/image") + _rows(s, f"{P.EVAL_RIGHT}/image") <= n


def test_record_rrd_logs_each_take_with_the_wrist_speed(
    paper_ds: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    need_rerun()
    from avgcli.drivers.sim import SimDriver

    perform = SimDriver.perform

    def with_wrist(self: SimDriver, action: Any) -> Any:  # what the ur driver reports
        clip = perform(self, action)
        ts = np.linspace(0.0, 1.0, 11)
        wrist = [[float(t), float(3.0 * np.sin(np.pi * t))] for t in ts]
        meta = {**clip.meta, "motion_start": 0.1, "motion_end": 0.9, "wrist_speed": wrist}
        return dataclasses.replace(clip, meta=meta)

    monkeypatch.setattr(SimDriver, "perform", with_wrist)
    rrd = tmp_path / "rec.rrd"
    r = runner.invoke(app, ["record", "-d", str(paper_ds.root), "-o", "pill", "-a", "yaw",
                            "-a", "shake", "-n", "1", "--rrd", str(rrd)])  # fmt: skip
    assert r.exit_code == 0, r.output
    s = _summary(rrd)
    for e in (P.TAKE_WAVEFORM, P.TAKE_SPECTROGRAM, P.TAKE_WRIST, P.TAKE_MOTION, P.TAKE_PEAK):
        assert s["/" + e]["times"][P.TAKE] == [0, 1], e
    from rerun.chunk import RrdReader

    peaks = [
        v
        for ch in RrdReader(str(rrd)).store().stream()
        if str(ch.entity_path) == "/" + P.TAKE_PEAK
        for v in ch.to_record_batch().column("Scalars:scalars").to_pylist()
    ]
    assert [round(p[0], 3) for p in peaks] == [3.0, 3.0]  # rad/s, from the clip's meta


def test_avg_view_of_a_handmade_trace_with_attention_and_wrist_speed(tmp_path: Path) -> None:
    """A trace as any driver writes it (here by hand, as the ur driver would: clip meta with
    the wrist speed), converted by `avg view`: every line lands at its step."""
    need_rerun()
    contents = ["pill", "oyster"]
    att = np.zeros((16, 16))
    att[2:4, 2:4] = 0.25
    bottle = {"cls": "bottle", "box": [10, 10, 40, 60], "centre": [25, 35],
              "position": [0.1, 0.2, 0.0], "score": 0.9, "attention": att.tolist()}  # fmt: skip
    bowl = {**bottle, "cls": "bowl", "box": [100, 100, 160, 160], "attention": None}
    sr = 16000
    folder = tmp_path / "trace"
    with Trace(folder, {"policies": ["active"], "driver": "ur", "contents": contents}) as t:
        t.begin_episode(0, policy="active", text="Find the bottle with the pill.")
        t.step("capture", rgb=np.full((256, 256, 3), 90, np.uint8),
               depth=np.full((256, 256), 0.8, np.float32))  # fmt: skip
        t.step("ground", parsed={"type": "existence", "content": "pill"}, candidates=[bottle],
               destination=bowl, detections=[{"cls": "bottle", "box": bottle["box"],
               "score": 0.8, "target": 0.9, "destination": 0.1}])  # fmt: skip
        t.step("pick", candidate=0, pixel=[25, 35], position=[0.1, 0.2, 0.0])
        meta = {"motion_start": 0.2, "motion_end": 0.8,
                "wrist_speed": [[0.0, 0.0], [0.5, 3.1], [1.0, 0.0]]}  # fmt: skip
        for a in ("yaw", "shake"):
            t.clip(a, np.random.default_rng(0).normal(0, 0.1, sr).astype(np.float32), sr, meta)
        t.step("classify", candidate=0, decided="pill", is_target=True, actions=["yaw", "shake"],
               p_target=0.97, prior_target=0.5, posteriors=[[0.8, 0.2], [0.9, 0.1]],
               beliefs=[[0.8, 0.2], [0.97, 0.03]],
               gains=[{"yaw": 0.3, "shake": 0.2}, {"shake": 0.1}])  # fmt: skip
        t.step("place", candidate=0, pixel=[130, 130])
        t.step("result", policy="active", success=True, sound_actions=2, error=None)
    rrd = tmp_path / "h.rrd"
    v = _avg("view", str(folder), "--rrd", str(rrd))
    assert v["steps"]["perform"] == 2
    s = _summary(rrd)
    # start 0, episode 1, capture 2, ground 3, pick 4, perform 5 and 6, classify 7, place 8
    assert _steps(s, P.RGB) == [2] and _steps(s, P.DEPTH) == [2]
    assert _steps(s, P.ATTENTION) == [3, 4, 8]  # the best candidate, the picked one, the bowl
    assert _steps(s, P.CAMERA) == [1]  # the episode clears camera/ (recursively)
    assert _steps(s, P.WAVEFORM) == [5, 6] and _steps(s, P.WAVEFORM_WRIST) == [5, 6]
    assert _steps(s, P.WAVEFORM_MOTION) == [5, 6]
    assert _steps(s, P.POSTERIOR) == [5, 6] and _steps(s, f"{P.POSTERIOR_BY}/oyster") == [5, 6]
    assert _steps(s, P.P_TARGET) == [5, 6]
    assert _steps(s, f"{P.EIG}/yaw") == [5] and _steps(s, f"{P.EIG}/shake") == [5, 6]
    assert _steps(s, P.SUCCESS) == [9] and _rows(s, P.EVENTS) == 10
    from rerun.chunk import RrdReader

    p_target = [
        v[0]
        for ch in RrdReader(str(rrd)).store().stream()
        if str(ch.entity_path) == "/" + P.P_TARGET
        for v in ch.to_record_batch().column("Scalars:scalars").to_pylist()
    ]
    assert p_target == [0.8, 0.97]  # the belief in the referred contents (pill) after each clip


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--rrd", "run.txt"], "FILE.rrd"),
        (["--view", "--view-web"], "pick one"),
        (["--rrd", "no/such/dir/run.rrd"], "does not exist"),
    ],
)
def test_bad_view_flags_are_one_line_exit_2(
    paper_ds: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str],
    needle: str,
) -> None:  # fmt: skip
    need_rerun()
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["run-task", "-d", str(paper_ds.root), "--scene", "1",
                            "--episodes", "1", *args])  # fmt: skip
    assert r.exit_code == 2, r.output
    assert needle in one_error_line(r.output)
    assert not (paper_ds.root / "traces").exists()


def test_view_refuses_a_folder_without_a_trace(tmp_path: Path) -> None:
    r = runner.invoke(app, ["view", str(tmp_path)])
    assert r.exit_code == 2 and "trace.jsonl" in one_error_line(r.output)
    r = runner.invoke(app, ["view", str(tmp_path / "none")])
    assert r.exit_code == 2 and "no trace folder" in one_error_line(r.output)
