"""Target recognition accuracy (TRA): the one rule, for boxes on tensors and on layouts.

The paper (Sec. VI) counts an instruction's grounding as right when the robot would act on
the right objects: the set of candidate bottles is exactly the set the reference admits, and
the destination is the referred bowl. Written out:

* a predicted box is *right for* a true object when its centre lies inside the true box and
  their IoU is at least 0.5 (:func:`avgcli.grounding.boxes.box_right`);
* the candidates are right when there are as many as referred bottles and each referred bottle
  can be given its own candidate that is right for it (a perfect one-to-one matching of the
  "right for" relation; so the order of the candidates and near-ties of IoU do not matter);
* the destination is right when the instruction asks for one and the predicted destination is
  right for the referred bowl, or when it asks for none and none is predicted.

``eval-offline --grounding-only`` (:mod:`avgcli.grounding.evaluate`, tensors from the scene
table) and the system evaluation and ``run-task`` (:mod:`avgcli.task.score`, layouts) both call
:func:`reference_right`.
"""

from __future__ import annotations

import torch

from avgcli.grounding.boxes import box_right


def _perfect_matching(right: torch.Tensor) -> bool:
    """Whether every column of the ``(n, n)`` bool matrix gets its own row (Kuhn's algorithm)."""
    n_rows, n_cols = right.shape
    owner = [-1] * n_rows  # row -> the column it serves

    def augment(col: int, seen: list[bool]) -> bool:
        for row in range(n_rows):
            if bool(right[row, col]) and not seen[row]:
                seen[row] = True
                if owner[row] < 0 or augment(owner[row], seen):
                    owner[row] = col
                    return True
        return False

    return all(augment(c, [False] * n_rows) for c in range(n_cols))


def reference_right(
    pred_boxes: torch.Tensor,
    candidates: list[int],
    destination: int | None,
    true_boxes: torch.Tensor,
    referred: list[int],
    true_destination: int | None,
) -> bool:
    """The TRA test for one instruction.

    Args:
        pred_boxes: ``(P, 4)`` predicted boxes ``(x0, y0, x1, y1)``, pixels.
        candidates: indices into ``pred_boxes`` of the predicted candidate bottles.
        destination: index into ``pred_boxes`` of the predicted destination, or None.
        true_boxes: ``(T, 4)`` true boxes of the scene's objects, pixels.
        referred: indices into ``true_boxes`` of the bottles the reference admits.
        true_destination: index into ``true_boxes`` of the referred bowl, or None when the
            instruction asks for no destination.
    """
    if len(candidates) != len(referred) or len(set(candidates)) != len(candidates):
        return False
    wanted = [i for i in [*candidates, destination] if i is not None]
    if wanted and len(true_boxes) == 0:
        return False
    right = box_right(pred_boxes, true_boxes) if wanted else torch.zeros(0, 0, dtype=torch.bool)
    if referred and not _perfect_matching(right[candidates][:, referred]):
        return False
    if true_destination is None:
        return destination is None
    return destination is not None and bool(right[destination, true_destination])
