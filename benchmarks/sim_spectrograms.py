"""Spectrograms of the simulator's 12 contents under one action (docs/img/sim_spectrograms.png).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/sim_spectrograms.py [--action shake] [--preset clean]
        [--fill 0.5] [--seed 7] [--out docs/img/sim_spectrograms.png]

All panels share one dB colour scale (relative to full scale), so loudness differences
between the contents stay visible.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from scipy.signal import spectrogram

from avgcli.drivers.sim.materials import CONTENTS
from avgcli.drivers.sim.sound import synthesize_take

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    """Render the 4x3 grid of spectrograms and write the PNG."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--action", default="shake")
    parser.add_argument("--preset", default="clean")
    parser.add_argument("--fill", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--sample-rate", type=int, default=16000)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "sim_spectrograms.png")
    args = parser.parse_args()

    fs = args.sample_rate
    fig, axes = plt.subplots(4, 3, figsize=(12, 11), sharex=True, sharey=True)
    image = None
    for i, (ax, name) in enumerate(zip(axes.flat, CONTENTS, strict=True)):
        rng = np.random.default_rng([args.seed, i])
        x = synthesize_take(
            name, args.action, args.fill, duration_s=2.0, sample_rate=fs,
            preset=args.preset, rng=rng,
        )
        f, t, sxx = spectrogram(x, fs=fs, window="hann", nperseg=512, noverlap=384)
        db = 10.0 * np.log10(sxx + 1e-14)
        image = ax.pcolormesh(t, f / 1000.0, db, shading="auto", vmin=-120, vmax=-50,
                              cmap="magma", rasterized=True)
        rms_db = 20.0 * np.log10(np.sqrt(np.mean(np.square(x))) + 1e-12)
        ax.set_title(f"{name}  ({rms_db:.0f} dBFS)", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    for ax in axes[:, 0]:
        ax.set_ylabel("frequency (kHz)")
    fig.suptitle(
        f"Simulated takes: action={args.action}, preset={args.preset}, fill={args.fill:.0%}"
    )
    fig.tight_layout(rect=(0, 0, 0.92, 0.97))
    if image is not None:
        cax = fig.add_axes((0.93, 0.1, 0.015, 0.8))
        fig.colorbar(image, cax=cax, label="power (dB re full scale)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=60)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
