"""A lab's own labelled pictures through `avg build-dataset --import-annotations`
(docs/annotate.md): images without depth, image folders whose name contains "depth", and
instruction quotas for the few scenes a lab has."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.grounding.instructions import (
    TRAIN_DIRECTIONAL_SHARE,
    Instruction,
    generate_for_scene,
    quota,
    templates_for,
)
from avgcli.grounding.synthetic import write_toy_scenes
from avgcli.grounding.tables import _scene_rows, generate_instructions
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest
from avgcli.manifest.schema import SPLITS
from avgcli.pipeline.init import run_init
from avgcli.seeding import stable_seed
from tests.helpers import cli_json, toy_scenes
from tests.test_coco import cvat_form

pytest.importorskip("pycocotools", reason="install pycocotools (a core dependency of avg)")
runner = CliRunner()
GEOMETRY = ("x_m", "y_m", "z_m")


def _export(ds: Dataset, out: Path) -> dict[str, Any]:
    """``avg export --format coco`` of ``ds`` into ``out``, as a lab labels it in CVAT: boxes
    and contents, no positions (avg computes them from depth)."""
    r = runner.invoke(app, ["export", "-d", str(ds.root), "--format", "coco", "--out", str(out)])
    assert r.exit_code == 0, r.output
    doc = cvat_form(json.loads((out / "annotations.json").read_text()))
    for a in doc["annotations"]:
        for k in GEOMETRY:
            a["attributes"].pop(k, None)
    return doc


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> tuple[Dataset, Path, Path]:
    """A toy data set, its export, and the CVAT-form file without positions."""
    toy = toy_scenes(tmp_path_factory.mktemp("lab_toy"), {"train": 3, "val": 1, "test": 1})
    out = tmp_path_factory.mktemp("lab_export")
    doc = _export(toy, out)
    (out / "cvat.json").write_text(json.dumps(doc))
    return toy, out, out / "cvat.json"


def _import(src: Dataset, file: Path, images: Path, folder: Path, *extra: str) -> Any:
    run_init(folder, src.root)
    return runner.invoke(app, ["build-dataset", "-d", str(folder), "--import-annotations",
                               str(file), "--images", str(images), *extra])  # fmt: skip


# -- pictures without depth -------------------------------------------------------------------
def test_images_without_depth_are_counted_and_warned(
    lab: tuple[Dataset, Path, Path], tmp_path: Path
) -> None:
    toy, out, file = lab
    n_ann = len(json.loads(file.read_text())["annotations"])
    bare = tmp_path / "lab" / "images"  # the RGB frames only: no depth/ beside them
    shutil.copytree(out / "images", bare)
    r = _import(toy, file, bare, tmp_path / "ds", "--json")
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)["annotations"]
    assert res["images_without_depth"] == 30 and res["objects_without_depth"] == n_ann
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warn) == 1 and warn[0].startswith("warning:"), r.stderr
    assert f"{n_ann} objects of 30 images" in warn[0] and "table plane" in warn[0]
    assert "depth/" in warn[0] and "millimetres" in warn[0] and "same file names" in warn[0]
    # every object of a scene without depth sits on the table plane
    lay = json.loads(next((tmp_path / "ds" / "raw" / "scenes").rglob("*.json")).read_text())
    assert all(abs(o["position"][2]) < 1e-9 for o in lay["layout"]["objects"])


def test_images_with_depth_no_warning(lab: tuple[Dataset, Path, Path], tmp_path: Path) -> None:
    toy, out, file = lab
    r = _import(toy, file, out / "images", tmp_path / "ds", "--json")
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)["annotations"]
    assert res["images_without_depth"] == 0 and res["objects_without_depth"] == 0
    assert "warning" not in r.stderr
    lay = json.loads(next((tmp_path / "ds" / "raw" / "scenes").rglob("*.json")).read_text())
    assert any(o["position"][2] > 0.005 for o in lay["layout"]["objects"])


# -- a folder name that merely contains "depth" -----------------------------------------------
@pytest.mark.parametrize("name", ["rgb_nodepth", "depthcam_rgb"])
def test_image_folder_whose_name_contains_depth(
    lab: tuple[Dataset, Path, Path], tmp_path: Path, name: str
) -> None:
    toy, out, file = lab
    doc = json.loads(file.read_text())
    for im in doc["images"]:  # as Label Studio names them: found by the scene id on disk
        im["file_name"] = "/data/upload/7/1a2b3c4d-" + im["file_name"]
    (tmp_path / "ls.json").write_text(json.dumps(doc))
    shutil.copytree(out / "images", tmp_path / name)
    shutil.copytree(out / "depth", tmp_path / "depth")  # the depth folder itself, beside
    for k, images in enumerate((tmp_path / name, tmp_path)):  # the folder, and its parent
        r = _import(toy, tmp_path / "ls.json", images, tmp_path / f"ds{k}", "--json")
        assert r.exit_code == 0, r.output
        res = cli_json(r.stdout)["annotations"]
        assert res["new"] == 30, images
        assert res["images_without_depth"] == 0, images
        assert "warning" not in r.stderr
        srcs = {json.loads(p.read_text())["source_image"]
                for p in (tmp_path / f"ds{k}" / "raw" / "scenes").rglob("*.json")}  # fmt: skip
        assert all(Path(s).parent.name == name for s in srcs), srcs


# -- a few scenes, the protocol's quotas ------------------------------------------------------
def _rows(folder: Path) -> list[dict[str, Any]]:
    return pq.read_table(folder / "tables" / "instructions.parquet").to_pylist()


def test_few_scenes_cut_quota_no_repeated_sentence(tmp_path: Path) -> None:
    src = Dataset(tmp_path / "src", paper_manifest(seed=3))  # the protocol's full quotas
    write_toy_scenes(src, {"train": 1})
    src.save()
    doc = _export(Dataset.open(src.root), tmp_path / "export")
    keep = [im for im in doc["images"] if im["file_name"].startswith(("scene-1-", "scene-3-",
                                                                      "scene-6-"))]  # fmt: skip
    ids = {im["id"] for im in keep}
    doc["images"], doc["annotations"] = keep, [a for a in doc["annotations"]
                                               if a["image_id"] in ids]  # fmt: skip
    file = tmp_path / "three.json"
    file.write_text(json.dumps(doc))
    r = _import(src, file, tmp_path / "export" / "images", tmp_path / "ds", "--json")
    assert r.exit_code == 0, r.output
    instr = cli_json(r.stdout)["tables"]["instructions"]
    rows = _rows(tmp_path / "ds")
    assert instr["rows"] == len(rows) < 600  # not 9 600 rows from three scenes
    by_split = instr["splits"]
    assert by_split["train"]["rows"] == by_split["train"]["distinct"] == len(rows)
    assert len({(x["scene_id"], x["text"]) for x in rows}) == len(rows)
    cut = {(c["type"], c["split"]): c for c in instr["cut"]}
    assert set(cut) == {("existence", "train"), ("classification", "train"),
                        ("exploratory", "train")}  # fmt: skip
    ex = cut[("existence", "train")]
    assert ex["quota"] == 2400 and ex["scenes"] == 1
    assert ex["rows"] == sum(x["type"] == "existence" for x in rows) > 0
    # without --json: the counts per split and one line saying the quota was cut
    r = runner.invoke(app, ["build-dataset", "-d", str(tmp_path / "ds")])
    assert r.exit_code == 0, r.output
    n = len(rows)
    assert f"instructions per split: train {n} rows ({n} distinct), val 0, test 0" in r.stdout
    cut_lines = [ln for ln in r.stdout.splitlines() if "few scenes" in ln]
    assert len(cut_lines) == 1 and "quotas cut" in cut_lines[0], r.stdout
    assert "existence train 2400 -> " in cut_lines[0] and "record more scenes" in cut_lines[0]


def _old_generate(ds: Dataset, scenes: list[dict[str, Any]]) -> list[Instruction]:
    """The quota filling as it was before the few-scenes cap (the reference it must keep)."""
    m = ds.manifest
    assert m.instructions is not None
    out: list[Instruction] = []
    for itype, counts in m.instructions.counts.items():
        types = {st.id for st in m.scene_types if st.instruction_type == itype}
        for split in SPLITS:
            pool = [s for s in scenes if s["scene_type"] in types and s["split"] == split]
            want = getattr(counts, split)
            tpls = templates_for(m, itype, split)
            got: list[Instruction] = []
            for round_ in range(8):
                need = want - len(got)
                if need <= 0 or not pool:
                    break
                able = []
                for s, n in zip(pool, quota(need, len(pool)), strict=True):
                    if n == 0:
                        continue
                    rng = np.random.default_rng(
                        stable_seed(m.provenance.seed, "instr", s["scene_id"], itype, round_)
                    )
                    new = generate_for_scene(s["scene_id"], s["layout"], m, itype, n, tpls, rng,
                                             TRAIN_DIRECTIONAL_SHARE if split == "train"
                                             else None)  # fmt: skip
                    got.extend(new)
                    if new:
                        able.append(s)
                pool = able
            out.extend(got[:want])
    return out


def test_enough_scenes_same_instructions_as_before(tmp_path: Path) -> None:
    """Where the scenes can fill every quota without repeats, the cap never binds: the very
    rows the generator always gave (trained models and published numbers stay)."""
    ds = Dataset(tmp_path / "ds", paper_manifest(seed=3))
    write_toy_scenes(ds, {"train": 30, "val": 4, "test": 6})
    scenes = _scene_rows(ds, None)
    cuts: list[dict[str, Any]] = []
    new = generate_instructions(ds, scenes, cuts)
    assert cuts == [] and len(new) == 10692
    assert new == _old_generate(ds, scenes)


def test_distinct_for_scene_is_what_the_generator_can_draw(tmp_path: Path) -> None:
    """The distinct instructions of a scene are the sentences the random draw can give."""
    from avgcli.grounding.instructions import distinct_for_scene

    ds = Dataset(tmp_path / "ds", paper_manifest(seed=3))
    write_toy_scenes(ds, {"train": 1, "test": 1})
    m = ds.manifest
    for s in _scene_rows(ds, None):
        itype = m.scene_type(s["scene_type"]).instruction_type
        tpls = templates_for(m, itype, s["split"])
        every = distinct_for_scene(s["scene_id"], s["layout"], m, itype, tpls)
        assert len({x.text for x in every}) == len(every)
        drawn = generate_for_scene(s["scene_id"], s["layout"], m, itype, 4000, tpls,
                                   np.random.default_rng(0), TRAIN_DIRECTIONAL_SHARE)  # fmt: skip
        drawn_texts, every_texts = {x.text for x in drawn}, {x.text for x in every}
        assert drawn_texts <= every_texts, s["scene_id"]  # nothing the count leaves out
        assert len(drawn_texts) >= 0.95 * len(every_texts), s["scene_id"]  # rare ones aside
        by_text = {x.text: x for x in every}
        assert all(x == by_text[x.text] for x in drawn)
