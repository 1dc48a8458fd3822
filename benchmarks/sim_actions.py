"""How each sound-making action drives the contents through the granular-bed model.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sim_actions.py [--takes 40] [--seed 0]

For ``--takes`` nominal takes per action (fill uniform 0.2-0.8, ``timing_jitter`` 0.02, the
paper's 3.14 rad/s and 8 rad/s^2), runs :func:`avgcli.drivers.sim.motion.motion_profile` and
:func:`avgcli.drivers.sim.bed.bed_motion` and prints, per action: the joint and bed track, the
lever arm (m), the stroke (rad), the peak angular velocity reached (rad/s), strokes per take,
wall impacts per take, the fastest impact (m/s, mean over takes), the mean excitation and the
share of the take with excitation above 0.5. The table in docs/sim.md (step 2) is its output.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FS = 16000


def main(argv: list[str] | None = None) -> int:
    from avgcli.drivers.sim.bed import GEOMETRY, bed_motion
    from avgcli.drivers.sim.motion import ACTIONS, KINEMATICS, motion_profile

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--takes", type=int, default=40, help="takes per action")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print("| action | joint | bed track | lever arm, m | stroke, rad | peak ω, rad/s | strokes "
          "| wall impacts | fastest impact, m/s | mean e | time with e > 0.5 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for action in ACTIONS:
        peak, strokes, impacts, fastest, mean_e, high = [], [], [], [], [], []
        for k in range(args.takes):
            fill = float(np.random.default_rng([args.seed, 1, k]).uniform(0.2, 0.8))
            p = motion_profile(action, 2.0, 3.14, 8.0, FS, np.random.default_rng([args.seed, k]),
                               timing_jitter=0.02, fill=fill)
            bed = bed_motion(action, p.omega, p.angle, FS, fill=fill)
            peak.append(float(np.abs(p.omega).max()))
            strokes.append(p.reversals.size - 1)
            impacts.append(bed.impacts.size)
            if bed.impact_speed.size:
                fastest.append(float(bed.impact_speed.max()))
            mean_e.append(float(p.excitation.mean()))
            high.append(float((p.excitation > 0.5).mean()))
        g = GEOMETRY[action]
        fast = f"{np.mean(fastest):.2f}" if fastest else "—"
        print(f"| {action} | {g.joint} | {g.track} | {g.lever_m:.3f} | "
              f"{KINEMATICS[action].stroke_rad} | {np.mean(peak):.2f} | {np.mean(strokes):.1f} | "
              f"{np.mean(impacts):.1f} | {fast} | {np.mean(mean_e):.2f} | "
              f"{100 * np.mean(high):.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
