"""Does the ``ur`` twin succeed as often as the ``sim`` driver on the same models and scenes?

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ur_twin_vs_sim.py -d D [--episodes 10]

``D`` is a data set with trained audio and grounding models. Grounding is replaced by an oracle
that sees the true layout, so that the difference isolates the drivers: the sim's one-step
pick / place against the twin's planned, limit-checked joint motions, and the sim's drawn wrist
strokes against the sound of the strokes the arm twin executed. Runs ``run-task --compare`` on
scene types 1 and 3 with both drivers, the same seeds, and prints a Markdown table of OTSR
and sound actions per task.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from avgcli.drivers.sim import SimDriver
from avgcli.drivers.ur import URDriver
from avgcli.grounding import infer
from avgcli.grounding.oracle import OracleGrounder
from avgcli.pipeline.run_task import RunTaskConfig, run_task

_seen: dict[str, Any] = {}


def _spy(cls: type) -> None:
    orig = cls.capture

    def capture(self: Any) -> Any:
        frame = orig(self)
        _seen["layout"] = frame.layout
        return frame

    cls.capture = capture


class _Oracle:
    def __init__(self, manifest: Any) -> None:
        self.manifest = manifest

    def ground(self, rgb: Any, depth: Any, text: str) -> Any:
        return OracleGrounder(_seen["layout"], self.manifest).ground(rgb, depth, text)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args()
    _spy(SimDriver)
    _spy(URDriver)
    infer.Grounder.load = classmethod(lambda cls, d, m: _Oracle(m))  # type: ignore[method-assign]
    print("| scene | driver | policy | OTSR | sound actions / task |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for scene in (1, 3):
            for name, opts in (("sim", {}), ("ur", {"backend": "twin"})):
                r = run_task(RunTaskConfig(
                    dataset=args.dataset, scene=scene, episodes=args.episodes, compare=True,
                    driver=name, driver_options=opts, trace_dir=Path(tmp) / f"{name}-{scene}"))
                if r.error:
                    print(f"| {scene} | {name} | error: {r.error} | | |")
                for p in r.reports:
                    print(f"| {scene} | {name} | {p.policy} | {p.otsr:.2f} | "
                          f"{p.actions_per_task:.1f} |", flush=True)


if __name__ == "__main__":
    main()
