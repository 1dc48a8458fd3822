"""The annotation round trip: `avg export --format coco`, a labelling tool, and
`avg build-dataset --import-annotations` (docs/annotate.md)."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from avgcli.annotations.coco import parse_scene_name
from avgcli.annotations.coco_parse import parse_coco, read_attributes
from avgcli.cli.main import app
from avgcli.grounding.evaluate import evaluate_grounding
from avgcli.manifest.io import Dataset
from avgcli.pipeline.init import run_init
from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

from .helpers import cli_json, one_error_line, toy_scenes

pytest.importorskip("pycocotools", reason="install pycocotools (a core dependency of avg)")
runner = CliRunner()


def cvat_form(doc: dict[str, Any]) -> dict[str, Any]:
    """What CVAT's "COCO 1.0" export gives back for an imported avg export: the extra image
    keys gone, file names without folder, its own annotation and category ids (here in
    another order), attributes under "attributes" with text ones as strings plus CVAT's
    occluded/rotation, supercategory empty."""
    cats = list(reversed(doc["categories"]))
    new_id = {c["id"]: 100 + k for k, c in enumerate(cats)}
    out = {
        "licenses": [{"name": "", "id": 0, "url": ""}],
        "info": {"contributor": "", "date_created": "", "description": "", "url": "",
                 "version": "", "year": ""},
        "categories": [{"id": new_id[c["id"]], "name": c["name"], "supercategory": ""}
                       for c in cats],
        "images": [{"id": im["id"], "width": im["width"], "height": im["height"],
                    "file_name": Path(im["file_name"]).name, "license": 0, "flickr_url": "",
                    "coco_url": "", "date_captured": 0} for im in doc["images"]],
        "annotations": [],
    }
    for k, a in enumerate(doc["annotations"]):
        attrs: dict[str, Any] = {"occluded": False, "rotation": 0.0}
        for name, v in a["attributes"].items():
            attrs[name] = v if isinstance(v, bool) or name in ("fill", "visible_fraction") \
                else str(v)  # fmt: skip
        out["annotations"].append({
            "id": k + 1, "image_id": a["image_id"], "category_id": new_id[a["category_id"]],
            "segmentation": [], "area": a["area"], "bbox": a["bbox"], "iscrowd": 0,
            "attributes": attrs,
        })  # fmt: skip
    return out


@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return toy_scenes(tmp_path_factory.mktemp("coco_toy"), {"train": 3, "val": 1, "test": 1})


@pytest.fixture(scope="module")
def trained(toy: Dataset) -> Path:
    cfg = TrainGroundingConfig(dataset=toy.root, epochs=1, seed=0, images_per_step=8)
    return Path(run_train_grounding(cfg)["model_dir"])


@pytest.fixture(scope="module")
def exported(toy: Dataset, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("coco_export")
    r = runner.invoke(app, ["export", "-d", str(toy.root), "--format", "coco", "--out",
                            str(out), "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)
    assert res["images"] == 30 and res["labelled"] == 30 and res["unlabelled"] == 0
    cvat = cvat_form(json.loads((out / "annotations.json").read_text()))
    (out / "cvat.json").write_text(json.dumps(cvat))
    return out


@pytest.fixture(scope="module")
def reimported(
    toy: Dataset, exported: Path, tmp_path_factory: pytest.TempPathFactory
) -> Dataset:
    fresh = tmp_path_factory.mktemp("coco_fresh") / "ds"
    run_init(fresh, toy.root)
    r = runner.invoke(app, ["build-dataset", "-d", str(fresh), "--import-annotations",
                            str(exported / "cvat.json"), "--images", str(exported / "images"),
                            "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)
    assert res["annotations"]["scenes"] == 30 and res["annotations"]["new"] == 30
    assert res["tables"]["scenes"]["rows"] == 30
    return Dataset.open(fresh)


# -- export -----------------------------------------------------------------------------------
def test_export_loads_in_pycocotools(toy: Dataset, exported: Path) -> None:
    from pycocotools.coco import COCO

    coco = COCO(str(exported / "annotations.json"))
    names = [c["name"] for c in coco.loadCats(coco.getCatIds())]
    assert names[:2] == ["bottle", "bowl"] and names[-1] == "clutter"
    assert len(coco.getImgIds()) == 30
    img = coco.loadImgs([1])[0]
    assert {"scene_id", "scene_type", "split", "depth_file"} <= set(img)
    assert (exported / img["file_name"]).is_file() and (exported / img["depth_file"]).is_file()
    assert parse_scene_name(img["file_name"]) == (
        img["scene_type"], int(img["scene_id"].split("/")[1]), img["split"])  # fmt: skip
    n_objects = sum(len(json.loads(toy.path(r.sidecar).read_text())["layout"]["objects"])
                    for r in toy.manifest.recordings)  # fmt: skip
    assert len(coco.getAnnIds()) == n_objects
    bottle = coco.loadAnns(coco.getAnnIds(catIds=[1]))[0]
    assert bottle["attributes"]["contents"] in toy.manifest.content_names
    labels = json.loads((exported / "cvat_labels.json").read_text())
    assert {a["name"] for a in labels[0]["attributes"]} >= {"contents", "fill", "on_top_of"}
    assert "bottle/hawthorn" in (exported / "label_studio.xml").read_text()


def test_export_split_and_bad_options(toy: Dataset, tmp_path: Path) -> None:
    r = runner.invoke(app, ["export", "-d", str(toy.root), "--out", str(tmp_path / "t"),
                            "--split", "test", "--json"])  # fmt: skip
    assert r.exit_code == 0 and cli_json(r.stdout)["images"] == 6
    for args, needle in ((["--format", "voc"], "--format"), (["--split", "dev"], "--split")):
        r = runner.invoke(app, ["export", "-d", str(toy.root), "--out", str(tmp_path / "x"),
                                *args])  # fmt: skip
        assert r.exit_code == 2 and needle in one_error_line(r.output)
        assert not (tmp_path / "x").exists()


# -- the round trip ---------------------------------------------------------------------------
def _layouts(ds: Dataset) -> dict[str, dict[str, Any]]:
    out = {}
    for r in ds.manifest.recordings:
        lay = json.loads(ds.path(r.sidecar).read_text())["layout"]
        lay.pop("seed")
        out[r.id] = lay
    return out


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and math.isclose(a, b, abs_tol=1e-6)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    return bool(a == b)


def test_cvat_round_trip_same_layouts_tables_instructions(
    toy: Dataset, reimported: Dataset
) -> None:
    a, b = _layouts(toy), _layouts(reimported)
    assert a.keys() == b.keys()
    for k in a:
        assert _close(a[k], b[k]), k
    ta = pq.read_table(toy.path(toy.manifest.tables["scenes"].path)).to_pylist()
    tb = pq.read_table(reimported.path(reimported.manifest.tables["scenes"].path)).to_pylist()
    for ra, rb in zip(ta, tb, strict=True):
        assert rb["seed"] is None  # CVAT drops the simulator's seed with the image keys
        ra.pop("seed"), rb.pop("seed")
        assert ra == rb
    ia = pq.read_table(toy.path(toy.manifest.tables["instructions"].path)).to_pylist()
    ib = pq.read_table(
        reimported.path(reimported.manifest.tables["instructions"].path)).to_pylist()  # fmt: skip
    assert len(ia) > 0 and ia == ib


def test_round_trip_same_grounding_tra(
    toy: Dataset, reimported: Dataset, trained: Path, tmp_path: Path
) -> None:
    before = evaluate_grounding(toy, trained)
    after = evaluate_grounding(reimported, trained)
    assert before["n"] == after["n"] and sum(before["n"].values()) > 0
    for key in ("tra", "tra_by_type", "tra_all", "map", "map50"):
        assert _close(before[key], after[key]), key
    r = runner.invoke(app, ["eval-offline", "-d", str(reimported.root), "--grounding-only",
                            "--grounding-model", str(trained), "--report", str(tmp_path / "r"),
                            "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    g = cli_json(r.stdout)["grounding"]
    assert g["tra"] == before["tra"] and "map" in g and "map50" in g


def test_import_into_recorded_data_set_matches_recordings(
    toy: Dataset, exported: Path, tmp_path: Path
) -> None:
    """Importing into the data set the scenes were recorded in rewrites their layouts only
    (file names as Label Studio gives them: a hash prefix, another folder)."""
    import shutil

    ds_dir = tmp_path / "same"
    shutil.copytree(toy.root, ds_dir)
    doc = json.loads((exported / "annotations.json").read_text())
    for im in doc["images"]:
        im["file_name"] = "/data/upload/7/1a2b3c4d-" + Path(im["file_name"]).name
        for k in ("scene_id", "scene_type", "split"):
            im.pop(k)
    (tmp_path / "ls.json").write_text(json.dumps(doc))
    r = runner.invoke(app, ["build-dataset", "-d", str(ds_dir), "--import-annotations",
                            str(tmp_path / "ls.json"), "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)["annotations"]
    assert res["matched"] == 30 and res["new"] == 0
    again = Dataset.open(ds_dir)
    assert again.manifest.tables["instructions"].sha256 == toy.manifest.tables[
        "instructions"].sha256  # fmt: skip


def test_attribute_forms_fiftyone_and_label_studio(toy: Dataset, exported: Path) -> None:
    doc = json.loads((exported / "annotations.json").read_text())
    fo = copy.deepcopy(doc)
    for a in fo["annotations"]:
        a.update(a.pop("attributes"))  # FiftyOne: attributes as annotation keys
    s1, p1 = parse_coco(doc, toy.manifest, "avg")
    s2, p2 = parse_coco(fo, toy.manifest, "fiftyone")
    assert p1 == p2 == [] and [s.layout.to_json() for s in s1] == [s.layout.to_json() for s in s2]
    # Label Studio: no attributes, contents and colour in the label name
    ls = copy.deepcopy(doc)
    cats = {c["id"]: c["name"] for c in ls["categories"]}
    ls["categories"] = []
    for a in ls["annotations"]:
        attrs = a.pop("attributes")
        name = cats[a["category_id"]]
        if name in ("bottle", "bowl"):
            name += "/" + (attrs["contents"] if name == "bottle" else attrs["colour"])
        ids = {c["name"]: c["id"] for c in ls["categories"]}
        if name not in ids:
            ls["categories"].append({"id": len(ids) + 1, "name": name})
            ids[name] = len(ids) + 1
        a["category_id"] = ids[name]
    s3, p3 = parse_coco(ls, toy.manifest, "label-studio")
    assert p3 == []
    for x, y in zip(s1, s3, strict=True):
        assert [(o.cls, o.contents, o.colour, o.box) for o in x.layout.objects] == [
            (o.cls, o.contents, o.colour, o.box) for o in y.layout.objects]  # fmt: skip
    assert read_attributes({"attributes": {"contents": "", "fill": 0.5}}) == {"fill": 0.5}


# -- refusals ---------------------------------------------------------------------------------
def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".manifest.lock"}  # fmt: skip


def _first(doc: dict[str, Any], cat: str) -> dict[str, Any]:
    cid = next(c["id"] for c in doc["categories"] if c["name"] == cat)
    return next(a for a in doc["annotations"] if a["category_id"] == cid)


def _bad_unknown_category(doc: dict[str, Any], _: Path) -> str:
    next(c for c in doc["categories"] if c["name"] == "book")["name"] = "bokk"
    return "unknown category 'bokk'"


def _bad_contents(doc: dict[str, Any], _: Path) -> str:
    _first(doc, "bottle")["attributes"]["contents"] = "whisky"
    return "unknown contents 'whisky'"


def _bad_box(doc: dict[str, Any], _: Path) -> str:
    a = _first(doc, "bowl")
    a["bbox"] = [120.0, 10.0, 30.0, 20.0]
    return "outside the 128x128 image"


def _bad_no_contents(doc: dict[str, Any], _: Path) -> str:
    _first(doc, "bottle")["attributes"]["contents"] = ""
    return "bottle has no contents"


def _bad_truncated(doc: dict[str, Any], path: Path) -> str:
    text = json.dumps(doc)
    path.write_text(text[: len(text) // 2])
    return "not valid JSON"


def _bad_missing_image(doc: dict[str, Any], _: Path) -> str:
    doc["images"][0]["file_name"] = "scene-1-00099-train.png"
    return "image file not found"


@pytest.mark.parametrize(
    "spoil",
    [_bad_unknown_category, _bad_contents, _bad_box, _bad_no_contents, _bad_truncated,
     _bad_missing_image],
)
def test_bad_file_refused_in_one_line_nothing_written(
    toy: Dataset, exported: Path, tmp_path: Path, spoil: Any
) -> None:
    fresh = tmp_path / "ds"
    run_init(fresh, toy.root)
    before = _snapshot(fresh)
    doc = cvat_form(json.loads((exported / "annotations.json").read_text()))
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    needle = spoil(doc, path)
    if spoil is not _bad_truncated:
        path.write_text(json.dumps(doc))
    r = runner.invoke(app, ["build-dataset", "-d", str(fresh), "--import-annotations", str(path),
                            "--images", str(exported / "images")])  # fmt: skip
    line = one_error_line(r.output)
    assert r.exit_code == 2 and needle in line, line
    if spoil is not _bad_truncated:
        assert "image " in line and (spoil is _bad_missing_image or "annotation " in line)
    assert _snapshot(fresh) == before


def test_several_problems_one_line_each(toy: Dataset, exported: Path, tmp_path: Path) -> None:
    doc = cvat_form(json.loads((exported / "annotations.json").read_text()))
    _bad_contents(doc, tmp_path)
    _bad_box(doc, tmp_path)
    _, problems = parse_coco(doc, toy.manifest, "x")
    assert len(problems) == 2 and all("annotation " in p for p in problems)


# -- prelabels --------------------------------------------------------------------------------
def test_prelabel_drafts_for_unlabelled_scenes(
    toy: Dataset, trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    import numpy as np
    from pycocotools.coco import COCO

    ds_dir = tmp_path / "real"
    shutil.copytree(toy.root, ds_dir)
    ds = Dataset.open(ds_dir)
    real = [r for r in ds.manifest.recordings if r.split == "test"]
    for r in real:  # as `avg record --scene N --driver ur` leaves them: no layout
        meta = json.loads(ds.path(r.sidecar).read_text())
        meta["layout"] = None
        ds.path(r.sidecar).write_text(json.dumps(meta))
    r = runner.invoke(app, ["export", "-d", str(ds_dir), "--out", str(tmp_path / "a")])
    assert r.exit_code == 0 and "--prelabel" in r.output
    r = runner.invoke(app, ["export", "-d", str(ds_dir), "--out", str(tmp_path / "b"),
                            "--prelabel", "--model", "nope"])  # fmt: skip
    assert r.exit_code == 2 and "nope" in one_error_line(r.output)

    from avgcli.pipeline import export as export_step

    def fake(self: Any, rgb: np.ndarray, min_score: float) -> tuple:
        return (np.array([[10.0, 10.0, 24.0, 24.0], [40.0, 40.0, 62.0, 62.0]]),
                np.array([0.9, 0.7]), ["bottle", "bowl"])  # fmt: skip

    r = runner.invoke(app, ["export", "-d", str(ds_dir), "--out", str(tmp_path / "c"),
                            "--prelabel", "--model", str(trained), "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output  # the real model runs (what it finds is up to it)
    monkeypatch.setattr(export_step._Prelabeller, "__call__", fake)
    out = tmp_path / "d"
    r = runner.invoke(app, ["export", "-d", str(ds_dir), "--out", str(out), "--prelabel",
                            "--model", str(trained), "--json"])  # fmt: skip
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)
    assert res["prelabelled"] == len(real) and res["annotations"] > 2 * len(real)
    coco = COCO(str(out / "annotations.json"))
    drafts = [a for a in coco.dataset["annotations"] if a["attributes"].get("prelabel")]
    assert len(drafts) == 2 * len(real) and all(a["score"] > 0 for a in drafts)
    assert len(coco.loadRes(str(out / "predictions.json")).getAnnIds()) == 2 * len(real)
    # an unfinished draft (a bottle nobody gave contents) is refused on import
    r = runner.invoke(app, ["build-dataset", "-d", str(ds_dir), "--import-annotations",
                            str(out / "annotations.json")])  # fmt: skip
    assert r.exit_code == 2
    assert "bottle has no contents" in r.output and "annotation" in r.output


def test_scene_that_cannot_carry_its_instruction_is_reported(
    toy: Dataset, exported: Path, tmp_path: Path
) -> None:
    doc = cvat_form(json.loads((exported / "annotations.json").read_text()))
    bowl = next(c["id"] for c in doc["categories"] if c["name"] == "bowl")
    image = doc["images"][0]  # a type-1 (existence) scene: without bowls, no {dest}
    assert parse_scene_name(image["file_name"])[0] == 1
    doc["annotations"] = [a for a in doc["annotations"]
                          if not (a["image_id"] == image["id"] and a["category_id"] == bowl)]
    path = tmp_path / "nobowl.json"
    path.write_text(json.dumps(doc))
    fresh = tmp_path / "ds"
    run_init(fresh, toy.root)
    r = runner.invoke(app, ["build-dataset", "-d", str(fresh), "--import-annotations", str(path),
                            "--images", str(exported / "images"), "--json"])
    assert r.exit_code == 0, r.output
    res = cli_json(r.stdout)
    sid = "1/" + Path(image["file_name"]).stem.split("-")[2]
    unsupported = res["annotations"]["unsupported"]
    assert {"scene_id": sid, "instruction_type": "existence",
            "reason": "no bowl that a colour or a left/middle/right word picks out"} in unsupported
    assert res["tables"]["scenes"]["rows"] == 30  # reported, still in the data set
    rows = pq.read_table(fresh / "tables" / "instructions.parquet").to_pylist()
    assert not [x for x in rows if x["scene_id"] == sid]
    # the others reported are the toy scenes that never had an instruction
    before = {x["scene_id"] for x in pq.read_table(
        toy.path(toy.manifest.tables["instructions"].path)).to_pylist()}
    assert sid in before
    assert all(u["scene_id"] not in before for u in unsupported if u["scene_id"] != sid)
    r = runner.invoke(app, ["build-dataset", "-d", str(fresh), "--import-annotations", str(path),
                            "--images", str(exported / "images")])
    assert f"scene {sid} cannot carry its existence instruction" in r.output


def test_fill_positions_from_depth_and_table_plane() -> None:
    import numpy as np

    from avgcli.annotations.coco_parse import fill_positions
    from avgcli.camera import pixel_to_robot, table_depth
    from avgcli.layout import Layout, SceneObject
    from avgcli.manifest.paper import default_camera

    cam = default_camera(128, 128)
    nan = float("nan")
    bottle = SceneObject("bottle_0", "bottle", (40.0, 40.0, 60.0, 70.0), (50.0, 55.0),
                         (nan, nan, nan))
    bowl = SceneObject("bowl_0", "bowl", (80.0, 10.0, 110.0, 40.0), (95.0, 25.0), (nan, nan, nan))
    depth = np.full((128, 128), 1.0)
    depth[45:55, 44:56] = 0.89  # the cap: the top, off the box centre
    depth[10:40, 80:110] = 0.95
    fill_positions(Layout(1, [bottle, bowl], image_size=(128, 128)), cam, depth)
    want = pixel_to_robot(cam, np.array([[49.5, 49.5]]), np.array([0.89]))[0]
    assert np.allclose(bottle.position, want, atol=1e-9)
    assert np.allclose(bowl.position, pixel_to_robot(cam, np.array([[95.0, 25.0]]),
                                                     np.array([0.95]))[0])
    flat = SceneObject("book_0", "book", (0.0, 0.0, 10.0, 10.0), (5.0, 5.0), (nan, nan, nan))
    fill_positions(Layout(5, [flat], image_size=(128, 128)), cam, None)
    d = table_depth(cam, np.array([[5.0, 5.0]]))
    assert np.allclose(flat.position, pixel_to_robot(cam, np.array([[5.0, 5.0]]), d)[0])
    assert abs(flat.position[2]) < 1e-9  # on the table plane
