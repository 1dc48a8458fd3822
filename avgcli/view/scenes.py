"""``avg eval-offline --rrd``: the grounding test instructions with predicted and true boxes,
the right ones and the wrong ones side by side (:data:`paths.EVAL_RIGHT`, ``EVAL_WRONG``).

One step of the ``instruction`` timeline per test instruction: its scene image goes to the
right or the wrong view, with the predicted candidates and destination (green when the
instruction was right, red when wrong) and the true referred bottles and bowl (white).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from avgcli.view import paths as P

PRED_RIGHT, PRED_WRONG, TRUE, TRUE_DEST = (
    (40, 220, 40),
    (255, 60, 60),
    (255, 255, 255),
    (0, 220, 255),
)


def eval_blueprint(rr: Any) -> Any:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin=P.EVAL_RIGHT, name="right"),
                rrb.Spatial2DView(origin=P.EVAL_WRONG, name="wrong"),
            ),
            rrb.Horizontal(
                rrb.TextLogView(origin=P.EVAL_TEXT, name="instructions"),
                rrb.TimeSeriesView(origin=P.EVAL_TRA, name="running TRA"),
            ),
            row_shares=[3, 1],
        ),
        rrb.TimePanel(timeline=P.INSTRUCTION_INDEX, state="collapsed"),
        collapse_panels=True,
    )


class SceneRecorder:
    """Logs each scored test instruction (``on_instruction``) to a recording stream ``rec``."""

    def __init__(self, rec: Any, rr: Any) -> None:
        self.rec, self.rr = rec, rr
        self.n = 0
        self.right = 0
        self._shown: dict[str, int] = {}

    def on_instruction(
        self,
        scenes: Any,
        s: int,
        instr: Any,
        i: int,
        scores: Any,
        cands: list[int],
        dest: int | None,
        correct: bool,
    ) -> None:
        """``scenes``/``instr``: :class:`avgcli.grounding.data.SceneSet`/``InstructionSet``;
        ``s``/``i``: the scene and instruction index; ``scores``: its ``SceneScores``;
        ``cands``/``dest``: indices into ``scores.boxes``; ``correct``: the TRA test."""
        rr, rec = self.rr, self.rec
        rec.set_time(P.INSTRUCTION_INDEX, sequence=self.n)
        root = P.EVAL_RIGHT if correct else P.EVAL_WRONG
        n_obj = len(scenes.ids[s])
        gt = scenes.boxes[s][:n_obj].numpy()
        want = instr.target[i][:n_obj].numpy().astype(bool)
        gt_dest = int(instr.dest[i])
        if self._shown.get(root) != s:  # a scene serves several instructions: log it once
            rec.log(f"{root}/image", rr.Image(scenes.images[s].permute(1, 2, 0).numpy()))
            self._shown[root] = s
        pred = [scores.boxes[c].numpy() for c in cands]
        labels = [f"predicted #{k}" for k in range(len(cands))]
        if dest is not None:
            pred.append(scores.boxes[dest].numpy())
            labels.append("predicted bowl")
        self._boxes(f"{root}/predicted", pred, PRED_RIGHT if correct else PRED_WRONG, labels)
        true = [gt[k] for k in np.flatnonzero(want)]
        tl = ["true target"] * len(true)
        colours = [TRUE] * len(true)
        if gt_dest >= 0:
            true.append(gt[gt_dest])
            tl.append("true bowl")
            colours.append(TRUE_DEST)
        self._boxes(f"{root}/truth", true, colours, tl)
        verdict = "right" if correct else "WRONG"
        where = f"{scenes.scene_ids[s]} (scene type {scenes.scene_types[s]})"
        text = f"{where}: {instr.texts[i]} -> {verdict}"
        rec.log(P.EVAL_TEXT, rr.TextLog(text, level="INFO" if correct else "WARN"))
        self.right += int(correct)
        self.n += 1
        rec.log(P.EVAL_TRA, rr.Scalars(self.right / self.n))

    def _boxes(self, path: str, boxes: list[np.ndarray], colours: Any, labels: list[str]) -> None:
        if not boxes:
            self.rec.log(path, self.rr.Clear(recursive=False))
            return
        cols = colours if isinstance(colours, list) else [colours] * len(boxes)
        self.rec.log(
            path,
            self.rr.Boxes2D(
                array=np.asarray(boxes, np.float32),
                array_format=self.rr.Box2DFormat.XYXY,
                colors=cols,
                labels=labels,
            ),
        )
