"""Audio table and import: HF metadata, splits on disk, formats, bad input.

Also holds the synthetic-sound helpers the other ``test_audio_*`` files import.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import soundfile as sf
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.manifest.io import Dataset

from .helpers import cli_json, one_error_line

runner = CliRunner()
RAMP = Path(__file__).resolve().parents[2] / "shared" / "data" / "ramp-granular"
SR = 16000


# -- synthetic sound -------------------------------------------------------------------------
def burst_clip(
    rng: np.random.Generator, centre_hz: float, seconds: float = 0.6, sr: int = SR
) -> np.ndarray:
    """Impacts: decaying sinusoid bursts near ``centre_hz`` in weak white noise, float32."""
    n = int(seconds * sr)
    y = rng.normal(0.0, 0.002, n)
    t = np.arange(int(0.03 * sr)) / sr
    for onset in rng.uniform(0, seconds - 0.04, size=int(rng.integers(6, 12))):
        f = centre_hz * rng.uniform(0.9, 1.1)
        burst = np.sin(2 * np.pi * f * t) * np.exp(-t * 150) * rng.uniform(0.1, 0.4)
        i = int(onset * sr)
        y[i : i + len(burst)] += burst
    return y.astype(np.float32)


CLASSES = {"beads": 600.0, "rice": 2500.0, "nails": 5000.0}


def write_wav_folder(
    folder: Path, takes: int = 5, actions: tuple[str, ...] = ("shake", "roll"), seed: int = 0
) -> Path:
    """``folder/<object>/<action>_<take>.wav``, 16-bit PCM at 16 kHz."""
    rng = np.random.default_rng(seed)
    for obj, hz in CLASSES.items():
        (folder / obj).mkdir(parents=True, exist_ok=True)
        for take in range(takes):
            for a in actions:
                sf.write(folder / obj / f"{a}_{take}.wav", burst_clip(rng, hz), SR, "PCM_16")
    return folder


def make_dataset(tmp_path: Path, takes: int = 5, actions: tuple[str, ...] = ("shake", "roll")):
    """A data set imported from a synthetic WAV folder, with its audio table built."""
    src = write_wav_folder(tmp_path / "wav", takes=takes, actions=actions)
    ds = tmp_path / "ds"
    r = runner.invoke(
        app,
        [
            "build-dataset",
            "-d",
            str(ds),
            "--import-audio",
            str(src),
            "--pattern",
            "{object}/{action}_{take}.wav",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    return Dataset.open(ds)


# -- the table -------------------------------------------------------------------------------
def test_table_columns_hf_metadata_and_splits(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path)
    entry = ds.manifest.tables["audio"]
    assert entry.rows == 3 * 5 * 2 and len(entry.sha256) == 64
    t = pq.read_table(ds.path(entry.path))
    assert t.schema.field("audio").type.equals(
        __import__("avgcli.tables", fromlist=["blob_type"]).blob_type()
    )
    feats = json.loads(t.schema.metadata[b"huggingface"])["info"]["features"]
    assert feats["audio"] == {"sampling_rate": 16000, "_type": "Audio"}
    assert feats["object"] == {"names": ["beads", "nails", "rice"], "_type": "ClassLabel"}
    assert feats["action"]["_type"] == "ClassLabel"
    rows = t.to_pylist()
    # grouped: both actions of a take in the same split; stratified: every class in every split
    by_take: dict[tuple[int, int], set[str]] = {}
    for r in rows:
        by_take.setdefault((r["object"], r["take"]), set()).add(r["split"])
    assert all(len(s) == 1 for s in by_take.values())
    for obj in range(3):
        splits = [next(iter(s)) for (o, _), s in by_take.items() if o == obj]
        assert sorted(splits) == ["test", "train", "train", "train", "val"]
    y, sr = sf.read(__import__("io").BytesIO(rows[0]["audio"]["bytes"]))
    assert sr == 16000 and len(y) == int(0.6 * 16000)


def test_rebuild_is_deterministic(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path)
    first = ds.manifest.tables["audio"].sha256
    r = runner.invoke(app, ["build-dataset", "-d", str(ds.root), "--json"])
    assert r.exit_code == 0, r.output
    assert cli_json(r.stdout)["tables"]["audio"]["rows"] == 30
    assert Dataset.open(ds.root).manifest.tables["audio"].sha256 == first


def test_only_builds_one_kind_of_table_and_keeps_the_others(paper_ds: Dataset) -> None:
    """--only audio (while scenes are still being recorded) and --only scenes later give the
    tables one build of everything gives; --only a kind with no recordings is refused."""
    ds = paper_ds
    for args in (["--all", "--takes", "5"], ["--scene", "1", "--count", "3"]):
        r = runner.invoke(app, ["record", "-d", str(ds.root), *args])
        assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["build-dataset", "-d", str(ds.root), "--only", "audio", "--json"])
    assert r.exit_code == 0, r.output
    assert set(cli_json(r.stdout)["tables"]) == {"audio"}
    m = Dataset.open(ds.root).manifest
    audio = m.tables["audio"].sha256
    assert "scenes" not in m.tables
    r = runner.invoke(app, ["build-dataset", "-d", str(ds.root), "--only", "scenes", "--json"])
    assert r.exit_code == 0, r.output
    assert "audio" not in cli_json(r.stdout)["tables"]
    m = Dataset.open(ds.root).manifest
    assert {"audio", "scenes", "instructions"} <= set(m.tables)
    assert m.tables["audio"].sha256 == audio
    r = runner.invoke(app, ["build-dataset", "-d", str(ds.root), "--only", "video"])
    assert r.exit_code == 2 and "use audio or scenes" in one_error_line(r.output)
    audio_only = make_dataset(ds.root.parent / "lab")  # imported audio, no scenes
    r = runner.invoke(app, ["build-dataset", "-d", str(audio_only.root), "--only", "scenes"])
    assert r.exit_code == 2 and "has no scene recordings" in one_error_line(r.output)


def test_hf_datasets_reads_audio_and_classlabel(tmp_path: Path) -> None:
    datasets = pytest.importorskip(
        "datasets", reason="Hugging Face datasets is not installed here (optional interop check)"
    )
    if not hasattr(datasets, "load_dataset"):  # the repo's datasets/ folder, not the library
        pytest.skip("Hugging Face datasets is not installed here (optional interop check)")
    ds = make_dataset(tmp_path)
    hf = datasets.load_dataset(
        "parquet", data_files=str(ds.path(ds.manifest.tables["audio"].path)), split="train"
    )
    assert type(hf.features["object"]).__name__ == "ClassLabel"
    assert type(hf.features["audio"]).__name__ == "Audio"


def test_no_recordings_is_one_line_and_writes_nothing(paper_ds: Dataset) -> None:
    before = (paper_ds.root / "manifest.json").read_text()
    r = runner.invoke(app, ["build-dataset", "-d", str(paper_ds.root)])
    assert r.exit_code == 2
    assert "no recordings" in one_error_line(r.output)
    assert not (paper_ds.root / "tables").exists()
    assert (paper_ds.root / "manifest.json").read_text() == before


def test_corrupt_recording_is_one_line(tmp_path: Path) -> None:
    ds = make_dataset(tmp_path)
    table_before = ds.path(ds.manifest.tables["audio"].path).read_bytes()
    victim = ds.path(ds.manifest.recordings[3].path)
    victim.write_bytes(b"fLaC garbage")
    r = runner.invoke(app, ["build-dataset", "-d", str(ds.root)])
    assert r.exit_code == 2 and "not a readable audio file" in one_error_line(r.output)
    assert ds.path(ds.manifest.tables["audio"].path).read_bytes() == table_before


# -- import ----------------------------------------------------------------------------------
def test_import_formats_rates_channels(tmp_path: Path) -> None:
    src = tmp_path / "lab"
    src.mkdir()
    rng = np.random.default_rng(1)
    base = burst_clip(rng, 1000.0, seconds=0.5, sr=48000)
    sf.write(src / "glass_1.wav", base, 48000, "PCM_24")  # 24-bit, 48 kHz
    sf.write(src / "glass_2.wav", np.stack([base, base], 1), 44100, "FLOAT")  # stereo float
    sf.write(src / "sand_1.flac", base[:8000], 22050, "PCM_16")  # FLAC, 22.05 kHz
    sf.write(src / "sand_2.wav", np.stack([base] * 3, 1), 16000, "PCM_16")  # 3 channels
    (src / "notes.txt").write_text("not audio")
    r = runner.invoke(
        app,
        [
            "build-dataset",
            "-d",
            str(tmp_path / "ds"),
            "--import-audio",
            str(src),
            "--pattern",
            "{object}_{take}.*",
            "--action",
            "Shake",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    ds = Dataset.open(tmp_path / "ds")
    assert ds.manifest.content_names == ["glass", "sand"]
    assert ds.manifest.action_names == ["shake"]
    recs = {r.id: r for r in ds.manifest.recordings}
    assert set(recs) == {
        "audio/glass/shake/0001",
        "audio/glass/shake/0002",
        "audio/sand/shake/0001",
        "audio/sand/shake/0002",
    }
    y, sr = sf.read(ds.path(recs["audio/glass/shake/0001"].path))
    assert sr == 16000 and y.ndim == 1 and abs(len(y) - 8000) <= 1
    y, sr = sf.read(ds.path(recs["audio/sand/shake/0001"].path))
    assert abs(len(y) - round(8000 * 16000 / 22050)) <= 1
    side = json.loads(ds.path(recs["audio/glass/shake/0002"].sidecar).read_text())
    assert side["source_channels"] == 2 and side["source_subtype"] == "FLOAT"


@pytest.mark.parametrize(
    ("pattern", "needle"),
    [
        ("{thing}_{take}.wav", "unknown field"),
        ("{take}.wav", "has no {object}"),
        ("{object}-{take}.flac", "matches none"),
    ],
)
def test_wrong_pattern_is_one_line(tmp_path: Path, pattern: str, needle: str) -> None:
    src = write_wav_folder(tmp_path / "wav", takes=1, actions=("shake",))
    r = runner.invoke(
        app,
        [
            "build-dataset",
            "-d",
            str(tmp_path / "ds"),
            "--import-audio",
            str(src / "rice"),
            "--pattern",
            pattern,
        ],
    )
    assert r.exit_code == 2 and needle in one_error_line(r.output)
    assert not (tmp_path / "ds").exists()


def test_empty_or_corrupt_file_in_import_writes_nothing(tmp_path: Path) -> None:
    src = write_wav_folder(tmp_path / "wav", takes=2, actions=("shake",))
    sf.write(src / "rice" / "shake_9.wav", np.zeros(0, np.float32), SR)
    r = runner.invoke(
        app,
        [
            "build-dataset",
            "-d",
            str(tmp_path / "ds"),
            "--import-audio",
            str(src),
            "--pattern",
            "{object}/{action}_{take}.wav",
        ],
    )
    assert r.exit_code == 2 and "no samples" in one_error_line(r.output)
    assert not (tmp_path / "ds").exists()
    (src / "rice" / "shake_9.wav").write_bytes(b"RIFF....WAVEjunk")
    r = runner.invoke(
        app,
        [
            "build-dataset",
            "-d",
            str(tmp_path / "ds"),
            "--import-audio",
            str(src),
            "--pattern",
            "{object}/{action}_{take}.wav",
        ],
    )
    assert r.exit_code == 2 and "not a readable audio file" in one_error_line(r.output)
    assert not (tmp_path / "ds").exists()


@pytest.mark.skipif(not RAMP.is_dir(), reason="../shared/data/ramp-granular is not here")
def test_import_ramp_granular(tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            "build-dataset",
            "-d",
            str(tmp_path / "ramp"),
            "--import-audio",
            str(RAMP),
            "--pattern",
            "{object}_{take}.wav",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    assert cli_json(r.stdout)["tables"]["audio"]["rows"] == 20
    ds = Dataset.open(tmp_path / "ramp")
    assert ds.manifest.content_names == [
        "messing_nut_m4",
        "plastic_spheres",
        "screws",
        "steel_nut_m3",
        "steel_nut_m4",
    ]
    t = pq.read_table(ds.path(ds.manifest.tables["audio"].path), columns=["split", "duration_s"])
    assert sorted(t.column("split").to_pylist()).count("test") == 5
    assert 47.0 < sum(t.column("duration_s").to_pylist()) < 48.0  # 47.54 s of audio
