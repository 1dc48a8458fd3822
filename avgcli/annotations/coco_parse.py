"""COCO -> layouts: reading and checking a labelled COCO file (the format, the category and
attribute names: :mod:`avgcli.annotations.coco`).

:func:`parse_coco` turns every image into a :class:`CocoScene` and every problem into one line
naming the image and the annotation id; :func:`fill_positions` computes the robot-frame
positions a labeller leaves out from the depth image and the camera.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from avgcli.annotations.coco import (
    ATTRIBUTES,
    BORDER_SLACK,
    CLUTTER,
    bowl_colours,
    landmark_classes,
    parse_scene_name,
)
from avgcli.layout import BOTTLE, BOWL, Layout, SceneObject
from avgcli.manifest.schema import SPLITS, Camera, Manifest


@dataclass
class CocoScene:
    """One image of a COCO file, parsed. ``layout`` positions may be NaN (no ``x_m``...):
    :func:`fill_positions` computes them from depth."""

    image_id: int
    file_name: str
    width: int
    height: int
    scene_type: int | None
    index: int | None
    split: str | None
    layout: Layout
    seed: int | None = None
    keys: dict[str, Any] = field(default_factory=dict)

    @property
    def where(self) -> str:
        return f"image {self.image_id} ({self.file_name})"


def read_attributes(ann: dict[str, Any]) -> dict[str, Any]:
    """An annotation's attributes from CVAT's ``attributes`` dict or FiftyOne's top-level
    keys (CVAT wins where both are given). Empty strings count as absent."""
    out: dict[str, Any] = {}
    for k in ATTRIBUTES:
        if k in ann and k not in ("id",):
            out[k] = ann[k]
    nested = ann.get("attributes")
    if isinstance(nested, dict):
        out.update({k: v for k, v in nested.items() if k in ATTRIBUTES})
    return {k: v for k, v in out.items() if not (isinstance(v, str) and v.strip() == "")}


def _float(v: Any) -> float:
    f = float(v)
    if not math.isfinite(f):
        raise ValueError(v)
    return f


def _bool(v: Any) -> bool:
    if isinstance(v, bool):
        return v
    s = str(v).strip().lower()
    if s in ("true", "1", "yes", "y"):
        return True
    if s in ("false", "0", "no", "n"):
        return False
    raise ValueError(v)


def _split_category(name: str) -> tuple[str, str | None]:
    """Label Studio's ``bottle/rice`` -> ``("bottle", "rice")``."""
    if "/" in name:
        head, tail = name.split("/", 1)
        return head.strip().lower(), tail.strip() or None
    return name.strip().lower(), None


class _Problems(list[str]):
    def add(self, where: str, ann_id: Any, text: str) -> None:
        self.append(f"{where}, annotation {ann_id}: {text}" if ann_id is not None else
                    f"{where}: {text}")  # fmt: skip


def _content_name(m: Manifest, value: str) -> str | None:
    v = value.strip().lower()
    for c in m.contents:
        if v in (c.name.lower(), c.display.lower()):
            return c.name
    return None


def _parse_object(
    ann: dict[str, Any], cat_name: str, m: Manifest, sc: CocoScene, problems: _Problems
) -> SceneObject | None:
    aid = ann.get("id")
    cls, extra = _split_category(cat_name)
    attrs = read_attributes(ann)
    if extra is not None:
        attrs.setdefault("contents" if cls == BOTTLE else "colour" if cls == BOWL else "class",
                         extra)  # fmt: skip
    bbox = ann.get("bbox")
    try:
        x, y, w, h = (_float(v) for v in bbox)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        problems.add(sc.where, aid, f"bbox {bbox!r} is not [x, y, width, height] in pixels")
        return None
    if w <= 0 or h <= 0:
        problems.add(sc.where, aid, f"box {[x, y, w, h]} is empty (width and height must be > 0)")
        return None
    s = BORDER_SLACK
    if x < -s or y < -s or x + w > sc.width + s or y + h > sc.height + s:
        problems.add(sc.where, aid, f"box [x, y, w, h] = {[x, y, w, h]} lies outside the "
                     f"{sc.width}x{sc.height} image")  # fmt: skip
        return None
    box = (max(x, 0.0), max(y, 0.0), min(x + w, float(sc.width)), min(y + h, float(sc.height)))
    try:
        nums = {k: _float(attrs[k]) for k in ATTRIBUTES if k in attrs and k.endswith(
            ("_u", "_v", "_m", "_rad", "fill", "fraction"))}  # fmt: skip
        referable = _bool(attrs["referable"]) if "referable" in attrs else cls != CLUTTER
    except ValueError as e:
        problems.add(sc.where, aid, f"attribute value {e.args[0]!r} is not a number / boolean")
        return None
    contents = None
    if cls == BOTTLE:
        if "contents" not in attrs:
            problems.add(sc.where, aid, "bottle has no contents; set its 'contents' attribute "
                         f"to one of {', '.join(m.content_names)}")  # fmt: skip
            return None
        contents = _content_name(m, str(attrs["contents"]))
        if contents is None:
            problems.add(sc.where, aid, f"unknown contents {attrs['contents']!r}; use one of "
                         f"{', '.join(m.content_names)}")  # fmt: skip
            return None
    elif "contents" in attrs:
        problems.add(sc.where, aid, f"a {cls} has no contents (only bottles do)")
        return None
    fill = nums.get("fill")
    if fill is not None and not 0.0 <= fill <= 1.0:
        problems.add(sc.where, aid, f"fill {fill} must lie within 0..1 (a fraction)")
        return None
    vis = nums.get("visible_fraction", 1.0)
    if not 0.0 <= vis <= 1.0:
        problems.add(sc.where, aid, f"visible_fraction {vis} must lie within 0..1")
        return None
    colour = str(attrs["colour"]).strip() if "colour" in attrs else None
    if cls == BOWL and colour is not None and colour.lower() not in bowl_colours(m):
        problems.add(sc.where, aid, f"unknown bowl colour {colour!r}; use one of "
                     f"{', '.join(bowl_colours(m))}")  # fmt: skip
        return None
    nan = float("nan")
    return SceneObject(
        id=str(attrs.get("object_id", "")),
        cls=str(attrs.get("class", CLUTTER)) if cls == CLUTTER else cls,
        box=box,
        centre=(nums.get("centre_u", (box[0] + box[2]) / 2),
                nums.get("centre_v", (box[1] + box[3]) / 2)),
        position=(nums.get("x_m", nan), nums.get("y_m", nan), nums.get("z_m", nan)),
        size=(nums.get("length_m", 0.0), nums.get("width_m", 0.0), nums.get("height_m", 0.0)),
        yaw=nums.get("yaw_rad", 0.0),
        colour=colour.lower() if cls == BOWL and colour else colour,
        contents=contents,
        fill=fill,
        on=str(attrs["on_top_of"]).strip() if "on_top_of" in attrs else None,
        in_bowl=str(attrs["in_bowl"]).strip() if "in_bowl" in attrs else None,
        referable=referable,
        visible_fraction=vis,
    )


def _resolve_refs(
    sc: CocoScene, ann_ids: list[Any], problems: _Problems, quiet: bool = False
) -> None:
    """Give objects without ``object_id`` one (``<class>_<k>``), check ids are unique, and
    resolve ``on_top_of`` / ``in_bowl`` given as a class name to that object's id."""
    objs = sc.layout.objects
    taken = {o.id for o in objs if o.id}
    seen: dict[str, Any] = {}
    for o, aid in zip(objs, ann_ids, strict=True):
        if o.id in seen:
            problems.add(sc.where, aid, f"object_id {o.id!r} is used twice "
                         f"(also by annotation {seen[o.id]})")  # fmt: skip
        elif o.id:
            seen[o.id] = aid
    counts: dict[str, int] = {}
    for o in objs:
        if not o.id:
            k = counts.get(o.cls, 0)
            while f"{o.cls}_{k}" in taken:
                k += 1
            o.id = f"{o.cls}_{k}"
            taken.add(o.id)
            counts[o.cls] = k + 1
    ids = {o.id for o in objs}
    for o, aid in zip(objs, ann_ids, strict=True):
        for key, want in (("on", None), ("in_bowl", BOWL)):
            ref = getattr(o, key)
            if ref is None or ref in ids:
                continue
            same = [p for p in objs if p.cls == ref.lower() and p is not o]
            if len(same) == 1 and (want is None or same[0].cls == want):
                setattr(o, key, same[0].id)
                continue
            name = "on_top_of" if key == "on" else key
            if quiet:  # the object it names may be one that was refused
                continue
            problems.add(sc.where, aid, f"{name} {ref!r} names no single object of this image "
                         "(give its object_id or a class that occurs once)")  # fmt: skip
        if o.in_bowl is not None and o.in_bowl in ids:
            target = next(p for p in objs if p.id == o.in_bowl)
            if target.cls != BOWL:
                problems.add(sc.where, aid, f"in_bowl {o.in_bowl!r} is a {target.cls}, not a bowl")


def parse_coco(doc: Any, m: Manifest, source: str) -> tuple[list[CocoScene], list[str]]:
    """Every image of a COCO document as a :class:`CocoScene`, plus one line per problem
    (naming the image and annotation id). Objects keep the file's annotation order."""
    problems = _Problems()
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        return [], [f"{source}: not a COCO detection file (no 'images' list)"]
    cats = {c.get("id"): str(c.get("name", "")) for c in doc.get("categories") or []
            if isinstance(c, dict)}  # fmt: skip
    scenes: dict[Any, CocoScene] = {}
    for img in doc["images"]:
        if not isinstance(img, dict) or "id" not in img:
            problems.append(f"{source}: an image entry has no 'id'")
            continue
        name = str(img.get("file_name", ""))
        where = f"image {img['id']} ({name})"
        try:
            w, h = int(img["width"]), int(img["height"])
        except (KeyError, TypeError, ValueError):
            problems.append(f"{where}: no integer width and height")
            continue
        parsed = parse_scene_name(name)
        st, idx, split = parsed if parsed else (None, None, None)
        sid = img.get("scene_id")
        if isinstance(sid, str) and re.fullmatch(r"\d+/\d+", sid):
            st, idx = (int(p) for p in sid.split("/"))
        if img.get("scene_type") is not None:
            st = int(img["scene_type"])
        if img.get("split") in SPLITS:
            split = img["split"]
        if img["id"] in scenes:
            problems.append(f"{where}: image id {img['id']} is used twice")
            continue
        scenes[img["id"]] = CocoScene(
            image_id=img["id"], file_name=name, width=w, height=h, scene_type=st, index=idx,
            split=split, layout=Layout(scene_type=st or 0, image_size=(w, h)),
            seed=img.get("seed") if isinstance(img.get("seed"), int) else None, keys=img,
        )  # fmt: skip
    ann_ids: dict[Any, list[Any]] = {k: [] for k in scenes}
    known = {BOTTLE, BOWL, *landmark_classes(m), CLUTTER}
    unknown: dict[Any, list[tuple[CocoScene, Any]]] = {}
    refused: set[Any] = set()
    for ann in doc.get("annotations") or []:
        if not isinstance(ann, dict):
            problems.append(f"{source}: an annotation is not an object")
            continue
        sc = scenes.get(ann.get("image_id"))
        if sc is None:
            problems.append(f"annotation {ann.get('id')}: its image_id {ann.get('image_id')!r} "
                            "is not among the file's images")  # fmt: skip
            continue
        if ann.get("category_id") not in cats:
            problems.add(sc.where, ann.get("id"), f"unknown category id "
                         f"{ann.get('category_id')!r} (not in the file's categories)")  # fmt: skip
            continue
        if _split_category(cats[ann["category_id"]])[0] not in known:
            unknown.setdefault(ann["category_id"], []).append((sc, ann.get("id")))
            refused.add(sc.image_id)
            continue
        n_before = len(problems)
        obj = _parse_object(ann, cats[ann["category_id"]], m, sc, problems)
        if obj is not None:
            sc.layout.objects.append(obj)
            ann_ids[sc.image_id].append(ann.get("id"))
        elif len(problems) > n_before:
            refused.add(sc.image_id)
    for cid, uses in unknown.items():  # one line per unknown category
        sc, aid = uses[0]
        more = f" (and {len(uses) - 1} more annotations)" if len(uses) > 1 else ""
        problems.add(sc.where, aid, f"unknown category {cats[cid]!r}{more}; avg knows "
                     f"{', '.join(sorted(known))}")  # fmt: skip
    for key, sc in scenes.items():
        _resolve_refs(sc, ann_ids[key], problems, quiet=key in refused)
    return list(scenes.values()), list(problems)


#: Depth band, metres, above which a pixel counts as part of an object's top.
TOP_BAND = 0.01


def fill_positions(layout: Layout, camera: Camera, depth_m: np.ndarray | None) -> None:
    """Set every NaN ``position`` (the object's top centre, robot frame, metres) from the
    depth image ``depth_m`` (``(H, W)`` metres along the optical axis, 0 = invalid).

    The top's depth is the 5th percentile of the valid depths inside the box (a bottle's cap,
    a bowl's rim; a low percentile rather than the minimum, so that a few noisy pixels do not
    count); its pixel is the centroid of the box's pixels within :data:`TOP_BAND` of that
    depth (for a bowl, whose top is its widest part, the object's centre). Without valid depth
    (``depth_m`` ``None`` or 0 there) the centre's ray meets the table plane ``z = 0``."""
    from avgcli.camera import pixel_to_robot, table_depth

    for o in layout.objects:
        if all(math.isfinite(v) for v in o.position):
            continue
        uv = np.array([o.centre], dtype=np.float64)
        d = float("nan")
        if depth_m is not None:
            x0, y0, x1, y1 = (max(round(float(v)), 0) for v in o.box)
            patch = depth_m[y0 : max(y1, y0 + 1), x0 : max(x1, x0 + 1)]
            valid = patch[patch > 0]
            if valid.size:
                d = float(np.percentile(valid, 5))
                # the top's own pixels (within TOP_BAND of it): their centroid is the top
                # centre, which for a tall object seen off-axis is not the box's centre (a
                # bowl's top is its rim, widest part of the bowl: its box centre is better)
                if o.cls != BOWL:
                    rows, cols = np.nonzero((patch > 0) & (patch <= d + TOP_BAND))
                    uv = np.array([[x0 + cols.mean(), y0 + rows.mean()]])
        if not math.isfinite(d):
            d = float(table_depth(camera, uv)[0])
        p = pixel_to_robot(camera, uv, np.array([d]))[0]
        o.position = (float(p[0]), float(p[1]), float(p[2]))
