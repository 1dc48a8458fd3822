"""The paper's Table I for a data set's test split (``avg eval-offline --audio-only``).

Rows are the contents and their Average (the mean of the rows, as in the paper); columns are
*all actions* — a bottle decided from its four clips with the model's decision method (the
paper: majority vote) — and one column per action, where only that action's clip decides.
Accuracies are fractions in [0, 1].

``--compare`` evaluates the paper-recipe and the best-recipe models of the data set (of each
recipe the active model, else the newest, never a ``--hold-out`` one; or ``--paper-model`` /
``--model``) on the same split side by side.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avgcli.audio.cache import cached_features
from avgcli.audio.classifier import AudioClassifier, clip_probabilities, unit_probabilities
from avgcli.audio.decision import METHODS, decide
from avgcli.audio.frontend import quiet_warnings
from avgcli.audio.table import AudioData, load_audio
from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.report import Report, figure, markdown_table
from avgcli.stats import fmt, wilson

Progress = Callable[[int, int, str], None]
PAPER_COLUMNS = ("pitch", "yaw", "roll", "shake")


@dataclass
class EvalAudioConfig:
    dataset: Path = Path("datasets/paper")
    model: str | None = None
    report: Path | None = None
    compare: bool = False
    split: str = "test"
    method: str | None = None  # override the model's decision method
    paper_model: str | None = None  # --compare: the paper recipe's model (default: newest)
    hold_out: str | None = None  # the model was trained without this contents: unknown figures


def resolve_model(ds: Dataset, model: str | None) -> tuple[str, Path]:
    """A model key of the manifest or a folder path -> (name, folder)."""
    from avgcli.pipeline.models import resolve

    return resolve(ds, "audio", model, "--model")


def _columns(actions: list[str]) -> list[str]:
    ordered = [a for a in PAPER_COLUMNS if a in actions]
    return ordered + [a for a in actions if a not in ordered]


def clip_probs_for(
    clf: AudioClassifier, ds: Dataset, data: AudioData, clips: np.ndarray
) -> np.ndarray:
    """``(len(clips), n_classes)`` probabilities of table clips, features from the cache."""
    units, owner, _ = cached_features(ds.root, data.data_hash, clf.spec, data.waves)
    keep = np.flatnonzero(np.isin(owner, clips))
    probs_u = unit_probabilities(clf.model, [units[i] for i in keep], clf.norm)
    local = {c: i for i, c in enumerate(clips.tolist())}
    owner_local = np.array([local[o] for o in owner[keep].tolist()], dtype=np.int64)
    return clip_probabilities(probs_u, owner_local, len(clips), clf.decision)


def clip_nearness_for(
    clf: AudioClassifier, ds: Dataset, data: AudioData, clips: np.ndarray
) -> np.ndarray:
    """``(len(clips),)`` unknown-sound scores of table clips (:mod:`avgcli.audio.unknown`)."""
    from avgcli.audio.classifier import per_clip_mean

    rule = clf.unknown_rule
    assert rule is not None
    units, owner, _ = cached_features(ds.root, data.data_hash, clf.spec, data.waves)
    keep = np.flatnonzero(np.isin(owner, clips))
    names = [data.action_names[int(a)] for a in data.actions[owner[keep]]]
    act = np.array([rule.actions.index(a) if a in rule.actions else -1 for a in names])
    near = clf.unit_nearness([units[i] for i in keep], act)
    local = {c: i for i, c in enumerate(clips.tolist())}
    owner_local = np.array([local[o] for o in owner[keep].tolist()], dtype=np.int64)
    return per_clip_mean(near, owner_local, len(clips))


def table1(probs: np.ndarray, clips: np.ndarray, data: AudioData, method: str) -> dict[str, Any]:
    """Table I from clip probabilities ``(len(clips), n_classes)`` of the clips ``clips``.

    Returns ``{"rows": {content: {"all": x, "all_ci": [low, high], action: x, ...}},
    "average": {...}, "confusion": [[...]], "bottles": n}``; every figure ``x`` has its 95 %
    Wilson interval ``x_ci`` over the bottles (:mod:`avgcli.stats`); the confusion matrix
    counts all-actions decisions, rows = truth, columns = prediction.
    """
    actions = _columns(data.action_names)
    n_classes = len(data.classes)
    groups = data.groups[clips]
    truth = data.objects[clips]
    act = data.actions[clips]
    right: dict[int, dict[str, list[bool]]] = {}
    confusion = np.zeros((n_classes, n_classes), dtype=np.int64)
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        c = int(truth[rows[0]])
        pred = decide(probs[rows], method)[0]
        confusion[c, pred] += 1
        cell = right.setdefault(c, {k: [] for k in ("all", *actions)})
        cell["all"].append(pred == c)
        for r in rows:
            cell[data.action_names[int(act[r])]].append(int(probs[r].argmax()) == c)
    out_rows: dict[str, dict[str, Any]] = {}
    for c in sorted(right):
        row: dict[str, Any] = {}
        for k, v in right[c].items():
            row[k] = float(np.mean(v)) if v else None
            row[f"{k}_ci"] = wilson(float(np.sum(v)), len(v))  # bottles are independent
        out_rows[data.classes[c]] = row
    average: dict[str, Any] = {}
    for k in ("all", *actions):
        vals = [v for r in out_rows.values() if (v := r[k]) is not None]
        average[k] = float(np.mean(vals)) if vals else None
        # The mean of the rows over all their bottles: Wilson at the pooled count (the rows
        # hold equally many bottles in the paper's protocol, so this is the pooled fraction).
        n = sum(len(right[c][k]) for c in right)
        average[f"{k}_ci"] = None if average[k] is None else wilson(average[k] * n, n)
    return {
        "rows": out_rows,
        "average": average,
        "confusion": confusion.tolist(),
        "bottles": len(np.unique(groups)),
        "method": method,
    }


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f}"


def figure_keys(d: dict[str, Any]) -> list[str]:
    """The figures of a Table I row or average (its keys without the ``_ci`` intervals)."""
    return [k for k in d if not k.endswith("_ci")]


def _ci(v: list[float] | None) -> str:
    return "–" if v is None else f"[{100 * v[0]:.1f}, {100 * v[1]:.1f}]"


def table1_markdown(t: dict[str, Any]) -> str:
    cols = figure_keys(t["average"])
    header = [
        "content",
        *[("all actions" if c == "all" else c.capitalize()) for c in cols],
        "all actions, 95 % CI",
    ]
    rows = [
        [name, *[_pct(r[c]) for c in cols], _ci(r.get("all_ci"))] for name, r in t["rows"].items()
    ]
    av = t["average"]
    bold = [f"**{_pct(av[c])}**" for c in cols]
    rows.append(["**Average**", *bold, f"**{_ci(av.get('all_ci'))}**"])
    rows.append(["Average, 95 % CI", *[_ci(av.get(f"{c}_ci")) for c in cols], ""])
    return markdown_table(header, rows) + (
        "\n\n95 % CI: Wilson score interval over the bottles (independent trials; "
        "docs/task.md, Intervals)."
    )


#: The paper's Table I (fractions): all actions per content, and the average per column.
TABLE1_PAPER_ALL = {
    "capsule": 0.715, "alcohol": 0.622, "red_dates": 0.755, "tablet": 0.785,
    "hawthorn": 0.823, "pill": 0.854, "semen_cassiae": 0.657, "oyster": 0.724,
    "wax_pill": 0.763, "cicada_slough": 0.672, "particle": 0.764, "empty": 0.613,
}  # fmt: skip
TABLE1_PAPER_AVERAGE = {"all": 0.729, "pitch": 0.650, "yaw": 0.667, "roll": 0.633, "shake": 0.621}


def _cell(row: dict[str, Any]) -> str:
    return fmt(row.get("all"), row.get("all_ci"))


def compare_markdown(tables: dict[str, dict[str, Any]]) -> str:
    """Table I side by side: the paper's published numbers, then each model's (with the 95 %
    interval of every average)."""
    names = list(tables)
    first = tables[names[0]]
    cols = figure_keys(first["average"])
    header = ["content", "paper, published", *[f"{n} all" for n in names]]
    rows = [
        [
            c,
            fmt(TABLE1_PAPER_ALL.get(c)),
            *[_cell(tables[n]["rows"].get(c, {})) for n in names],
        ]
        for c in first["rows"]
    ]
    for col in cols:
        label = "**Average, all actions**" if col == "all" else f"Average, {col} only"
        rows.append(
            [
                label,
                fmt(TABLE1_PAPER_AVERAGE.get(col)),
                *[
                    fmt(tables[n]["average"][col], tables[n]["average"].get(f"{col}_ci"))
                    for n in names
                ],
            ]
        )
    return markdown_table(header, rows) + (
        "\n\nModels by recipe: paper = the paper's method on this data set; best = ours. "
        "95 % CI: Wilson over the bottles."
    )


def _figures(rep: Report, t: dict[str, Any], classes: list[str], prefix: str) -> str:
    conf = np.asarray(t["confusion"], dtype=np.float64)
    fig, ax = figure(7, 6)
    norm = conf / np.maximum(conf.sum(axis=1, keepdims=True), 1)
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(len(classes)), classes, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(classes)), classes, fontsize=8)
    for i in range(len(classes)):
        for j in range(len(classes)):
            if conf[i, j]:
                ax.text(j, i, int(conf[i, j]), ha="center", va="center", fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(f"all actions ({t['method']}), {t['bottles']} bottles")
    link1 = rep.add_figure(f"{prefix}confusion", fig, "confusion matrix")
    fig, ax = figure(6, 3.5)
    cols = figure_keys(t["average"])
    vals = [100 * (t["average"][c] or 0.0) for c in cols]
    ax.bar(["all" if c == "all" else c for c in cols], vals, color="#4477aa")
    for i, v in enumerate(vals):
        ax.text(i, v + 1, f"{v:.1f}", ha="center", fontsize=8)
    ax.set_ylim(0, 105)
    ax.set_ylabel("accuracy, %")
    ax.set_title("Table I average per action")
    link2 = rep.add_figure(f"{prefix}per_action", fig, "per-action accuracy")
    return f"{link1}\n\n{link2}"


def evaluate_model(
    ds: Dataset,
    data: AudioData,
    folder: Path,
    split: str,
    method: str | None,
    hold_out: str | None = None,
) -> tuple[AudioClassifier, dict[str, Any]]:
    """Table I of one model on a split, with its ``"unknown"`` figures
    (:mod:`avgcli.pipeline.eval_unknown`); with ``hold_out`` Table I covers the other
    contents and the unknown figures the held-out one too."""
    from avgcli.pipeline.eval_unknown import check_hold_out, unknown_block

    clf = AudioClassifier.load(folder)
    known, keep = data.without(hold_out) if hold_out is not None else (data, None)
    rule = check_hold_out(clf, folder, hold_out) if hold_out or clf.unknown_rule else None
    if clf.classes != known.classes:
        raise UsageError(
            f"model {folder} knows the classes {clf.classes}, the data set {known.classes}"
            + ("" if hold_out else "; a model trained with --hold-out goes with --hold-out")
        )
    clips = np.arange(len(data)) if split == "all" else np.flatnonzero(data.splits == split)
    if len(clips) == 0:
        raise UsageError(f"the audio table has no {split!r} clips; rebuild it with more takes")
    probs = clip_probs_for(clf, ds, data, clips)
    if keep is None:
        t = table1(probs, clips, data, method or clf.decision)
    else:  # Table I of the known contents, in the table without the held-out one
        local = np.full(len(data), -1, dtype=np.int64)
        local[keep] = np.arange(len(keep))
        ok = local[clips] >= 0
        t = table1(probs[ok], local[clips][ok], known, method or clf.decision)
    if rule is not None:
        near = clip_nearness_for(clf, ds, data, clips)
        t["unknown"] = unknown_block(clf, rule, probs, near, clips, data, hold_out)
    t["model"] = str(folder)
    t["trained_on"] = clf.info.get("data_sha256")
    return clf, t


def _latest_of_recipe(ds: Dataset, recipe: str) -> tuple[str, Path] | None:
    from avgcli.pipeline.models import latest_of_recipe

    return latest_of_recipe(ds, recipe)


def audio_models(ds: Dataset, cfg: EvalAudioConfig) -> dict[str, tuple[str, Path]]:
    """label -> (model name, folder): with ``cfg.compare`` "paper" and "best" (of each
    recipe the active or the newest model, :func:`latest_of_recipe`; or ``--paper-model`` /
    ``--model``), else the one model ``cfg.model``."""
    from avgcli.pipeline.models import resolve

    if not cfg.compare:
        name, folder = resolve_model(ds, cfg.model)
        return {name: (name, folder)}
    refs = {"paper": (cfg.paper_model, "--paper-model"), "best": (cfg.model, "--model")}
    picks = {
        r: (
            _latest_of_recipe(ds, r)
            if refs[r][0] is None
            else resolve(ds, "audio", refs[r][0], refs[r][1])
        )
        for r in ("paper", "best")
    }
    missing = [r for r, p in picks.items() if p is None]
    if missing:
        raise UsageError(
            f"--compare needs a {missing[0]!r} model; train it with "
            f"`avg train-audio --dataset {ds.root} --recipe {missing[0]}`"
        )
    return {r: p for r, p in picks.items() if p is not None}


def run_eval_audio(cfg: EvalAudioConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Table I (or the paper/best comparison) on one split; writes the report sections."""
    quiet_warnings()
    if cfg.method is not None and cfg.method not in METHODS:
        raise UsageError(f"--method {cfg.method!r}: use vote or fusion")
    if cfg.hold_out is not None and cfg.compare:
        raise UsageError("--hold-out evaluates one held-out model; it does not go with --compare")
    ds = Dataset.open(cfg.dataset)
    models = audio_models(ds, cfg)
    data = load_audio(ds)
    report_dir = cfg.report or ds.root / "reports" / "eval-offline"
    rep = Report(report_dir, title=f"avg eval-offline: {ds.manifest.name}")
    tables: dict[str, dict[str, Any]] = {}
    for i, (label, (_, folder)) in enumerate(models.items()):
        if progress is not None:
            progress(i, len(models), label)
        _clf, t = evaluate_model(ds, data, folder, cfg.split, cfg.method, cfg.hold_out)
        tables[label] = t
        stale = t["trained_on"] != data.data_hash
        note = (
            f"\n\n*Note: the model was trained on audio table {t['trained_on']}, "
            f"the data set's table is now {data.data_hash}.*"
            if stale
            else ""
        )
        classes = [c for c in data.classes if c != cfg.hold_out]
        figs = _figures(rep, t, classes, prefix=f"audio_{label}_" if cfg.compare else "audio_")
        rep.add_section(
            f"Table I — {label} ({cfg.split} split, {t['bottles']} bottles, "
            f"all actions by {t['method']})",
            f"Model `{folder}`. Accuracy in %.\n\n{table1_markdown(t)}{note}\n\n{figs}",
        )
        rep.set(f"audio.{label}.table1", {k: t[k] for k in ("rows", "average", "method")})
        if "unknown" in t:
            from avgcli.pipeline.eval_unknown import unknown_markdown

            rep.add_section(
                f"Unknown sounds — {label} ({cfg.split} split)", unknown_markdown(t["unknown"])
            )
            rep.set(f"audio.{label}.unknown", t["unknown"])
    if cfg.compare:
        rep.add_section(
            f"Paper method vs our best recipe ({cfg.split} split)", compare_markdown(tables)
        )
    rep.write()
    if progress is not None:
        progress(len(models), len(models), "report")
    result: dict[str, Any] = {"report_dir": str(report_dir)}
    if cfg.compare:
        result["compare"] = {
            k: {"rows": t["rows"], "average": t["average"], "method": t["method"]}
            for k, t in tables.items()
        }
    else:
        t = next(iter(tables.values()))
        result["table1"] = {"rows": _all_cols(t["rows"]), "average": t["average"]}
        if "unknown" in t:
            result["unknown"] = t["unknown"]
    result["markdown"] = (
        compare_markdown(tables) if cfg.compare else table1_markdown(next(iter(tables.values())))
    )
    return result


def _all_cols(rows: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    return {k: dict(v) for k, v in rows.items()}
