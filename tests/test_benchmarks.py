"""Every script in benchmarks/ runs end to end at tiny sizes, so that none can rot unnoticed.

A benchmark is run by hand and cited in the docs (the README's grounding latency comes from
``benchmarks/grounding.py``); nothing else runs it, so a change in the code it calls broke it
silently once (``TrainStep.forward() missing ... 'landmark'``). Here each one runs as a user
would run it, in a subprocess, with the flags that make it small; the numbers mean nothing.
A new script must be added to :data:`SCRIPTS`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks"

#: script -> its arguments at tiny size ({ds}: a tiny imported audio data set, {tmp}: a folder).
SCRIPTS: dict[str, list[str]] = {
    "audio.py": ["--tiny"],
    "audio_recipes.py": ["--dataset", "{ds}", "--variant", "paper", "--seeds", "0", "--tiny"],
    "grounding.py": ["--tiny", "--json"],
    "record_speed.py": ["--takes", "1"],
    "sim_cell_snr.py": ["--bottles", "1", "--contents", "hawthorn"],
    "sim_scenes_figure.py": ["--out", "{tmp}/sim_scenes.png"],
    "sim_spectrograms.py": ["--out", "{tmp}/sim_spectrograms.png"],
}


def test_every_benchmark_script_is_exercised() -> None:
    assert sorted(p.name for p in BENCH.glob("*.py")) == sorted(SCRIPTS)


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_benchmark_runs_at_tiny_size(script: str, tmp_path: Path) -> None:
    ds = ""
    if "{ds}" in " ".join(SCRIPTS[script]):
        from tests.test_audio_data import make_dataset

        ds = str(make_dataset(tmp_path, takes=4).root)
    args = [a.format(ds=ds, tmp=tmp_path) for a in SCRIPTS[script]]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    r = subprocess.run(
        [sys.executable, str(BENCH / script), *args],
        cwd=tmp_path,  # a script that writes beside itself by mistake would show in the repo
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, f"{script} failed:\n{r.stdout}\n{r.stderr[-3000:]}"
    assert r.stdout.strip(), f"{script} printed nothing"
    if script == "grounding.py":
        out = json.loads(r.stdout)
        assert out["train_images_per_s"] > 0 and out["default_latency_ms"] > 0
    elif script.startswith("sim_") and "--out" in args:
        assert Path(args[args.index("--out") + 1]).stat().st_size > 0
    else:
        assert "|" in r.stdout or "x real time" in r.stdout  # its table
