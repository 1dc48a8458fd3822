"""How often a model says "I don't know this sound" (``eval-offline --audio-only --hold-out``).

A model trained with ``train-audio --hold-out NAME`` never heard ``NAME``. On the evaluated
split its bottles of ``NAME`` should be called unknown by the rule stored with the model
(:mod:`avgcli.audio.unknown`), and its bottles of the other contents should not:

    "unknown": {"held_out": NAME, "held_out_called_unknown": x, "known_called_unknown": x,
                "auroc": x, "threshold": τ, "held_out_bottles": n, "known_bottles": n,
                "held_out_named_as": {content: n}}

Without ``--hold-out`` only ``known_called_unknown`` is reported (every contents is known).
Fractions come with their 95 % Wilson intervals over the bottles (``x_ci``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from avgcli.audio.classifier import AudioClassifier
from avgcli.audio.decision import decide
from avgcli.audio.table import AudioData
from avgcli.audio.unknown import UnknownRule, auroc
from avgcli.errors import UsageError
from avgcli.report import markdown_table
from avgcli.stats import fmt, wilson


def check_hold_out(clf: AudioClassifier, folder: Any, name: str | None) -> UnknownRule:
    """The model's unknown rule, after checking it was trained without ``name`` (if given).

    Raises:
        UsageError: the model has no rule (trained before it), or held out another contents.
    """
    rule = clf.unknown_rule
    if rule is None:
        raise UsageError(
            f"model {folder} has no unknown-sound threshold (trained by an older avg); "
            "train it again with `avg train-audio`"
        )
    held = clf.info.get("held_out")
    if name is not None and held != name:
        what = "every contents" if held is None else f"without {held!r}"
        raise UsageError(
            f"--hold-out {name}: model {folder} was trained {what}; train one with "
            f"`avg train-audio --hold-out {name} --out audio-without-{name}` and pass --model"
        )
    return rule


def _rate(called: list[bool]) -> tuple[float | None, list[float] | None]:
    if not called:
        return None, None
    return float(np.mean(called)), wilson(float(np.sum(called)), len(called))


def unknown_block(
    clf: AudioClassifier,
    rule: UnknownRule,
    probs: np.ndarray,
    near: np.ndarray,
    clips: np.ndarray,
    data: AudioData,
    held_out: str | None,
) -> dict[str, Any]:
    """The ``"unknown"`` figures of the table clips ``clips`` from their posteriors
    ``probs (len(clips), n_model_classes)`` and unknown-sound scores ``near (len(clips),)``
    (``data`` is the whole table, every contents)."""
    groups = data.groups[clips]
    truth = data.objects[clips]
    held = data.classes.index(held_out) if held_out is not None else -1
    known_s: list[float] = []
    unknown_s: list[float] = []
    named: dict[str, int] = {}
    for g in np.unique(groups):
        rows = groups == g
        s = float(np.mean(near[rows]))
        if int(truth[rows][0]) == held:
            unknown_s.append(s)
            if s >= rule.threshold:
                c = clf.classes[decide(probs[rows], clf.decision)[0]]
                named[c] = named.get(c, 0) + 1
        else:
            known_s.append(s)
    k, k_ci = _rate([s < rule.threshold for s in known_s])
    out: dict[str, Any] = {
        "score": rule.score,
        "threshold": round(rule.threshold, 4),
        "known_bottles": len(known_s),
        "known_called_unknown": k,
        "known_called_unknown_ci": k_ci,
    }
    if held_out is not None:
        h, h_ci = _rate([s < rule.threshold for s in unknown_s])
        a = auroc(known_s, unknown_s)
        out.update(
            {
                "held_out": held_out,
                "held_out_bottles": len(unknown_s),
                "held_out_called_unknown": h,
                "held_out_called_unknown_ci": h_ci,
                "auroc": None if a is None else round(a, 4),
                "held_out_named_as": dict(sorted(named.items(), key=lambda kv: -kv[1])),
            }
        )
    return out


def unknown_markdown(block: dict[str, Any]) -> str:
    """The unknown-sound figures as a small table."""
    rows = []
    if "held_out" in block:
        rows.append(
            [
                f"held-out `{block['held_out']}` bottles called unknown",
                fmt(block["held_out_called_unknown"], block.get("held_out_called_unknown_ci")),
                str(block["held_out_bottles"]),
            ]
        )
    rows.append(
        [
            "known bottles called unknown",
            fmt(block["known_called_unknown"], block.get("known_called_unknown_ci")),
            str(block["known_bottles"]),
        ]
    )
    if block.get("auroc") is not None:
        rows.append(["AUROC (held-out vs known)", f"{block['auroc']:.3f}", ""])
    named = block.get("held_out_named_as") or {}
    tail = (
        "\n\nHeld-out bottles not called unknown were named: "
        + ", ".join(f"{c} ({n})" for c, n in named.items())
        + "."
        if named
        else ""
    )
    return (
        markdown_table(["", "fraction (95 % CI)", "bottles"], rows)
        + f"\n\nScore `{block['score']}`, threshold {block['threshold']} (fitted on the "
        "validation split's known bottles; docs/lab.md)." + tail
    )
