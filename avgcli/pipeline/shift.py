"""``avg eval-offline --shift``: the grounding model on test scenes of a shifted look.

Real cells differ from the training pictures. The shift set is a copy of the data set's test
split (the same scene types, scene and instruction counts) recorded from a fresh seed with the
simulator's test-only style ``--driver-opt render=shift`` (other tables and light, motion blur,
a camera off its calibrated pose, drinks cans beside the bottles; docs/sim.md) into
``DATASET/shift/`` (``DATASET/shift-seedN/`` for ``--shift-seed N``), recorded and built on the
first run and reused after (it is a bench set of scale 1: :mod:`avgcli.pipeline.bench`). The
data set's grounding model is scored on it and on the data set's own test split, and the table
puts the two TRAs and the drop side by side per scene type.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.pipeline.bench import STAMP, Progress, check_bench, prepare_bench
from avgcli.stats import fmt

LOOK = "shift"


def check_shift(parent: Dataset, seed: int | None = None) -> None:
    """Refuse before anything is evaluated: a data set not recorded by the simulator (the
    shifted look is the simulator's), or a shift folder that holds something else."""
    name = parent.manifest.driver.name
    if name != "sim":
        raise UsageError(
            f"--shift renders shifted test scenes with the simulator; {parent.root} uses the "
            f"{name!r} driver. Evaluate a real cell's model on scenes recorded there instead"
        )
    check_bench(parent, 1, seed, LOOK)


def run_shift(
    parent: Dataset,
    g_dir: Path,
    own: dict[str, Any],
    report: Any,
    progress: Progress | None = None,
    seed: int | None = None,
) -> tuple[dict[str, Any], str]:
    """Score the grounding model ``g_dir`` on the shift set of ``parent``.

    ``own``: the grounding result on ``parent``'s own test split (``evaluate_grounding``), so
    that the drop is measured against the same model on the unshifted look. ``report``: an
    :class:`avgcli.report.Report` that gets the section. Returns the ``"shift"`` JSON object
    (``tra``, ``tra_ci``, ``tra_all``, ``tra_all_ci``, ``map50``, ``n`` on the shifted scenes;
    ``unshifted``: the same figures of the test split; ``drop``: unshifted minus shifted TRA
    per scene type and ``drop_all``) and its Markdown.
    """
    from avgcli.grounding.evaluate import evaluate_grounding

    shifted = prepare_bench(parent, 1, progress, seed, look=LOOK)
    plan = json.loads((shifted.root / STAMP).read_text())
    g = evaluate_grounding(shifted, g_dir, None)
    drop = {k: round(own["tra"][k] - v, 4) for k, v in g["tra"].items() if k in own["tra"]}
    out: dict[str, Any] = {
        "dataset": str(shifted.root),
        "seed": plan["seed"],
        "render": LOOK,
        "tra": g["tra"],
        "tra_ci": g["tra_ci"],
        "tra_all": g["tra_all"],
        "tra_all_ci": g["tra_all_ci"],
        "map50": g.get("map50"),
        "n": g["n"],
        "unshifted": {k: own.get(k) for k in ("tra", "tra_ci", "tra_all", "tra_all_ci", "map50")},
        "drop": drop,
        "drop_all": round(own["tra_all"] - g["tra_all"], 4),
    }
    rows = [
        f"| scene {k} | {fmt(own['tra'][k], own['tra_ci'].get(k))} | "
        f"{fmt(v, g['tra_ci'].get(k))} | {100 * drop[k]:+.1f} pts | {g['n'].get(k, 0)} |"
        for k, v in g["tra"].items() if k in own["tra"]
    ]
    rows.append(
        f"| all | {fmt(own['tra_all'], own.get('tra_all_ci'))} | "
        f"{fmt(g['tra_all'], g.get('tra_all_ci'))} | {100 * out['drop_all']:+.1f} pts | "
        f"{sum(g['n'].values())} |"
    )
    if own.get("map50") is not None and g.get("map50") is not None:
        rows.append(f"| candidate head mAP@0.5 | {100 * own['map50']:.1f} % | "
                    f"{100 * g['map50']:.1f} % | {100 * (own['map50'] - g['map50']):+.1f} pts | |")
    table = "\n".join([
        "| scene type | TRA, default look (test split) | TRA, shifted look | drop | n |",
        "|---|---|---|---|---|",
        *rows,
    ])
    title = f"Grounding under a domain shift (render={LOOK}, seed {plan['seed']})"
    note = (
        "The same grounding model on the test split and on fresh test scenes of the shifted "
        "look (docs/sim.md, \"Vision under a domain shift\"); 95 % CI as in the grounding table."
    )
    report.add_section(title, f"{table}\n\n{note}")
    report.set("shift", out)
    return out, f"{title}\n\n{table}"


def shift_usage(audio_only: bool, scene: int | None, phrasings: object = None) -> None:
    """``--shift`` needs the grounding part of eval-offline, on the manifest's own phrasings."""
    if audio_only or scene is not None:
        raise UsageError("--shift measures the grounding model; it does not go with "
                         "--audio-only or --scene")
    if phrasings is not None:
        raise UsageError("--shift compares the manifest's own instructions on both looks; "
                         "run --phrasings separately")
