"""Draw the label-efficiency curve of docs/lab.md from ``benchmarks/label_efficiency.py --out``
JSON files: TRA on the shifted test set against the labelled scenes per type.

    python docs/figures/label_curve.py docs/figures/data/label_curve.json \\
        [--scratch docs/figures/data/label_curve_previous.json] [--out docs/figures/label_curve.png]

The first file's fine-tuned rows are drawn per scene type (thin) and as the mean over the six
types (thick); ``--scratch`` adds the mean of another run's ``scratch`` rows (the same N trained
from random weights). The dashed line is the 0.95 target.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def series(rows: dict[str, Any], how: str) -> tuple[list[int], list[dict[str, float]]]:
    """The N and TRA-per-type of every numeric row that has ``how``, sorted by N."""
    pts = sorted((int(n), r[how]["tra"]) for n, r in rows.items() if n.isdigit() and how in r)
    return [n for n, _ in pts], [t for _, t in pts]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("curve", type=Path)
    ap.add_argument("--scratch", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/label_curve.png"))
    a = ap.parse_args()
    rows = json.loads(a.curve.read_text())["rows"]
    ns, tras = series(rows, "finetune")
    x = list(range(len(ns)))  # N = 0, 5, 10, ... evenly spaced, labelled with their values
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for t in sorted(tras[0], key=int):
        ax.plot(x, [100 * r[t] for r in tras], lw=0.9, alpha=0.6, marker=".", label=f"type {t}")
    mean = [100 * sum(r.values()) / len(r) for r in tras]
    ax.plot(x, mean, lw=2.5, color="black", marker="o", label="fine-tuned, mean")
    if a.scratch is not None:
        s_rows = json.loads(a.scratch.read_text())["rows"]
        s_ns, s_tras = series(s_rows, "scratch")
        sx = [x[ns.index(n)] for n in s_ns if n in ns]
        sm = [100 * sum(r.values()) / len(r) for n, r in zip(s_ns, s_tras, strict=True) if n in ns]
        ax.plot(sx, sm, lw=0, marker="s", color="tab:red", label="from scratch, mean")
    ax.axhline(95, ls="--", color="grey", lw=1)
    ax.set_xticks(x, [str(n) for n in ns])
    ax.set_xlabel("labelled scenes of the new look, per scene type")
    ax.set_ylabel("TRA on the shifted test set, %")
    ax.set_ylim(60, 101)
    ax.legend(fontsize=7, ncol=3, loc="lower right")
    ax.set_title("Fine-tuning the simulator's grounding on a few labelled scenes", fontsize=10)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out)
    print(f"label curve -> {a.out}")


if __name__ == "__main__":
    main()
