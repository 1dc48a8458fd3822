"""How far each content rises above the arm's ego-noise in the simulator, cell by cell.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/sim_cell_snr.py [--preset lab] [--bottles 8]

For each content and action, synthesises ``--bottles`` takes (fill 0.2-0.8) with
:func:`avgcli.drivers.sim.sound.synthesize_parts` (the takes of ``synthesize_take``, the
contents at the microphone and the scaled ego-noise kept apart), and prints per content x
action:

* the clip SNR, ``10 log10(Σ x² / Σ n²)`` in dB (mean over the takes);
* the share of spectrogram cells (STFT 512 / hop 256, Hann) where the contents are louder
  than the noise: what a classifier can hear at all.

It answers why the quiet contents (alcohol, cicada slough) are hard under ``lab``: only a
few per cent of their cells rise above the noise. Prints a Markdown table.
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


def parts(content: str, action: str, fill: float, seed: int, preset: str) -> tuple:
    """(contents at the microphone, scaled ego-noise) of one take, each ``(n_samples,)``."""
    from avgcli.drivers.sim.sound import synthesize_parts

    p = synthesize_parts(
        content, action, fill, duration_s=2.0, sample_rate=FS, preset=preset,
        rng=np.random.default_rng(seed),
    )
    if p.noise is None:
        raise SystemExit(f"error: preset {preset!r} has no ego-noise; pick one that has")
    return p.contents, p.noise


def power_spectrogram(y: np.ndarray) -> np.ndarray:
    """``(257, n_frames)`` |STFT|² with a 512-sample Hann window, hop 256."""
    import torch

    t = torch.as_tensor(y, dtype=torch.float32)
    spec = torch.stft(t, 512, 256, window=torch.hann_window(512), return_complex=True)
    return (spec.abs() ** 2).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="lab")
    ap.add_argument("--bottles", type=int, default=8)
    ap.add_argument("--contents", nargs="+", default=None)
    args = ap.parse_args()
    from avgcli.drivers.sim.materials import CONTENTS

    contents = args.contents or [c for c in CONTENTS if c != "empty"]
    actions = ["yaw", "roll", "pitch", "shake"]
    print(f"preset `{args.preset}`, {args.bottles} bottles per cell (fill 0.2-0.8)\n")
    print("| content | " + " | ".join(f"{a}: SNR dB / cells > noise" for a in actions) + " |")
    print("|---|" + "---|" * len(actions))
    for content in contents:
        cells = []
        for action in actions:
            snr, share = [], []
            for b in range(args.bottles):
                fill = 0.2 + 0.6 * b / max(1, args.bottles - 1)
                x, n = parts(content, action, fill, b, args.preset)
                snr.append(10 * np.log10(np.sum(x**2) / np.sum(n**2)))
                share.append(float(np.mean(power_spectrogram(x) > power_spectrogram(n))))
            cells.append(f"{np.mean(snr):.1f} / {100 * np.mean(share):.1f} %")
        print(f"| {content} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
