"""The run behind docs/img/view_run.png: `avg run-task --rrd` on the simulator, with the
bottles and bowls found from the simulator's ground truth.

    python docs/img/view_demo.py DATASET TRACE_DIR OUT.rrd

Why the ground truth: the grounding models that train in minutes on this project's 2-core
development container detect no bottle at the 0.5 detection score the selection asks for, so a
run with them never picks a bottle and the recording shows no sound. Here the true boxes stand
in for the candidate head; the data set's trained grounding network still scores them (target
and destination scores) and gives their region attention maps, and everything after that —
picking, the four sound-making actions, the audio model, the active policy, placing — is the
real closed loop. The recording is what `avg run-task --rrd` writes.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from typer.testing import CliRunner

from avgcli.cli.main import app
from avgcli.drivers.sim import SimDriver
from avgcli.grounding import infer
from avgcli.grounding.data import encode_texts, to_float

seen: dict[str, Any] = {}


class TrueBoxes:
    """A grounder whose candidate boxes are the true objects, scored by a trained network."""

    def __init__(self, real: infer.Grounder) -> None:
        self.real = real

    def ground(self, rgb: np.ndarray, depth: np.ndarray, text: str) -> infer.Grounding:
        net, vocab, m = self.real.net, self.real.vocab, self.real.manifest
        parsed = infer.parse_instruction(text, m)
        lay = seen["layout"]
        objs = [*lay.bottles, *lay.bowls]
        classes = net.cfg.classes
        boxes = torch.tensor([list(o.box) for o in objs], dtype=torch.float32)
        cls = torch.tensor([classes.index(o.cls) for o in objs])
        img = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
        with torch.no_grad():
            vis = net.visual(to_float(img))
            tok, lengths = encode_texts(vocab, [text])
            logits, beta = net.ground(vis, net.text(tok, lengths), torch.tensor([0]),
                                      boxes[None], cls[None])  # fmt: skip
        probs, s = logits[0].sigmoid(), rgb.shape[0] // 16
        att = beta[0].reshape(len(objs), beta.shape[2], s, s).mean(1).numpy()

        def obj(k: int, score: float) -> infer.GroundedObject:
            o = objs[k]
            return infer.GroundedObject(o.cls, o.box, o.centre, o.position, score, att[k])

        nb = len(lay.bottles)
        order = sorted(range(nb), key=lambda k: -float(probs[k, 0]))
        if parsed.type == "exploratory" or parsed.relation is not None:
            order = order[:1]
        dest = None
        if parsed.destination is not None and lay.bowls:
            k = max(range(nb, len(objs)), key=lambda k: float(probs[k, 1]))
            dest = obj(k, float(probs[k, 1]))
        dets = [{"cls": o.cls, "box": [round(float(v), 2) for v in o.box], "score": 1.0,
                 "target": round(float(probs[k, 0]), 4),
                 "destination": round(float(probs[k, 1]), 4)}
                for k, o in enumerate(objs)]  # fmt: skip
        return infer.Grounding(parsed, [obj(k, float(probs[k, 0])) for k in order], dest, dets)


def main() -> None:
    ds, trace, rrd = sys.argv[1:4]
    capture, load = SimDriver.capture, infer.Grounder.load

    def spying_capture(self: SimDriver) -> Any:
        frame = capture(self)
        seen["layout"] = frame.layout
        return frame

    SimDriver.capture = spying_capture  # type: ignore[method-assign]
    infer.Grounder.load = classmethod(lambda cls, d, m: TrueBoxes(load.__func__(cls, d, m)))  # type: ignore[method-assign,attr-defined]
    r = CliRunner().invoke(app, ["run-task", "-d", ds, "--scene", "1", "--episodes", "3",
                                 "--policy", "active", "--trace", trace, "--rrd", rrd])  # fmt: skip
    print(r.output)
    sys.exit(r.exit_code)


if __name__ == "__main__":
    Path(sys.argv[3]).parent.mkdir(parents=True, exist_ok=True)
    main()
