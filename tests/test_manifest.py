"""The manifest schema: generated files in sync, round trips, errors that name the field."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from avgcli.errors import ManifestError, UsageError
from avgcli.fsio import resolve_inside
from avgcli.manifest.export import (
    PAPER_MANIFEST_PATH,
    SCHEMA_PATH,
    paper_manifest_text,
    schema_text,
)
from avgcli.manifest.io import Dataset, load_manifest, parse_manifest, save_manifest
from avgcli.manifest.paper import paper_manifest
from avgcli.manifest.schema import FillRange, Manifest

REPO = Path(__file__).resolve().parents[1]


def test_schema_file_matches_models() -> None:
    assert SCHEMA_PATH.read_text() == schema_text(), (
        "schemas/manifest.schema.json drifted from avgcli/manifest/schema.py; "
        "run `make schema` (python -m avgcli.cli.docs)"
    )


def test_paper_manifest_file_matches_code() -> None:
    assert PAPER_MANIFEST_PATH.read_text() == paper_manifest_text(), "run `make schema`"


def test_paper_protocol_numbers() -> None:
    m = load_manifest(PAPER_MANIFEST_PATH.parent)
    assert len(m.contents) == 12 and m.content_names[4] == "hawthorn"
    assert m.action_names == ["yaw", "roll", "pitch", "shake"]
    assert all(abs(a.angular_velocity - 3.14159) < 1e-3 for a in m.actions)
    assert (m.protocol.takes, m.protocol.fill.low, m.protocol.fill.high) == (20, 0.2, 0.8)
    mf = m.audio.mfcc
    assert (mf.window, mf.window_s, mf.hop_s, mf.n_mfcc) == ("hamming", 0.030, 0.015, 21)
    assert [s.instruction_type for s in m.scene_types] == [
        "existence",
        "existence",
        "classification",
        "classification",
        "exploratory",
        "exploratory",
    ]
    assert m.instructions is not None
    tests = {t: c.test for t, c in m.instructions.counts.items()}
    assert tests == {"existence": 288, "classification": 288, "exploratory": 36}
    assert "hawthorns" == m.content("hawthorn").plural


def test_round_trip_is_lossless(tmp_path: Path) -> None:
    m = paper_manifest()
    save_manifest(tmp_path, m)
    again = load_manifest(tmp_path)
    assert again.model_dump(exclude={"provenance"}) == m.model_dump(exclude={"provenance"})
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def _bad(mutate) -> str:  # type: ignore[no-untyped-def]
    data = json.loads(paper_manifest().model_dump_json())
    mutate(data)
    with pytest.raises(ManifestError) as e:
        parse_manifest(json.dumps(data), "m.json")
    return str(e.value)


def test_error_names_the_field_path() -> None:
    msg = _bad(lambda d: d["actions"][2].update(angular_velocity=0))
    assert msg == "m.json: actions[2].angular_velocity: must be > 0"


def test_unknown_field_is_rejected() -> None:
    assert "audio.smaple_rate: unknown field" in _bad(lambda d: d["audio"].update(smaple_rate=1))


def test_reversed_fill_range_is_rejected() -> None:
    msg = _bad(lambda d: d["protocol"].update(fill={"low": 0.8, "high": 0.2}))
    assert "protocol.fill" in msg and "below low" in msg


def test_escaping_recording_path_is_rejected() -> None:
    rec = {
        "id": "audio/x/y/0000",
        "kind": "audio",
        "path": "../../etc/passwd",
        "sidecar": "raw/a.json",
        "driver": "sim",
    }
    msg = _bad(lambda d: d["recordings"].append(rec))
    assert "recordings[0].path" in msg and "may not leave" in msg
    rec["path"] = "/abs/file.flac"
    assert "relative" in _bad(lambda d: d["recordings"].append(rec))


def test_newer_schema_version_is_refused() -> None:
    assert "upgrade avg" in _bad(lambda d: d.update(schema_version=99))


def test_corrupt_json_and_missing_manifest(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text('{"name": ')
    with pytest.raises(ManifestError, match="not valid JSON"):
        load_manifest(tmp_path)
    with pytest.raises(ManifestError, match="avg init"):
        load_manifest(tmp_path / "nowhere")


def test_resolve_inside_refuses_escapes(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    root.mkdir()
    (tmp_path / "secret").write_text("x")
    os.symlink(tmp_path / "secret", root / "link")
    assert resolve_inside(root, "raw/a.flac") == (root / "raw/a.flac").resolve()
    for bad in ("../secret", "/etc/passwd", "link"):
        with pytest.raises(UsageError):
            resolve_inside(root, bad)


def test_dataset_rel_and_path(paper_ds: Dataset) -> None:
    p = paper_ds.root / "raw" / "audio" / "x.flac"
    assert paper_ds.rel(p) == "raw/audio/x.flac"
    assert paper_ds.path("raw/audio/x.flac") == p.resolve()


@given(st.floats(0, 1), st.floats(0, 1))
def test_fill_range_validates_order(a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    assert FillRange(low=lo, high=hi).high >= FillRange(low=lo, high=hi).low
    if a > b:
        with pytest.raises(ValueError):
            FillRange(low=a, high=b)


def test_model_json_schema_is_valid_json_schema() -> None:
    schema = json.loads(SCHEMA_PATH.read_text())
    assert schema["title"] == "Manifest" and "recordings" in schema["properties"]
    assert Manifest.model_json_schema()["required"] == schema["required"]


def test_manifest_doc_matches_models() -> None:
    from avgcli.manifest.export import MANIFEST_DOC_PATH, manifest_doc_text

    assert MANIFEST_DOC_PATH.read_text() == manifest_doc_text(), "run `make schema`"


def test_cli_doc_matches_commands() -> None:
    from avgcli.cli.docs import CLI_DOC_PATH, cli_doc_text

    assert CLI_DOC_PATH.read_text() == cli_doc_text(), "run `make schema` to regenerate docs/cli.md"


def test_template_ids_are_unique() -> None:
    msg = _bad(
        lambda d: d["instructions"]["templates"].append(dict(d["instructions"]["templates"][0]))
    )
    assert "duplicate id 'e0'" in msg
    ids = [t.id for t in paper_manifest().instructions.templates]  # type: ignore[union-attr]
    assert len(ids) == len(set(ids)) == 21


def test_transactions_from_two_writers_lose_nothing(tmp_path: Path) -> None:
    """Two commands registering models in one data set at once (as `make demo` runs
    train-audio beside train-grounding): every entry survives, because each read-modify-write
    re-reads the manifest under the lock."""
    import threading
    from datetime import UTC, datetime

    from avgcli.manifest.schema import ModelEntry

    save_manifest(tmp_path, paper_manifest())

    def writer(tag: str) -> None:
        ds = Dataset.open(tmp_path)  # opened once, as a command does at its start
        for k in range(15):
            with ds.transaction() as m:
                m.models[f"{tag}-{k}"] = ModelEntry(
                    kind="audio", path=f"models/{tag}-{k}", created=datetime.now(UTC),
                    data_sha256="0" * 64,
                )

    threads = [threading.Thread(target=writer, args=(t,)) for t in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    models = load_manifest(tmp_path).models
    assert sorted(models) == sorted(f"{t}-{k}" for t in ("a", "b") for k in range(15))


def test_transaction_that_raises_saves_nothing(tmp_path: Path) -> None:
    save_manifest(tmp_path, paper_manifest())
    ds = Dataset.open(tmp_path)
    with pytest.raises(RuntimeError), ds.transaction() as m:
        m.name = "changed"
        raise RuntimeError("boom")
    assert load_manifest(tmp_path).name != "changed"


def test_init_image_width_scales_the_camera(tmp_path: Path) -> None:
    from avgcli.manifest.paper import default_camera
    from avgcli.pipeline.init import run_init

    run_init(tmp_path / "q", Path("datasets/paper"), image_width=128)
    cam = load_manifest(tmp_path / "q").camera
    want = default_camera(128, 128)
    assert cam.camera_to_robot == want.camera_to_robot
    for k in ("width", "height", "fx", "fy", "cx", "cy"):
        assert getattr(cam, k) == pytest.approx(getattr(want, k))
    with pytest.raises(UsageError, match="--image-width"):
        run_init(tmp_path / "r", Path("datasets/paper"), image_width=8)


def test_default_dataset_follows_env_then_demo_marker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from avgcli.manifest.io import default_dataset

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("AVG_DATASET", raising=False)
    assert default_dataset() == Path("datasets/paper")
    (tmp_path / "datasets").mkdir()
    (tmp_path / "datasets" / ".default").write_text("datasets/demo\n")
    assert default_dataset() == Path("datasets/demo")
    monkeypatch.setenv("AVG_DATASET", "elsewhere/mine")
    assert default_dataset() == Path("elsewhere/mine")


def test_the_tracked_protocol_is_never_written(tmp_path: Path) -> None:
    """`avg record` (and every writing step) on datasets/paper is refused before any work."""
    import shutil

    from avgcli.cli.main import app

    proto = tmp_path / "paper"
    shutil.copytree(REPO / "datasets" / "paper", proto)
    before = (proto / "manifest.json").read_bytes()
    runner = CliRunner()
    for args in (
        ["record", "--object", "hawthorn", "--action", "shake", "--takes", "1"],
        ["build-dataset"],
        ["train-audio", "--epochs", "1"],
        ["train-grounding", "--epochs", "1"],
    ):
        res = runner.invoke(app, [*args, "-d", str(proto)])
        assert res.exit_code == 2, res.output
        assert "paper's protocol" in res.output and "avg init" in res.output
        assert len(res.output.strip().splitlines()) == 1
    assert (proto / "manifest.json").read_bytes() == before
    assert not (proto / "raw").exists()
