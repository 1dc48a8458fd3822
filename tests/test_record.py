"""`avg record`: takes on disk, determinism, resume after Ctrl-C, bad input, driver faults."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.manifest.io import Dataset, load_manifest
from avgcli.pipeline import record as rec
from avgcli.pipeline.record import RecordConfig, run_record

runner = CliRunner()


def _takes(ds: Dataset) -> list[Path]:
    return sorted((ds.root / "raw" / "audio").rglob("*.flac"))


def test_three_takes_are_three_different_valid_flacs(paper_ds: Dataset) -> None:
    cfg = RecordConfig(dataset=paper_ds.root, objects=["hawthorn"], actions=["shake"], takes=3)
    result = run_record(cfg)
    assert result.written == [f"audio/hawthorn/shake/{i:04d}" for i in range(3)]
    files = _takes(paper_ds)
    assert len(files) == 3
    clips = []
    for f in files:
        info = sf.info(f)
        assert info.format == "FLAC" and info.samplerate == 16000 and info.channels == 1
        assert abs(info.duration - 2.0) < 1e-3
        clips.append(sf.read(f, dtype="float32")[0])
    assert not np.allclose(clips[0], clips[1]) and not np.allclose(clips[1], clips[2])
    m = load_manifest(paper_ds.root)
    assert [r.id for r in m.recordings] == result.written
    side = json.loads((paper_ds.root / m.recordings[0].sidecar).read_text())
    assert side["object"] == "hawthorn" and 0.2 <= side["fill"] <= 0.8


def test_same_seed_same_samples(tmp_path: Path, paper_ds: Dataset) -> None:
    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text((paper_ds.root / "manifest.json").read_text())
    a = RecordConfig(dataset=paper_ds.root, objects=["pill"], actions=["yaw", "roll"], takes=1)
    b = RecordConfig(dataset=other, objects=["pill"], actions=["roll"], takes=1)
    run_record(a)
    run_record(b)  # a different order of work must not change a take
    x = sf.read(paper_ds.root / "raw/audio/pill/roll/0000.flac")[0]
    y = sf.read(other / "raw/audio/pill/roll/0000.flac")[0]
    np.testing.assert_array_equal(x, y)
    c = RecordConfig(dataset=other, objects=["pill"], actions=["roll"], takes=1, seed=99,
                     overwrite=True)
    run_record(c)
    z = sf.read(other / "raw/audio/pill/roll/0000.flac")[0]
    assert not np.array_equal(x, z)


def test_rerun_skips_finished_takes(paper_ds: Dataset) -> None:
    cfg = RecordConfig(dataset=paper_ds.root, objects=["oyster"], actions=["pitch"], takes=2)
    run_record(cfg)
    again = run_record(cfg)
    assert again.written == [] and again.skipped == 2


def test_interrupt_keeps_finished_takes_and_resumes(
    paper_ds: Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = rec._record_take
    calls = {"n": 0}

    def flaky(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 3:  # Ctrl-C in the middle of the third take, after half its files
            job = args[2]
            flac, _ = rec.audio_paths(paper_ds.root, job.key, job.actions[0], job.index)
            flac.parent.mkdir(parents=True, exist_ok=True)
            flac.write_bytes(b"half a file")
            args[7][:] = [flac]
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(rec, "_record_take", flaky)
    cfg = RecordConfig(dataset=paper_ds.root, objects=["tablet"], actions=["shake"], takes=5)
    result = run_record(cfg)
    assert result.interrupted and len(result.written) == 2
    assert [p.name for p in _takes(paper_ds)] == ["0000.flac", "0001.flac"]
    m = load_manifest(paper_ds.root)  # valid, and indexes exactly what is on disk
    assert [r.take for r in m.recordings] == [0, 1]
    monkeypatch.setattr(rec, "_record_take", real)
    resumed = run_record(cfg)
    assert resumed.skipped == 2 and len(resumed.written) == 3
    assert len(load_manifest(paper_ds.root).recordings) == 5


def test_reindex_recovers_takes_after_a_hard_kill(paper_ds: Dataset) -> None:
    run_record(RecordConfig(dataset=paper_ds.root, objects=["capsule"], actions=["yaw"], takes=2))
    m = load_manifest(paper_ds.root)
    m.recordings = []  # as if the process died before the manifest was saved
    Dataset(paper_ds.root, m).save()
    run_record(RecordConfig(dataset=paper_ds.root, objects=["capsule"], actions=["yaw"], takes=2))
    assert len(load_manifest(paper_ds.root).recordings) == 2


def test_driver_fault_saves_finished_work(paper_ds: Dataset) -> None:
    cfg = RecordConfig(
        dataset=paper_ds.root, objects=["pill"], actions=["shake"], takes=4,
        driver_options={"fail_after": "3"},
    )
    result = run_record(cfg)
    assert result.failed and "injected fault" in result.failed
    assert len(load_manifest(paper_ds.root).recordings) == 2


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--object", "hawtorn"], "did you mean 'hawthorn'"),
        (["--object", "pill", "--action", "shak"], "did you mean 'shake'"),
        (["--object", "pill", "--fill", "0.8:0.2"], "reversed"),
        (["--object", "pill", "--fill", "0.5:0.5"], "empty"),
        (["--object", "pill", "--fill", "half"], "LOW:HIGH"),
        (["--object", "pill", "--takes", "0"], "at least 1"),
        (["--scene", "9"], "no such scene type"),
        (["--object", "pill", "--driver", "simm"], "did you mean 'sim'"),
        (["--object", "pill", "--driver-opt", "preset"], "key=value"),
        ([], "say what to record"),
    ],
)
def test_bad_input_is_one_line_exit_2(paper_ds: Dataset, args: list[str], needle: str) -> None:
    result = runner.invoke(app, ["record", "--dataset", str(paper_ds.root), *args])
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]
    assert "Traceback" not in result.output
    assert not (paper_ds.root / "raw").exists()


def test_missing_and_corrupt_manifest(tmp_path: Path) -> None:
    result = runner.invoke(app, ["record", "--dataset", str(tmp_path / "none"), "--all"])
    assert result.exit_code == 2 and "avg init" in result.output
    (tmp_path / "manifest.json").write_text("{not json")
    result = runner.invoke(app, ["record", "--dataset", str(tmp_path), "--all"])
    assert result.exit_code == 2 and "not valid JSON" in result.output


def test_cli_json_output(paper_ds: Dataset) -> None:
    result = runner.invoke(
        app,
        ["record", "-d", str(paper_ds.root), "-o", "empty", "-a", "roll", "-n", "1", "--json"],
    )
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout[result.stdout.index("{"):])
    assert payload == {"dataset": str(paper_ds.root), "written": ["audio/empty/roll/0000"],
                       "skipped": 0}


def test_unbuilt_commands_say_so() -> None:
    result = runner.invoke(app, ["--help"])
    for cmd in ("record", "build-dataset", "train-audio", "train-grounding", "eval-offline",
                "run-task"):
        assert cmd in result.output


def test_leftover_temps_go_but_a_writer_beside_keeps_its_own(paper_ds: Dataset) -> None:
    """`make demo` records audio and scenes at once into one data set: a scene recorder must
    not delete the audio recorder's temp file in flight, yet a leftover of a killed writer
    (untouched for minutes) is cleaned up."""
    folder = paper_ds.root / "raw" / "audio" / "pill" / "yaw"
    folder.mkdir(parents=True)
    fresh, old = folder / ".0000.flac.abc.tmp", folder / ".0001.flac.def.tmp"
    fresh.write_bytes(b"in flight")
    old.write_bytes(b"left by kill -9")
    an_hour_ago = time.time() - 3600
    os.utime(old, (an_hour_ago, an_hour_ago))
    run_record(RecordConfig(dataset=paper_ds.root, objects=["pill"], actions=["roll"], takes=1))
    assert fresh.exists() and not old.exists()


def test_split_records_one_split_with_its_own_driver_options(paper_ds: Dataset) -> None:
    """Training scenes in the randomised look and test scenes plain, into one data set."""
    train = run_record(RecordConfig(dataset=paper_ds.root, scene=1, count=12, splits=["train"],
                                    driver_options={"render": "random"}))
    test = run_record(RecordConfig(dataset=paper_ds.root, scene=1, count=12, splits=["test"]))
    assert train.written and test.written and not set(train.written) & set(test.written)
    sidecars = sorted((paper_ds.root / "raw" / "scenes" / "1").glob("*.json"))
    facts = [json.loads(p.read_text()) for p in sidecars]
    by_split = {f["split"]: f["driver_options"] for f in facts}
    assert set(by_split) == {"train", "test"}  # 12 of each split's prefix: no val asked for
    assert by_split["train"].get("render") == "random" and "render" not in by_split["test"]
    assert len(facts) == len(train.written) + len(test.written)


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--scene", "1", "--split", "tset"], "did you mean 'test'"),
     (["--object", "pill", "--split", "test"], "add --scene N")],
)
def test_bad_split_is_one_line(paper_ds: Dataset, args: list[str], needle: str) -> None:
    result = runner.invoke(app, ["record", "--dataset", str(paper_ds.root), *args])
    assert result.exit_code == 2 and needle in result.output, result.output
    assert not (paper_ds.root / "raw").exists()
