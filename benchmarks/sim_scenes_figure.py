"""One simulated scene per paper scene type with boxes, plus depth (docs/img/sim_scenes.png).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/sim_scenes_figure.py [--seed 0] [--style default|clean]
        [--depth-type 5] [--time 200] [--out docs/img/sim_scenes.png]

Left: a 2 x 3 grid, scene types 1-6 of ``avgcli.manifest.paper`` rendered at the camera's
256 x 256 with every object's box (bottles white, bowls in their colour, landmarks cyan,
clutter grey and dashed). Right: the simulated Kinect depth image of one scene (top) and a
zoom on its bottle resting on a landmark (bottom: noise, 1 mm steps, holes in black).
With ``--time N`` it also prints the render time per scene on one thread (N renders).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import cv2
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle

from avgcli.drivers.sim.render import RenderStyle, colour_rgb, render
from avgcli.drivers.sim.scene import sample_layout
from avgcli.layout import Layout
from avgcli.manifest.paper import default_camera, paper_manifest, paper_scene_types

ROOT = Path(__file__).resolve().parents[1]


def _box_style(obj_cls: str, colour: str | None, referable: bool) -> dict[str, object]:
    if not referable:
        return {"edgecolor": (0.75, 0.75, 0.75), "linestyle": (0, (2, 1.5)), "linewidth": 0.8}
    if obj_cls == "bottle":
        return {"edgecolor": "white", "linewidth": 1.0}
    if obj_cls == "bowl":
        return {"edgecolor": tuple(colour_rgb(colour) / 255), "linewidth": 1.2}
    return {"edgecolor": "cyan", "linewidth": 1.0}


def _draw(ax: plt.Axes, rgb: np.ndarray, layout: Layout, title: str) -> None:
    ax.imshow(rgb, interpolation="lanczos")
    placed: list[tuple[float, float, float, float]] = []  # label rectangles, pixels
    for o in layout.objects:
        x0, y0, x1, y1 = o.box
        ax.add_patch(Rectangle((x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False,
                               **_box_style(o.cls, o.colour, o.referable)))  # type: ignore[arg-type]
        if not o.referable:
            continue
        label = o.id if o.cls != "bowl" else f"{o.id} ({o.colour})"
        if o.on:
            label += f" on {o.on}"
        width, height = 4.1 * len(label), 8.0  # about, in image pixels
        right = x0 + width > rgb.shape[1]
        lx = x1 - width if right else x0
        # above the box, else below or inside it: whatever collides least with earlier labels
        best: tuple[int, float] | None = None
        for ty in (y0 - 1.5, y1 + height + 0.5, y0 + height + 1.5):
            rect = (lx, ty - height, lx + width, ty)
            hits = sum(not (rect[2] < r[0] or r[2] < rect[0] or rect[3] < r[1] or r[3] < rect[1])
                       for r in placed)
            hits += 5 if rect[1] < 0 or rect[3] > rgb.shape[0] else 0
            if best is None or hits < best[0]:
                best = (hits, ty)
        assert best is not None
        ty = best[1]
        placed.append((lx, ty - height, lx + width, ty))
        ax.text(x1 if right else x0, ty, label, fontsize=4.6, color="white",
                ha="right" if right else "left", va="bottom", clip_on=True,
                bbox={"facecolor": (0, 0, 0, 0.55), "pad": 0.6, "linewidth": 0})
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


def _time_render(n: int, seed: int) -> tuple[float, float]:
    """Median wall-clock and median CPU ms per render over ``n`` scenes of all six types,
    on one thread (CPU time is what counts on a machine shared with other jobs)."""
    cv2.setNumThreads(1)
    camera = default_camera()
    contents = paper_manifest().content_names
    types = paper_scene_types()
    layouts = []
    for i in range(n):
        st = types[i % len(types)]
        lay = sample_layout(st, camera, contents, np.random.default_rng(seed + i))
        lay.seed = seed + i
        layouts.append(lay)
    rng = np.random.default_rng(seed)
    for lay in layouts[: len(types)]:
        render(lay, camera, rng)  # warm the texture and noise caches
    wall, cpu = [], []
    for lay in layouts:
        t0, c0 = time.perf_counter(), time.thread_time()
        render(lay, camera, rng)
        cpu.append((time.thread_time() - c0) * 1e3)
        wall.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--style", choices=["default", "clean"], default="default")
    ap.add_argument("--depth-type", type=int, default=5, help="scene type of the depth panels")
    ap.add_argument("--time", type=int, default=0, help="also time N renders (one thread)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "sim_scenes.png")
    args = ap.parse_args()

    camera = default_camera()
    contents = paper_manifest().content_names
    style = RenderStyle.clean() if args.style == "clean" else RenderStyle()
    fig = plt.figure(figsize=(12.4, 5.6), dpi=150)
    grid = fig.add_gridspec(2, 4, width_ratios=[1, 1, 1, 1], wspace=0.04, hspace=0.12)
    depth_layout: Layout | None = None
    for k, st in enumerate(paper_scene_types()):
        seed = args.seed * 100 + st.id
        layout = sample_layout(st, camera, contents, np.random.default_rng(seed))
        layout.seed = seed
        rgb, _ = render(layout, camera, np.random.default_rng(seed), style=style)
        ax = fig.add_subplot(grid[k // 3, k % 3])
        _draw(ax, rgb, layout, f"{st.id}: {st.name}")
        if st.id == args.depth_type:
            depth_layout = layout
    assert depth_layout is not None
    seed = int(depth_layout.seed or 0)
    _, kinect = render(depth_layout, camera, np.random.default_rng(seed))
    # zoom on the bottle resting on a landmark (else the first bottle)
    focus = next((o for o in depth_layout.bottles if o.on), depth_layout.bottles[0])
    half = 36
    cu = int(np.clip(round(focus.centre[0]), half, camera.width - half))
    cv_ = int(np.clip(round(focus.centre[1]), half, camera.height - half))
    crop = kinect[cv_ - half : cv_ + half, cu - half : cu + half]
    valid = kinect[kinect > 0]
    panels = (
        (kinect, f"scene {args.depth_type}: simulated Kinect depth", float(valid.min()) - 0.005,
         float(valid.max()) + 0.002, (-0.5, camera.width - 0.5, camera.height - 0.5, -0.5)),
        (crop, f"zoom on {focus.id}" + (f" on {focus.on}" if focus.on else "")
         + ": noise, 1 mm steps, holes", float(crop[crop > 0].min()) - 0.003,
         float(crop[crop > 0].max()) + 0.002,
         (cu - half - 0.5, cu + half - 0.5, cv_ + half - 0.5, cv_ - half - 0.5)),
    )
    for row, (img, name, lo, hi, extent) in enumerate(panels):
        ax = fig.add_subplot(grid[row, 3])
        shown = np.ma.masked_where(img <= 0, img)
        cmap = plt.get_cmap("viridis_r").copy()
        cmap.set_bad("black")
        im = ax.imshow(shown, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest",
                       extent=extent)
        if row == 0:
            ax.add_patch(Rectangle((cu - half - 0.5, cv_ - half - 0.5), 2 * half, 2 * half,
                                   fill=False, edgecolor="white", linewidth=0.8))
        ax.set_title(name, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        cb.ax.tick_params(labelsize=6)
        cb.set_label("m along the optical axis", fontsize=6)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, bbox_inches="tight", facecolor="white")
    print(f"wrote {args.out}")
    if args.time:
        wall, cpu = _time_render(args.time, args.seed)
        print(f"render: median {wall:.2f} ms wall, {cpu:.2f} ms CPU per 256x256 scene "
              f"(one thread, {args.time} scenes)")


if __name__ == "__main__":
    main()
