"""Scene layouts <-> COCO detection files (what ``avg export`` writes and
``avg build-dataset --import-annotations`` reads).

One COCO *image* per scene, one *annotation* per object, one *category* per object class of the
manifest: ``bottle``, ``bowl``, each landmark of the scene types, and ``clutter`` for the
distractors no instruction names (their own class, e.g. ``pen``, in the ``class`` attribute).
Boxes are COCO's ``[x, y, width, height]`` in image pixels (x right, y down), the layout's
``(x0, y0, x1, y1)`` being ``(x, y, x + width, y + height)``.

What a box cannot say travels as attributes (docs/annotate.md lists them): ``contents`` and
``fill`` of a bottle, ``colour`` of a bowl, ``on_top_of`` and ``in_bowl`` (another object's
``object_id``, or its class when only one object of that class is in the image), ``object_id``,
``referable``, ``visible_fraction``, and the geometry avg itself writes for a lossless round
trip (``centre_u``/``centre_v`` pixels, ``x_m``/``y_m``/``z_m`` the robot-frame top centre in
metres, ``length_m``/``width_m``/``height_m``, ``yaw_rad``); a missing centre is the box's
centre, a missing position is computed from the depth image
(:func:`avgcli.annotations.coco_parse.fill_positions`).

Reading (:mod:`avgcli.annotations.coco_parse`) takes attributes in the forms the tools
export: CVAT's ``"attributes": {...}``, FiftyOne's keys on the annotation itself, and Label
Studio's label names ``bottle/<contents>`` and ``bowl/<colour>`` (its COCO export carries no
attributes). Every image carries its scene id, scene type and split as keys of the image entry
and in its file name (``scene-<type>-<index>-<split>.png``), because CVAT and Label Studio drop
the extra keys but keep (a prefixed or re-foldered form of) the file name.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from avgcli.layout import BOTTLE, BOWL, Layout, SceneObject
from avgcli.manifest.schema import Manifest

CLUTTER = "clutter"
#: Attributes avg reads and writes, in the order they are written.
ATTRIBUTES = (
    "object_id", "contents", "fill", "colour", "on_top_of", "in_bowl", "referable",
    "visible_fraction", "class", "centre_u", "centre_v", "x_m", "y_m", "z_m",
    "length_m", "width_m", "height_m", "yaw_rad",
)  # fmt: skip
#: Attributes tools add on their own and avg ignores.
TOOL_ATTRIBUTES = ("occluded", "rotation", "track_id", "keyframe", "score", "prelabel")
#: Slack on the image border for boxes, pixels (tools round to a few decimals).
BORDER_SLACK = 0.5
_NAME = re.compile(r"scene[-_](\d+)[-_](\d+)(?:[-_](train|val|test))?", re.IGNORECASE)


# -- categories and names ------------------------------------------------------------------
def landmark_classes(m: Manifest) -> list[str]:
    """Every landmark class of the manifest's scene types, sorted."""
    return sorted({lm for st in m.scene_types for lm in st.layout.landmarks})


def bowl_colours(m: Manifest) -> list[str]:
    return sorted({c for st in m.scene_types for c in st.layout.bowl_colours})


def categories(m: Manifest) -> list[dict[str, Any]]:
    """COCO categories: ``bottle`` (id 1), ``bowl`` (2), the landmarks (3...), ``clutter``."""
    names = [BOTTLE, BOWL, *landmark_classes(m), CLUTTER]
    kinds = ["object", "object", *["landmark"] * (len(names) - 3), CLUTTER]
    return [
        {"id": i + 1, "name": n, "supercategory": k}
        for i, (n, k) in enumerate(zip(names, kinds, strict=True))
    ]


def scene_stem(scene_type: int, index: int, split: str | None) -> str:
    """The exported file name stem of a scene: ``scene-3-00012-test``."""
    return f"scene-{scene_type}-{index:05d}" + (f"-{split}" if split else "")


def parse_scene_name(name: str) -> tuple[int, int, str | None] | None:
    """``(scene_type, index, split or None)`` from a file name holding ``scene-<t>-<i>[-<split>]``
    anywhere in its last part (tools prefix hashes or change the folder), else ``None``."""
    base = re.split(r"[\\/]", name)[-1]
    hit = _NAME.search(base)
    if hit is None:
        return None
    split = hit.group(3).lower() if hit.group(3) else None
    return int(hit.group(1)), int(hit.group(2)), split


# -- layout -> COCO ------------------------------------------------------------------------
def _category_of(obj: SceneObject, by_name: dict[str, int]) -> tuple[int, str | None]:
    if obj.cls in by_name and obj.cls != CLUTTER:
        return by_name[obj.cls], None
    return by_name[CLUTTER], obj.cls


def object_attributes(obj: SceneObject, clutter_class: str | None) -> dict[str, Any]:
    """The attributes of one object, CVAT style (text, number or checkbox values)."""
    a: dict[str, Any] = {
        "object_id": obj.id,
        "contents": obj.contents or "",
        "fill": obj.fill,
        "colour": obj.colour or "",
        "on_top_of": obj.on or "",
        "in_bowl": obj.in_bowl or "",
        "referable": bool(obj.referable),
        "visible_fraction": float(obj.visible_fraction),
        "class": clutter_class or "",
        "centre_u": float(obj.centre[0]),
        "centre_v": float(obj.centre[1]),
        "x_m": float(obj.position[0]),
        "y_m": float(obj.position[1]),
        "z_m": float(obj.position[2]),
        "length_m": float(obj.size[0]),
        "width_m": float(obj.size[1]),
        "height_m": float(obj.size[2]),
        "yaw_rad": float(obj.yaw),
    }
    return {k: v for k, v in a.items() if v is not None}


def layout_annotations(
    layout: Layout, image_id: int, cats: list[dict[str, Any]], first_id: int
) -> list[dict[str, Any]]:
    """One COCO annotation per object of ``layout`` (ids from ``first_id`` on)."""
    by_name = {c["name"]: c["id"] for c in cats}
    out = []
    for k, o in enumerate(layout.objects):
        cat, clutter_class = _category_of(o, by_name)
        x0, y0, x1, y1 = (float(v) for v in o.box)
        out.append(
            {
                "id": first_id + k,
                "image_id": image_id,
                "category_id": cat,
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": (x1 - x0) * (y1 - y0),
                "iscrowd": 0,
                "segmentation": [],
                "attributes": object_attributes(o, clutter_class),
            }
        )
    return out


def prediction_annotations(
    boxes: np.ndarray,
    scores: np.ndarray,
    classes: list[str],
    image_id: int,
    cats: list[dict[str, Any]],
    first_id: int,
) -> list[dict[str, Any]]:
    """Draft annotations from a model's detections: ``boxes`` ``(N, 4)`` pixels
    ``(x0, y0, x1, y1)``, ``scores`` ``(N,)`` in [0, 1], ``classes`` ``(N,)`` class names.
    Each carries ``score`` and the attribute ``prelabel: true``; contents are left empty, so
    an import refuses a draft bottle nobody labelled."""
    by_name = {c["name"]: c["id"] for c in cats}
    out = []
    for k, (b, s, cls) in enumerate(zip(boxes, scores, classes, strict=True)):
        x0, y0, x1, y1 = (float(v) for v in b)
        known = cls in by_name and cls != CLUTTER
        attrs: dict[str, Any] = {"prelabel": True, "score": round(float(s), 4)}
        if not known:
            attrs["class"] = cls
        out.append(
            {
                "id": first_id + k,
                "image_id": image_id,
                "category_id": by_name[cls] if known else by_name[CLUTTER],
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": (x1 - x0) * (y1 - y0),
                "iscrowd": 0,
                "segmentation": [],
                "score": round(float(s), 4),
                "attributes": attrs,
            }
        )
    return out
