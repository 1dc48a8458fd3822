"""Tiny toy scenes for tests and quick experiments, written exactly as ``avg record --scene``.

Not the simulator: flat discs and boxes drawn with OpenCV, so that tests of the grounding
code need neither the renderer nor much time. Bottles are grey discs with a cap, bowls
coloured rings, landmarks coloured shapes; depth is the table plane minus object heights.
"""

from __future__ import annotations

import cv2
import numpy as np

from avgcli.layout import Layout, SceneObject
from avgcli.manifest.files import reindex, write_scene
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import SceneType
from avgcli.seeding import stable_seed

COLOURS = {
    "red": (200, 40, 40),
    "green": (40, 170, 60),
    "blue": (40, 70, 200),
    "yellow": (220, 200, 40),
    "purple": (140, 50, 160),
    "orange": (240, 130, 30),
}
LANDMARK_LOOK = {
    "banana": ((230, 210, 60), 34, 14),
    "book": ((120, 60, 30), 40, 30),
    "apple": ((190, 30, 40), 18, 18),
    "cup": ((230, 230, 230), 20, 20),
    "box": ((160, 120, 70), 30, 30),
}


def _free(boxes: list[tuple[float, ...]], box: tuple[float, ...], pad: float = 4.0) -> bool:
    for b in boxes:
        if not (box[2] + pad < b[0] or b[2] + pad < box[0] or box[3] + pad < b[1]):
            if not b[3] + pad < box[1]:
                return False
    return True


def sample_toy_layout(st: SceneType, contents: list[str], rng: np.random.Generator) -> Layout:
    """A toy layout following ``st.layout`` (counts, colours, landmarks, bottle-on-landmark);
    redrawn when the objects do not fit."""
    for _ in range(50):
        try:
            return _sample(st, contents, rng)
        except RuntimeError:
            continue
    raise RuntimeError("toy scene: objects never fit")  # pragma: no cover


def _sample(st: SceneType, contents: list[str], rng: np.random.Generator) -> Layout:
    rules = st.layout
    size = 128
    objs: list[SceneObject] = []
    boxes: list[tuple[float, ...]] = []

    def place(cls: str, w: float, h: float, y_range: tuple[float, float]) -> tuple[float, ...]:
        for _ in range(200):
            x = float(rng.uniform(4 + w / 2, size - 4 - w / 2))
            y = float(rng.uniform(max(y_range[0], 4 + h / 2), min(y_range[1], size - 4 - h / 2)))
            box = (x - w / 2, y - h / 2, x + w / 2, y + h / 2)
            if _free(boxes, box):
                boxes.append(box)
                return box
        raise RuntimeError(f"toy scene: no room for a {cls}")

    n_bowls = int(rng.integers(rules.bowls[0], rules.bowls[1] + 1))
    colours = rng.permutation(rules.bowl_colours)[:n_bowls]
    for i, c in enumerate(colours):
        b = place("bowl", 22, 22, (4, 48))
        objs.append(_obj(f"bowl_{i}", "bowl", b, str(c)))
    n_lm = int(rng.integers(rules.landmark_count[0], rules.landmark_count[1] + 1))
    lms: list[str] = []
    if rules.landmarks:
        lms = [str(c) for c in rng.permutation(rules.landmarks)[:n_lm]]
    for i, cls in enumerate(lms):
        _, w, h = LANDMARK_LOOK.get(str(cls), ((128, 128, 128), 24, 24))
        b = place(str(cls), w, h, (40, size))
        objs.append(_obj(f"{cls}_{i}", str(cls), b, None))
    n_b = int(rng.integers(rules.bottles[0], rules.bottles[1] + 1))
    pool = list(rng.choice(contents, n_b, replace=rules.duplicate_contents)) if contents else []
    on_lm = rules.bottle_on_landmark and n_lm > 0 and rng.random() < 0.5
    for i in range(n_b):
        if i == 0 and on_lm:
            lm = objs[n_bowls]
            cx, cy = (lm.box[0] + lm.box[2]) / 2, (lm.box[1] + lm.box[3]) / 2
            b = (cx - 7, cy - 7, cx + 7, cy + 7)
            o = _obj(f"bottle_{i}", "bottle", b, None, str(pool[i]) if pool else None)
            o.on = lm.id
        else:
            b = place("bottle", 14, 14, (40, size))
            o = _obj(f"bottle_{i}", "bottle", b, None, str(pool[i]) if pool else None)
        objs.insert(i, o)
    return Layout(scene_type=st.id, objects=objs, image_size=(size, size))


def _obj(
    oid: str, cls: str, box: tuple[float, ...], colour: str | None, contents: str | None = None
) -> SceneObject:
    x0, y0, x1, y1 = (float(v) for v in box)
    return SceneObject(
        id=oid,
        cls=cls,
        box=(x0, y0, x1, y1),
        centre=((x0 + x1) / 2, (y0 + y1) / 2),
        position=(0.0, 0.0, 0.0),
        colour=colour,
        contents=contents,
        fill=0.5 if cls == "bottle" else None,
    )


def render_toy(layout: Layout, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """RGB ``(H, W, 3)`` uint8 and depth ``(H, W)`` float32 metres of a toy layout."""
    w, h = layout.image_size
    rgb = np.full((h, w, 3), (150, 140, 120), np.uint8)
    rgb = np.clip(rgb + rng.normal(0, 4, rgb.shape), 0, 255).astype(np.uint8)
    depth = np.full((h, w), 1.0, np.float32)
    order = sorted(layout.objects, key=lambda o: (o.cls == "bottle", o.on is not None))
    for o in order:
        x0, y0, x1, y1 = (round(v) for v in o.box)
        c = (round((x0 + x1) / 2), round((y0 + y1) / 2))
        if o.cls == "bowl":
            col = COLOURS.get(o.colour or "", (100, 100, 100))
            cv2.circle(rgb, c, (x1 - x0) // 2, col, -1)
            cv2.circle(rgb, c, (x1 - x0) // 2 - 4, tuple(int(v * 0.7) for v in col), -1)
            cv2.circle(depth, c, (x1 - x0) // 2, 0.94, -1)
        elif o.cls == "bottle":
            cv2.circle(rgb, c, (x1 - x0) // 2, (235, 235, 240), -1)
            cv2.circle(rgb, c, (x1 - x0) // 5, (60, 60, 70), -1)
            cv2.circle(depth, c, (x1 - x0) // 2, 0.85, -1)
        else:
            col = LANDMARK_LOOK.get(o.cls, ((128, 128, 128), 0, 0))[0]
            cv2.rectangle(rgb, (x0, y0), (x1 - 1, y1 - 1), col, -1)
            cv2.rectangle(depth, (x0, y0), (x1 - 1, y1 - 1), 0.96, -1)
    return rgb, depth


def write_toy_scenes(ds: Dataset, per_split: dict[str, int], seed: int = 0) -> int:
    """Record ``per_split`` toy scenes of every scene type into ``ds`` (files + manifest index,
    as ``avg record --scene`` does); the camera is set to 128 x 128. Returns scenes written."""
    from avgcli.manifest.paper import default_camera

    ds.manifest.camera = default_camera(128, 128)
    contents = ds.manifest.content_names
    n = 0
    for st in ds.manifest.scene_types:
        idx = 0
        for split in ("train", "val", "test"):
            for _ in range(per_split.get(split, 0)):
                s = stable_seed(seed, "toy", st.id, idx)
                rng = np.random.default_rng(s)
                layout = sample_toy_layout(st, contents, rng)
                layout.seed = s
                rgb, depth = render_toy(layout, rng)
                write_scene(
                    ds,
                    st.id,
                    idx,
                    rgb,
                    depth,
                    ds.manifest.camera.depth_scale,
                    {
                        "split": split,
                        "seed": s,
                        "driver": "toy",
                        "layout": layout.to_json(),
                    },
                )
                idx += 1
                n += 1
    reindex(ds)
    return n
