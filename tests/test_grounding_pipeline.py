"""Tables, training (checkpoint, resume, DDP), evaluation and the Grounder API on toy scenes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from avgcli.errors import UsageError
from avgcli.grounding.evaluate import evaluate_grounding
from avgcli.grounding.infer import Grounder
from avgcli.grounding.synthetic import write_toy_scenes
from avgcli.grounding.tables import build_scene_tables
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest
from avgcli.manifest.schema import SplitCounts
from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    folder = tmp_path_factory.mktemp("toy")
    ds = Dataset(folder, paper_manifest(seed=3))
    assert ds.manifest.instructions is not None
    for k in ds.manifest.instructions.counts:
        ds.manifest.instructions.counts[k] = SplitCounts(train=24, val=6, test=6)
    write_toy_scenes(ds, {"train": 4, "val": 1, "test": 1})
    build_scene_tables(ds)
    ds.save()
    return Dataset.open(folder)


@pytest.fixture(scope="module")
def trained(toy: Dataset) -> dict:
    cfg = TrainGroundingConfig(dataset=toy.root, epochs=1, seed=0, images_per_step=8)
    return run_train_grounding(cfg)


def test_tables(toy: Dataset) -> None:
    scenes = pq.read_table(toy.path(toy.manifest.tables["scenes"].path))
    instr = pq.read_table(toy.path(toy.manifest.tables["instructions"].path))
    assert scenes.num_rows == 36
    assert str(scenes.schema.field("image").type) == "struct<bytes: binary, path: string>"
    feats = json.loads(scenes.schema.metadata[b"huggingface"])["info"]["features"]
    assert feats["image"] == {"_type": "Image"} and feats["depth"] == {"_type": "Image"}
    rows = instr.to_pylist()
    split_of = {r["scene_id"]: r["split"] for r in scenes.to_pylist()}
    counts: dict[tuple[str, str], int] = {}
    for r in rows:
        counts[r["type"], r["split"]] = counts.get((r["type"], r["split"]), 0) + 1
        assert r["split"] == split_of[r["scene_id"]]  # grouped by scene
        if r["split"] == "train":
            assert not r["heldout"]
    assert counts["existence", "train"] == 24 and counts["classification", "test"] == 6


def test_train_outputs_and_manifest(toy: Dataset, trained: dict) -> None:
    assert set(trained) >= {"model_dir", "val_tra", "train_seconds"}
    assert 0.0 <= trained["val_tra"] <= 1.0
    low, high = trained["val_tra_ci"]
    assert 0.0 <= low <= trained["val_tra"] <= high <= 1.0
    folder = Path(trained["model_dir"])
    for name in ("weights.pt", "config.json", "vocab.json", "checkpoint.pt"):
        assert (folder / name).is_file()
    m = Dataset.open(toy.root).manifest
    key = m.active_models["grounding"]
    assert m.models[key].kind == "grounding"


def test_resume_continues(toy: Dataset, trained: dict) -> None:
    # the fixture's one epoch had no coarse epoch (the default: half of 1); so neither here
    cfg = TrainGroundingConfig(dataset=toy.root, epochs=2, seed=0, images_per_step=8, resume=True,
                               coarse_epochs=0)  # fmt: skip
    out = run_train_grounding(cfg)
    info = json.loads((Path(out["model_dir"]) / "train.json").read_text())
    assert [h["epoch"] for h in info["history"]] == [1, 2]
    assert info["settings"]["photometric"]  # on by default
    # the augmentation redraws per (seed, epoch): resuming gives what one run would have
    once = run_train_grounding(TrainGroundingConfig(
        dataset=toy.root, epochs=2, seed=0, images_per_step=8, out="once", coarse_epochs=0
    ))  # fmt: skip
    a = torch.load(Path(out["model_dir"]) / "weights.pt", weights_only=True)
    b = torch.load(Path(once["model_dir"]) / "weights.pt", weights_only=True)
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)


def test_grounder_api_and_errors(toy: Dataset, trained: dict) -> None:
    g = Grounder.load(Path(trained["model_dir"]), toy.manifest)
    rgb = np.zeros((128, 128, 3), np.uint8)
    depth = np.ones((128, 128), np.float32)
    out = g.ground(rgb, depth, "Find the bottle with the hawthorn, put it in the left bowl.")
    assert out.parsed.content == "hawthorn"
    for c in out.candidates:
        assert c.cls == "bottle" and len(c.position) == 3
    with pytest.raises(UsageError, match="uint8"):
        g.ground(np.zeros((64, 64, 3), np.uint8), None, "the left bowl")
    with pytest.raises(UsageError):
        g.ground(np.zeros((128, 128), np.uint8), None, "the left bowl")
    with pytest.raises(UsageError):
        g.ground(rgb, depth, "zork")
    with pytest.raises(UsageError, match="no grounding model"):
        Grounder.load(toy.root / "models" / "nope", toy.manifest)


def test_evaluate_report(toy: Dataset, trained: dict, tmp_path: Path) -> None:
    res = evaluate_grounding(toy, Path(trained["model_dir"]), tmp_path)
    assert set(res["tra"]) == {"1", "2", "3", "4", "5", "6"}
    assert 0.0 <= res["tra_heldout_phrasings"] <= 1.0
    assert (tmp_path / "grounding.md").is_file()
    assert list(tmp_path.glob("grounding_example_*.png"))


def test_cli_json_and_missing_dataset(toy: Dataset, tmp_path: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    bad = subprocess.run(
        [sys.executable, "-m", "avgcli", "train-grounding", "-d", str(tmp_path / "none")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_ddp_two_cpu_processes(toy: Dataset) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "AVG_THREADS": "1"}
    run = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
         "--master-port", str(_free_port()), "-m", "avgcli", "train-grounding", "-d", str(toy.root),
         "--epochs", "1", "--out", "ddp", "--json"],
        capture_output=True, text=True, env=env, cwd=REPO, timeout=240,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout[run.stdout.index("{") :])
    assert out["model_dir"].endswith("ddp")
    # two processes split each step's images: one process's schedule, not twice the batch
    one = run_train_grounding(TrainGroundingConfig(dataset=toy.root, epochs=1, out="one-proc"))
    assert out["steps"] == one["steps"] >= 1
    info = json.loads((Path(out["model_dir"]) / "train.json").read_text())
    assert info["settings"]["images_per_step"] == 16 and info["world_size"] == 2


def test_thresholds_are_set_on_val_and_stored(toy: Dataset, trained: dict) -> None:
    """After training the two selection thresholds come from the validation split's grid and
    the model folder keeps them; the loaded Grounder selects with them."""
    from avgcli.grounding.thresholds import DETECTION_GRID, TARGET_GRID
    from avgcli.grounding.train import load_model

    thr = trained["thresholds"]
    assert thr["min_detection"] in DETECTION_GRID and thr["target_threshold"] in TARGET_GRID
    assert thr["instructions"] > 0 and thr["tra"] >= thr["tra_at_default"]
    cfg = json.loads((Path(trained["model_dir"]) / "config.json").read_text())
    assert cfg["min_detection"] == thr["min_detection"]
    assert cfg["target_threshold"] == thr["target_threshold"]
    net, _ = load_model(Path(trained["model_dir"]))
    assert net.cfg.min_detection == thr["min_detection"]
    # the height check's floor, from the validation scenes' true bottles (the toy scenes draw
    # a bottle 0.15 m nearer the camera than the table: avgcli/grounding/synthetic.py)
    from avgcli.grounding.height import FLOOR_FRACTION

    assert thr["bottle_height"] == pytest.approx(0.15, abs=0.005)
    assert thr["min_height"] == pytest.approx(FLOOR_FRACTION * thr["bottle_height"], abs=1e-4)
    assert cfg["min_height"] == net.cfg.min_height == thr["min_height"]


def test_thresholds_are_chosen_under_the_rule_eval_offline_applies(
    toy: Dataset, trained: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The validation TRA the threshold choice reports for a pair is the TRA that
    ``eval-offline`` then measures with that pair (relation and bowl-word checks included), so
    the pair it keeps is the best one for the rule that is applied."""
    import dataclasses

    from avgcli.grounding import thresholds
    from avgcli.grounding.evaluate import evaluate_split
    from avgcli.grounding.train import load_model

    net, vocab = load_model(Path(trained["model_dir"]))
    for det, tgt in [(0.15, 0.3), (0.5, 0.5), (0.6, 0.7)]:
        monkeypatch.setattr(thresholds, "DETECTION_GRID", (det,))
        monkeypatch.setattr(thresholds, "TARGET_GRID", (tgt,))
        chosen = thresholds.calibrate_thresholds(toy, net, vocab, "val")
        assert (chosen["min_detection"], chosen["target_threshold"]) == (det, tgt)
        net.cfg = dataclasses.replace(
            net.cfg, min_detection=det, target_threshold=tgt, min_height=chosen["min_height"]
        )
        measured = evaluate_split(toy, net, vocab, split="val")["tra_all"]
        assert chosen["tra"] == pytest.approx(measured)
    assert chosen["instructions"] > 0


def test_a_run_under_the_floor_is_retried_then_refused(toy: Dataset) -> None:
    """A collapsed run (validation TRA under --min-val-tra) is kept but never made active; it
    is trained again with another seed, and when that falls short too the step fails (exit 4)
    in one line naming the TRA, the floor and what to do."""
    from avgcli.errors import QualityError

    before = Dataset.open(toy.root).manifest.active_models.get("grounding")
    cfg = TrainGroundingConfig(dataset=toy.root, epochs=1, seed=40, images_per_step=8,
                               min_val_tra=1.0, retries=1)
    # no toy model reaches a perfect validation TRA after one epoch
    with pytest.raises(QualityError, match=r"validation TRA .* below .*floor 1\.00.*--seed"):
        run_train_grounding(cfg)
    m = Dataset.open(toy.root).manifest
    assert {"grounding-w0.125-s40", "grounding-w0.125-s1040"} <= set(m.models)
    assert m.active_models.get("grounding") == before  # neither try was made active
    assert QualityError.exit_code == 4


def test_the_recipe_floor_applies_to_the_default_schedule_only() -> None:
    from avgcli.pipeline.train_grounding import RECIPE_FLOOR, val_floor

    assert val_floor(TrainGroundingConfig(), 1900) == RECIPE_FLOOR
    assert val_floor(TrainGroundingConfig(), 40) == 0.0  # a lab's few scenes: no known level
    assert val_floor(TrainGroundingConfig(epochs=1), 1900) == 0.0
    assert val_floor(TrainGroundingConfig(epochs=1, min_val_tra=0.7), 10) == 0.7


def test_coarse_epochs_train_on_smaller_pictures_first(toy: Dataset) -> None:
    from avgcli.grounding.train import coarse_side

    assert [coarse_side(s) for s in (128, 256, 320)] == [96, 192, 224]
    out = run_train_grounding(  # the default: the first half of the epochs at 3/4 of the side
        TrainGroundingConfig(dataset=toy.root, epochs=2, seed=0, images_per_step=8, out="coarse")
    )
    info = json.loads((Path(out["model_dir"]) / "train.json").read_text())
    assert info["settings"]["coarse_epochs"] == 1 and info["settings"]["coarse_size"] == 96
    # stopped after the coarse epoch and resumed: what the uninterrupted run gave
    def part(epochs: int, resume: bool) -> dict:
        return run_train_grounding(TrainGroundingConfig(
            dataset=toy.root, epochs=epochs, resume=resume, seed=0, images_per_step=8,
            out="coarse2", coarse_epochs=1,
        ))  # fmt: skip

    part(1, False)
    again = part(2, True)
    a = torch.load(Path(out["model_dir"]) / "weights.pt", weights_only=True)
    b = torch.load(Path(again["model_dir"]) / "weights.pt", weights_only=True)
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)
    assert [h["epoch"] for h in info["history"]] == [1, 2]
    assert all(np.isfinite(h["loss"]) for h in info["history"])
    cfg = json.loads((Path(out["model_dir"]) / "config.json").read_text())
    assert cfg["image_size"] == 128  # the model is used at the pictures' own size


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--coarse-size", "100"], "must be a multiple of 32"),
        (["--coarse-size", "32"], "at least 64"),
        (["--coarse-epochs", "3", "--epochs", "2"], "between 0 and the epochs (2)"),
        (["--coarse-epochs", "1", "--epochs", "2", "--coarse-size", "160"], "larger than the"),
    ],
)
def test_coarse_refusals(toy: Dataset, args: list[str], needle: str) -> None:
    from typer.testing import CliRunner

    from avgcli.cli.main import app

    r = CliRunner().invoke(app, ["train-grounding", "-d", str(toy.root), "--out", "bad", *args])
    assert r.exit_code == 2, r.output
    assert needle in r.output and len(r.output.strip().splitlines()) == 1

