"""Every script in benchmarks/ runs end to end at tiny sizes, so that none can rot unnoticed.

A benchmark is run by hand and cited in the docs (the README's grounding latency comes from
``benchmarks/grounding.py``); nothing else runs it, so a change in the code it calls broke it
silently once (``TrainStep.forward() missing ... 'landmark'``). Here each one runs as a user
would run it, in a subprocess, with the flags that make it small; the numbers mean nothing.
A new script must be added to :data:`SCRIPTS`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks"

#: script -> its arguments at tiny size ({ds}: a tiny imported audio data set, {gds}: toy scenes
#: with a one-epoch grounding model, {tmp}: a folder).
SCRIPTS: dict[str, list[str]] = {
    "audio.py": ["--tiny"],
    "audio_misses.py": ["-d", "{sds}"],
    "audio_sessions.py": ["-d", "{sds}", "--json"],  # every bottle in exactly one session
    "calibrate_twin.py": ["--trials", "1", "--poses", "8", "--methods", "park"],
    "coco_ap_agreement.py": ["-d", "{gds}"],
    "decision_latency.py": ["-d", "{sds}", "--scene", "3", "--bottles", "2", "3",
                            "--episodes", "1"],
    "cost_growth.py": ["--work", "{tmp}/growth", "--scales", "1", "--tiny", "--json"],
    "coco_round_trip.py": ["-d", "{gds}", "--work", "{tmp}/round-trip"],
    "enrol_contents.py": ["-d", "{sds}", "--contents", "hawthorn", "--takes", "1",
                          "--epochs", "1"],
    "enrol_real.py": ["-d", "{ds}", "--folds", "3", "--epochs", "1", "--json"],
    "label_efficiency.py": ["-d", "{sds}", "--work", "{tmp}/le", "--ns", "0,1", "--steps", "2",
                            "--scratch-ns", "1", "--test-scale", "1", "--test-seed", "5"],
    "audio_recipes.py": ["--dataset", "{ds}", "--variant", "paper", "--seeds", "0", "--tiny"],
    "grounding.py": ["--tiny", "--json"],
    "grounding_misses.py": ["-d", "{gds}"],
    "record_speed.py": ["--takes", "1"],
    "ur_twin_vs_sim.py": ["-d", "{sds}", "--episodes", "1"],
    "sim_actions.py": ["--takes", "1"],
    "sim_cell_snr.py": ["--bottles", "1", "--contents", "hawthorn"],
    "sim_scenes_figure.py": ["--out", "{tmp}/sim_scenes.png"],
    "sim_spectrograms.py": ["--out", "{tmp}/sim_spectrograms.png"],
    "text_blind.py": ["-d", "{gds}"],
    "train_cost.py": ["--tiny", "--json"],
    "unknown_sounds.py": ["-d", "{sds}", "--contents", "hawthorn", "--epochs", "1"],
}


def test_every_benchmark_script_is_exercised() -> None:
    assert sorted(p.name for p in BENCH.glob("*.py")) == sorted(SCRIPTS)


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_benchmark_runs_at_tiny_size(script: str, tmp_path: Path) -> None:
    ds = ""
    if "{ds}" in " ".join(SCRIPTS[script]):
        from tests.test_audio_data import make_dataset

        ds = str(make_dataset(tmp_path, takes=4).root)
    if "{gds}" in " ".join(SCRIPTS[script]):
        ds = str(_toy_grounding(tmp_path / "gds"))
    if "{sds}" in " ".join(SCRIPTS[script]):
        ds = str(_tiny_system(tmp_path / "sds"))
    args = [a.format(ds=ds, gds=ds, sds=ds, tmp=tmp_path) for a in SCRIPTS[script]]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    r = subprocess.run(
        [sys.executable, str(BENCH / script), *args],
        cwd=tmp_path,  # a script that writes beside itself by mistake would show in the repo
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, f"{script} failed:\n{r.stdout}\n{r.stderr[-3000:]}"
    assert r.stdout.strip(), f"{script} printed nothing"
    if script == "grounding.py":
        out = json.loads(r.stdout)
        assert out["train_images_per_s"] > 0 and out["default_latency_ms"] > 0
    elif script == "cost_growth.py":
        out = json.loads(r.stdout)
        assert out["grounding_epochs"][0]["steps"] >= 1 and len(out["eval"]) == 3
        assert [e["instructions"] for e in out["eval"]][1:] == [
            2 * out["eval"][0]["instructions"], 4 * out["eval"][0]["instructions"]]
        assert all(t["one"] > 0 and t["two"] > 0 for t in out["torchrun"])
    elif script == "train_cost.py":
        out = json.loads(r.stdout)
        assert len(out["rows"]) == 8 and out["matmul_peak_gflops"] > 0
        strided, unstrided = out["rows"][1], out["rows"][2]  # the CNN as it trains, and before
        assert unstrided["network"].endswith("time stride 1")
        assert strided["gflop_per_step"] < unstrided["gflop_per_step"]
        stem2, coarse, stem1 = out["rows"][3:6]  # the grounding as it trains, coarse, before
        assert coarse["network"].endswith("(coarse epoch)") and stem1["network"].endswith(
            "stem stride 1")
        assert coarse["gflop_per_step"] < stem2["gflop_per_step"] < stem1["gflop_per_step"]
        for row in out["rows"]:
            assert row["step_s"] > 0 and row["gflop_per_step"] > 0 and row["top_ops"]
            assert {"forward", "backward", "optimiser", "data"} <= set(row["phases_s"])
    elif script == "audio_sessions.py":
        rows = json.loads(r.stdout)["rows"]
        assert rows and all(
            v["below"]["bottles"] + v["above"]["bottles"] == v["bottles"] >= 1
            and v["right"] == v["below"]["right"] + v["above"]["right"]
            for v in rows.values()
        )
    elif script.startswith("coco_"):
        out = json.loads(r.stdout)  # these print one JSON object
        assert isinstance(out, dict) and len(out) >= 2
    elif script == "calibrate_twin.py":
        assert "mm mean" in r.stdout and "park" in r.stdout  # its fixed-width table
    elif script.startswith("sim_") and "--out" in args:
        assert Path(args[args.index("--out") + 1]).stat().st_size > 0
    else:
        assert "|" in r.stdout or "x real time" in r.stdout  # its table


def _toy_grounding(folder: Path) -> Path:
    """Toy scenes of every type (train 4, val 1, test 2 each) and a one-epoch grounding model."""
    from avgcli.grounding.synthetic import write_toy_scenes
    from avgcli.grounding.tables import build_scene_tables
    from avgcli.manifest.io import Dataset
    from avgcli.manifest.paper import paper_manifest
    from avgcli.manifest.schema import SplitCounts
    from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

    ds = Dataset(folder, paper_manifest(seed=3))
    assert ds.manifest.instructions is not None
    for k in ds.manifest.instructions.counts:
        ds.manifest.instructions.counts[k] = SplitCounts(train=24, val=6, test=6)
    write_toy_scenes(ds, {"train": 4, "val": 1, "test": 2})
    build_scene_tables(ds)
    ds.save()
    run_train_grounding(
        TrainGroundingConfig(dataset=folder, epochs=1, seed=0, images_per_step=8)
    )
    return folder


def _tiny_system(folder: Path) -> Path:
    """A simulated data set with both audio recipes and a grounding model, each trained for
    one epoch: what ``run-task --compare`` needs."""
    from typer.testing import CliRunner

    from avgcli.cli.main import app
    from avgcli.pipeline.init import run_init

    run_init(folder, REPO / "datasets" / "paper", seed=3)
    runner = CliRunner()
    for args in (
        ["record", "--all", "--takes", "4"],
        ["record", "--scene", "1", "--count", "12"],
        ["record", "--scene", "3", "--count", "12"],
        ["build-dataset"],
        ["train-audio", "--recipe", "paper", "--epochs", "1", "--out", "audio-paper"],
        ["train-audio", "--recipe", "best", "--epochs", "1", "--members", "1",
         "--out", "audio-best"],
        ["train-grounding", "--epochs", "1"],
    ):
        r = runner.invoke(app, [*args, "-d", str(folder)])
        assert r.exit_code == 0, r.output
    return folder


def test_grounding_misses_judges_a_relational_instruction_by_the_relation_floor() -> None:
    """A referred bottle under the model's floor is "weak" only under the floor the selection
    applied: for a relational instruction that is the relation check's (RELATION_FLOOR)."""
    import importlib.util
    from types import SimpleNamespace

    import torch

    from avgcli.grounding.infer import RELATION_FLOOR

    spec = importlib.util.spec_from_file_location("grounding_misses", BENCH / "grounding_misses.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    misses = mod._Misses(min_detection=0.8, target_threshold=0.9)
    instr = SimpleNamespace(landmark=torch.tensor([-1, 2]))
    assert misses._floor(instr, 0) == 0.8 and misses._floor(instr, 1) == RELATION_FLOOR
    assert mod._Misses(0.3, 0.9)._floor(instr, 1) == 0.3  # a model floor under it holds
    assert misses._floor(SimpleNamespace(landmark=None), 0) == 0.8
