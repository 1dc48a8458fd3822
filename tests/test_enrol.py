"""A new contents from a few takes: ``record --object NAME --new-object`` adds it without
touching the others' recordings, and ``train-audio --init-from MODEL`` learns it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from avgcli.audio.classifier import AudioClassifier
from avgcli.audio.enrol import start_weights
from avgcli.cli.main import app
from avgcli.manifest.io import Dataset
from avgcli.pipeline.enrol import check_new, normalise

from .helpers import cli_json, one_error_line
from .test_audio_data import make_dataset

runner = CliRunner()


def _without_particle(paper_ds: Dataset) -> Path:
    """The paper data set as a lab would start it without one contents (particle)."""
    with paper_ds.transaction() as m:
        kept = [c for c in sorted(m.contents, key=lambda c: c.id) if c.name != "particle"]
        m.contents = [c.model_copy(update={"id": i}) for i, c in enumerate(kept)]
    return paper_ds.root


def _files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((root / "raw").rglob("*"))
        if p.is_file()
    }


def test_record_new_object_appends_the_contents_and_leaves_the_others(paper_ds: Dataset) -> None:
    root = str(_without_particle(paper_ds))
    r = runner.invoke(app, ["record", "-d", root, "-o", "pill", "--takes", "2", "--json"])
    assert r.exit_code == 0, r.output
    before = _files(Path(root))
    old = [rec.model_dump() for rec in Dataset.open(root).manifest.recordings]
    # unknown without --new-object: refused with the way to add it, nothing written
    r = runner.invoke(app, ["record", "-d", root, "-o", "particle", "--takes", "2"])
    assert r.exit_code == 2 and "--new-object" in one_error_line(r.output)
    assert "particle" not in Dataset.open(root).manifest.content_names
    r = runner.invoke(app, ["record", "-d", root, "-o", "Particle", "--new-object",
                            "--takes", "2", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    m = Dataset.open(root).manifest
    assert m.content_names[-1] == "particle" and m.contents[-1].id == len(m.contents) - 1
    assert len(cli_json(r.stdout)["written"]) == 2 * len(m.action_names)
    after = _files(Path(root))
    assert {k: v for k, v in after.items() if k in before} == before  # the others untouched
    now = {rec.id: rec.model_dump() for rec in m.recordings}
    assert all(now[o["id"]] == o for o in old)  # every earlier recording as it was
    # a contents the driver cannot make: the fault is reported and the manifest keeps no trace
    r = runner.invoke(app, ["record", "-d", root, "-o", "black_beans", "--new-object",
                            "--takes", "1"])  # fmt: skip
    assert r.exit_code == 1 and "cannot simulate contents 'black_beans'" in r.output
    assert Dataset.open(root).manifest.content_names == m.content_names


@pytest.mark.parametrize(
    ("name", "needle"),
    [("hawthorns", "collides with the known contents 'hawthorn'"),
     ("Cicada Shell", "collides with the known contents 'cicada_slough'"),
     ("9lives", "letters, digits and _")],
)  # fmt: skip
def test_a_new_name_that_collides_after_normalisation_is_refused(
    paper_ds: Dataset, name: str, needle: str
) -> None:
    root = str(paper_ds.root)
    r = runner.invoke(app, ["record", "-d", root, "-o", name, "--new-object", "--takes", "1"])
    assert r.exit_code == 2 and needle in one_error_line(r.output)
    assert not (paper_ds.root / "raw").exists() or not any((paper_ds.root / "raw").rglob("*.flac"))
    assert normalise(" Black - Beans ") == "black_beans"
    assert check_new(paper_ds.manifest, ["pill", "black beans"]) == ["black_beans"]


# -- train-audio --init-from -----------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return make_dataset(tmp_path_factory.mktemp("tiny-enrol"), takes=6)


def test_start_weights_keep_known_rows_and_open_a_new_one(tiny: Dataset) -> None:
    r = runner.invoke(app, ["train-audio", "-d", str(tiny.root), "--recipe", "paper",
                            "--epochs", "2", "--hold-out", "rice", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    folder = Path(cli_json(r.stdout)["model_dir"])
    start = AudioClassifier.load(folder)
    (sd,) = start_weights(start, ["beads", "nails", "rice"])
    w = start.model.state_dict()
    assert torch.equal(sd["head.weight"][:2], w["head.weight"])
    assert torch.count_nonzero(sd["head.weight"][2]) == 0
    assert torch.isclose(sd["head.bias"][2], w["head.bias"].mean())
    # the command learns the third contents from the start model
    r = runner.invoke(app, ["train-audio", "-d", str(tiny.root), "--init-from", str(folder),
                            "--epochs", "2", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    out = Path(cli_json(r.stdout)["model_dir"])
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["classes"] == ["beads", "nails", "rice"] and cfg["init_from"] == str(folder)
    assert cfg["recipe"]["epochs"] == 2 and cfg["recipe"]["name"] == "paper"
    norm = json.loads((out / "normalisation.json").read_text())
    assert norm == json.loads((folder / "normalisation.json").read_text())  # the start's


@pytest.mark.parametrize("share", [0.0, 1.0])
def test_enrolment_trains_the_layers_below_the_output_at_the_schedules_share(
    tiny: Dataset, share: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    from avgcli.audio import enrol

    r = runner.invoke(app, ["train-audio", "-d", str(tiny.root), "--recipe", "paper", "--epochs",
                            "2", "--hold-out", "rice", "--out", "no-rice", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    folder = Path(cli_json(r.stdout)["model_dir"])
    monkeypatch.setitem(enrol.ENROL, "body_lr_factor", share)
    r = runner.invoke(app, ["train-audio", "-d", str(tiny.root), "--init-from", str(folder),
                            "--epochs", "2", "--out", f"enrolled-{share}", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    before = AudioClassifier.load(folder).model.state_dict()
    after = AudioClassifier.load(Path(cli_json(r.stdout)["model_dir"])).model.state_dict()
    body = [k for k in before if not k.startswith("head.")]
    assert body and after["head.weight"].shape[0] == 3
    assert not torch.equal(after["head.weight"][:2], before["head.weight"])  # the output learns
    unchanged = all(torch.equal(before[k], after[k]) for k in body)
    assert unchanged == (share == 0.0)  # at share 0 the features stay the start model's


def test_init_from_refusals(tiny: Dataset, tmp_path: Path) -> None:
    d = str(tiny.root)
    g = tmp_path / "grounding"
    g.mkdir()
    (g / "config.json").write_text(json.dumps({"vocab_size": 10, "classes": ["bottle"]}))
    (g / "weights.pt").write_bytes(b"")
    for arg, needle in [(str(g), "a grounding model"), (str(tmp_path), "not an audio model")]:
        r = runner.invoke(app, ["train-audio", "-d", d, "--init-from", arg])
        assert r.exit_code == 2 and needle in one_error_line(r.output)
    r = runner.invoke(app, ["train-audio", "-d", d, "--recipe", "paper", "--epochs", "1",
                            "--out", "mfcc13", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    was = tiny.manifest.audio.mfcc.n_mfcc
    with tiny.transaction() as m:  # the lab changed its audio settings since
        m.audio.mfcc.n_mfcc = was + 2
    try:
        r = runner.invoke(app, ["train-audio", "-d", d, "--init-from",
                                str(tiny.root / "models" / "mfcc13")])  # fmt: skip
        assert r.exit_code == 2 and "feature settings differ" in one_error_line(r.output)
    finally:
        with tiny.transaction() as m:
            m.audio.mfcc.n_mfcc = was
