"""How accurate the eye-to-hand calibration is on rendered images, against a known truth.

For each trial: a true camera pose drawn around the manifest's nominal one (up to 3 cm and
3 degrees off, the nominal is what the pose plan uses), a true board mount drawn around the
nominal mount (up to 5 mm and 2 degrees), the board rendered by `BoardRenderer` (sensor
noise 2 grey levels, blur 0.5 px) at each planned pose, detected, and solved by each method,
linear and refined. Prints, per image size and method: poses found, mean and worst
translation and rotation error of `camera_to_robot`, and the mean RMS reprojection error.
Run: `.venv/bin/python benchmarks/calibrate_twin.py [--trials 20] [--poses 15]`.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from avgcli.calibrate import (
    BoardRenderer,
    BoardSpec,
    board_mount,
    detect_board,
    plan_poses,
    solve_eye_to_hand,
)
from avgcli.calibrate.geometry import from_rt, rotation_about, rotation_angle_deg
from avgcli.camera import camera_to_robot_matrix, intrinsics
from avgcli.manifest.paper import default_camera


def _perturb(rng: np.random.Generator, t: np.ndarray, metres: float, deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    d = from_rt(rotation_about(axis, math.radians(rng.uniform(0, deg))), rng.uniform(-1, 1, 3))
    d[:3, 3] *= metres / max(1e-9, float(np.abs(d[:3, 3]).max()))
    return t @ d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--poses", type=int, default=15)
    ap.add_argument("--methods", default="tsai,park,daniilidis,shah")
    args = ap.parse_args()
    spec = BoardSpec()
    nominal_mount = board_mount(spec)
    rows = []
    t_start = time.perf_counter()
    for size in (256, 640):
        cam = default_camera(size, size)
        k, nominal = intrinsics(cam), camera_to_robot_matrix(cam)
        rng = np.random.default_rng(0)
        stats: dict[str, list[tuple[float, float, float]]] = {}
        found = []
        for trial in range(args.trials):
            truth = _perturb(rng, nominal, 0.03, 3.0)
            mount = _perturb(rng, nominal_mount, 0.005, 2.0)
            draw = BoardRenderer(spec, mount, noise_std=2.0, blur_sigma=0.5, seed=trial)
            plan = plan_poses(args.poses, spec, nominal_mount, nominal, k, size, size)
            tcp, dets = [], []
            for pose in plan.poses:
                rgb = np.full((size, size, 3), (150, 140, 125), np.uint8)
                draw(rgb, np.zeros((size, size), np.float32), pose, truth, k)
                det = detect_board(rgb, spec, k)
                if det is not None:
                    tcp.append(pose)
                    dets.append(det)
            found.append(len(dets))
            for method in args.methods.split(","):
                for refine in (False, True):
                    res = solve_eye_to_hand(tcp, dets, k, method, refine)
                    e_t = float(np.linalg.norm(res.T_base_cam[:3, 3] - truth[:3, 3]) * 1000)
                    e_r = rotation_angle_deg(res.T_base_cam, truth)
                    stats.setdefault(res.method, []).append((e_t, e_r, res.reprojection_px))
        for method, v in stats.items():
            a = np.array(v)
            rows.append(
                (
                    size,
                    method,
                    np.mean(found),
                    a[:, 0].mean(),
                    a[:, 0].max(),
                    a[:, 1].mean(),
                    a[:, 1].max(),
                    a[:, 2].mean(),
                )
            )
    wall = time.perf_counter() - t_start
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}; "
        f"{args.trials} trials x {args.poses} poses, {wall:.0f} s"
    )
    print(
        f"{'px':>4} {'method':<14}{'found':>6}{'mm mean':>9}{'mm max':>8}"
        f"{'deg mean':>10}{'deg max':>9}{'rms px':>8}"
    )
    for size, method, n, tm, tx, rm, rx, px in rows:
        print(f"{size:>4} {method:<14}{n:>6.1f}{tm:>9.3f}{tx:>8.3f}{rm:>10.4f}{rx:>9.4f}{px:>8.3f}")


if __name__ == "__main__":
    main()
