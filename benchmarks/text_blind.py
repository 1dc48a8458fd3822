"""How far a grounding whose referring part learnt nothing falls: the quality gate's margin.

The data set's active grounding model is scored on a split twice: as trained, and with its
sentence encoder replaced by the mean sentence embedding of the validation instructions (the
candidate head and the region attention untouched). The second is what a collapsed referring
part looks like while the detector is fine; its TRA per scene type is what the gate's bands
(``benchmarks/bands/gate.json``) must reject by a wide margin (docs/results.md).

    python benchmarks/text_blind.py -d datasets/gate [--split test] [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-d", "--dataset", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)

    from avgcli.grounding.data import encode_texts, load_instructions, load_scenes
    from avgcli.grounding.evaluate import evaluate_split
    from avgcli.grounding.train import load_model
    from avgcli.manifest.io import Dataset
    from avgcli.pipeline.models import model_dir

    ds = Dataset.open(args.dataset)
    folder = model_dir(ds, "grounding", None, "--grounding-model")
    net, vocab = load_model(folder)
    trained = evaluate_split(ds, net, vocab, args.split)
    texts = load_instructions(ds, load_scenes(ds, ("val",), net.cfg.classes)).texts
    tok, lengths = encode_texts(vocab, texts)
    with torch.no_grad():
        mean = net.text(tok, lengths).mean(0, keepdim=True)
    net.text = lambda t, n: mean.expand(len(t), -1)  # type: ignore[method-assign]
    blind = evaluate_split(ds, net, vocab, args.split)
    rows = {
        name: {
            "tra": {k: round(v, 4) for k, v in r["tra"].items()},
            "tra_all": round(r["tra_all"], 4),
        }
        for name, r in (("trained", trained), ("text_blind", blind))
    }
    if args.json:
        print(json.dumps({"model": folder.name, "split": args.split, **rows}, indent=2))
        return
    types = sorted(trained["tra"])
    print(f"model {folder.name}, {args.split} split: TRA per scene type")
    print("| grounding | " + " | ".join(f"type {t}" for t in types) + " | all |")
    print("|---" * (len(types) + 2) + "|")
    for name, r in rows.items():
        cells = " | ".join(f"{100 * r['tra'][t]:.1f} %" for t in types)
        print(f"| {name} | {cells} | {100 * r['tra_all']:.1f} % |")


if __name__ == "__main__":
    main()
