"""Which bottles the sound classifier misses, by how loud the simulator made their session.

    .venv/bin/python benchmarks/audio_sessions.py -d DATASET [--pool DATASET/bench-seedS]
        [--model NAME] [--contents a,b,...] [--split-db 0] [--json]

For simulated recordings only. Every bottle of the pool (default: the data set's test split;
a bench folder: all its clips) is decided from all its clips, as Table I does, by the data
set's active audio model (or ``--model``). The simulator draws each bottle's session once for
all its actions (:func:`avgcli.drivers.sim.variation.draw_variation`, seeded by the contents
and the exact fill stored in each take's JSON); this script draws it again and gives the
bottle one *session level* in dB: its SNR offset (±5 dB around the preset's SNR) plus
``-20 log10(d / 0.1 m)`` for a microphone ``d`` metres away (the contents' level falls as
1/d, the arm's noise does not). Printed per contents: bottles, right, and how many of those
below and above ``--split-db`` were right, with the mistaken names. It says whether the
misses of a contents are the quiet sessions (a limit of the recording) or spread over all
(a limit of the model).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def session_level_db(contents: str, fill: float, preset: str) -> float:
    """The bottle's session level, dB (see the module docstring)."""
    import numpy as np

    from avgcli.drivers.sim.materials import CONTENTS
    from avgcli.drivers.sim.variation import (
        NOMINAL_MIC_DISTANCE_M,
        PRESETS,
        bottle_state_seed,
        draw_variation,
    )

    bottle_rng = np.random.default_rng(bottle_state_seed(contents, fill))
    # The take's own generator draws only the per-action tilt and vigour, which this level
    # does not use; any seed gives the same SNR offset and microphone distance.
    v = draw_variation(CONTENTS[contents], PRESETS[preset], bottle_rng, np.random.default_rng(0))
    return float(v.snr_offset_db - 20.0 * np.log10(v.mic_distance_m / NOMINAL_MIC_DISTANCE_M))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--pool", type=Path, default=None, help="a bench folder (all its clips)")
    ap.add_argument("--model", default=None, help="audio model name (default: the active one)")
    ap.add_argument("--contents", default=None, help="comma-separated (default: all)")
    ap.add_argument("--split-db", type=float, default=0.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    import numpy as np
    import pyarrow.parquet as pq
    import torch

    torch.set_num_threads(1)
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.audio.decision import decide
    from avgcli.audio.table import load_audio
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.eval_audio import clip_probs_for
    from avgcli.pipeline.models import model_dir

    ds = Dataset.open(a.dataset)
    pool_ds = Dataset.open(a.pool) if a.pool else ds
    clf = AudioClassifier.load(model_dir(ds, "audio", a.model, "--model"))
    pool = load_audio(pool_ds)
    clips = np.arange(len(pool)) if a.pool else np.flatnonzero(pool.splits == "test")
    ids = pq.read_table(pool_ds.root / "tables" / "audio.parquet", columns=["clip_id"])
    clip_ids = ids.column("clip_id").to_pylist()
    probs = clip_probs_for(clf, pool_ds, pool, clips)
    names = a.contents.split(",") if a.contents else list(pool.classes)
    rows: dict[str, dict] = {}
    for name in names:
        c = pool.classes.index(name)
        quiet, loud, wrong_as = [0, 0], [0, 0], Counter()
        for g in np.unique(pool.groups[clips][pool.objects[clips] == c]):
            mine = np.flatnonzero(pool.groups[clips] == g)
            pred = decide(probs[mine], clf.decision)[0]
            clip_id = clip_ids[clips[mine[0]]]
            take = json.loads((pool_ds.root / "raw" / f"{clip_id}.json").read_text())
            if take.get("driver") != "sim":
                sys.exit(f"{clip_id} was not recorded by the simulator")
            level = session_level_db(name, float(take["meta"]["fill"]), take["meta"]["preset"])
            side = quiet if level < a.split_db else loud
            side[0] += 1
            side[1] += int(pred == c)
            if pred != c:
                wrong_as[pool.classes[pred]] += 1
        rows[name] = {
            "bottles": quiet[0] + loud[0],
            "right": quiet[1] + loud[1],
            "below": {"bottles": quiet[0], "right": quiet[1]},
            "above": {"bottles": loud[0], "right": loud[1]},
            "mistaken_for": dict(wrong_as.most_common()),
        }
    if a.json:
        print(json.dumps({"split_db": a.split_db, "pool": str(pool_ds.root), "rows": rows}))
        return
    print(f"| contents | bottles | right | below {a.split_db:+g} dB: right of | above: right of "
          "| mistaken for |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        mistaken = ", ".join(f"{k} {v}" for k, v in r["mistaken_for"].items()) or "-"
        print(f"| {name} | {r['bottles']} | {r['right']} | {r['below']['right']} of "
              f"{r['below']['bottles']} | {r['above']['right']} of {r['above']['bottles']} | "
              f"{mistaken} |")


if __name__ == "__main__":
    main()
