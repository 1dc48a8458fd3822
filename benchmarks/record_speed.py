"""How fast `avg record --all` fills the paper protocol (960 clips) on the simulator.

Prints one table: clips, audio seconds, wall seconds and the real-time factor (audio seconds
per wall second), for the `lab` and `clean` presets, measured one after the other in this run.
Run: `.venv/bin/python benchmarks/record_speed.py [--takes N]` (default: the paper's 20).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from avgcli.pipeline.init import run_init
from avgcli.pipeline.record import RecordConfig, run_record

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--takes", type=int, default=None, help="takes per content x action")
    args = ap.parse_args()
    rows = []
    for preset in ("lab", "clean"):
        with tempfile.TemporaryDirectory() as tmp:
            ds = Path(tmp) / "bench"
            run_init(ds, REPO / "datasets" / "paper")
            cfg = RecordConfig(dataset=ds, all=True, takes=args.takes,
                               driver_options={"preset": preset})
            t0 = time.perf_counter()
            res = run_record(cfg)
            wall = time.perf_counter() - t0
            rows.append((preset, len(res.written), res.audio_seconds, wall))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}")
    print(f"{'preset':<8}{'clips':>7}{'audio s':>10}{'wall s':>9}{'x real time':>13}")
    for preset, n, audio, wall in rows:
        print(f"{preset:<8}{n:>7}{audio:>10.0f}{wall:>9.1f}{audio / wall:>13.0f}")


if __name__ == "__main__":
    main()
