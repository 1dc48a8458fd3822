"""How well each listening policy decides one bottle, against the actions it spends.

The report's "Listening" section (``eval-offline --compare``, and on the bench set): for each
bottle of the split (one filling of one contents, one clip per action) two questions are
asked, *does it hold its own contents?* and *does it hold another contents, drawn at random?*,
so half the right answers are yes, and an active policy starts each question at P(yes) = 1/2
(the paper's policy ignores priors). Each policy answers from the clips it asks for:

* the paper's (the paper-recipe model, all four actions, majority vote);
* ours at the earlier settings (the best model, active listening, confidence 0.97, at most
  the four actions, uncalibrated posteriors);
* ours at the given settings, and over a sweep of the confidence.

An action performed on a bottle hears that bottle's own clip first; an action performed again
hears another recorded clip of the same contents and action from the split, one not heard
yet (the bench set holds 40 per contents and action). The per-clip posteriors are computed
once per model and looked up, so the sweep costs no extra inference.

Also the calibration of our model's posteriors: the temperature fitted on the validation split
and the reliability diagrams with their expected calibration error, on the validation split
(where ``T`` was fitted) and on this split (clips ``T`` never saw).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avgcli.audio.calibration import apply_temperature, reliability
from avgcli.manifest.io import Dataset
from avgcli.report import Report, figure
from avgcli.seeding import stable_seed
from avgcli.stats import fmt, wilson
from avgcli.task.listen import QUESTION_PRIOR, ActiveListen, FullListen

#: The confidences of the sweep.
SWEEP = (0.8, 0.9, 0.95, 0.97, 0.99, 0.995, 0.999)


class _Lookup:
    """A classifier over clip *tokens*: each "clip" is a one-element index array into
    ``probs`` ``(n_clips, n_classes)``, the model's posteriors computed once."""

    def __init__(self, probs: np.ndarray, classes: list[str]) -> None:
        self.probs, self.classes = probs, classes

    def predict_proba(self, clips: list[np.ndarray], sample_rate: int) -> np.ndarray:
        return np.stack([self.probs[int(c[0])] for c in clips])


@dataclass
class _Bottle:
    contents: int
    own: dict[str, int]  # action -> its own clip (local index)
    group: int


def _bottles(data: Any, clips: np.ndarray) -> list[_Bottle]:
    out: dict[int, _Bottle] = {}
    for local, i in enumerate(clips.tolist()):
        g = int(data.groups[i])
        b = out.setdefault(g, _Bottle(int(data.objects[i]), {}, g))
        b.own.setdefault(data.action_names[int(data.actions[i])], local)
    n_actions = len(data.action_names)
    return [b for b in out.values() if len(b.own) == n_actions]


def _performer(bottle: _Bottle, pools: dict[tuple[int, str], list[int]], seed: int) -> Any:
    """``perform(action)`` for one trial: the bottle's own clip, then unheard ones of its pool."""
    heard: dict[str, list[int]] = {}

    def perform(action: str) -> np.ndarray:
        seen = heard.setdefault(action, [])
        if not seen:
            pick = bottle.own[action]
        else:
            pool = [c for c in pools[(bottle.contents, action)] if c not in seen]
            if not pool:  # every clip of the pool heard: a new round
                pool, seen[:] = list(pools[(bottle.contents, action)]), []
            rng = np.random.default_rng(stable_seed(seed, bottle.group, action, len(seen)))
            pick = pool[int(rng.integers(len(pool)))]
        seen.append(pick)
        return np.array([pick])

    return perform


def decision_curve(
    policies: dict[str, tuple[Any, dict[str, Any]]],
    bottles: list[_Bottle],
    pools: dict[tuple[int, str], list[int]],
    classes: list[str],
    seed: int,
) -> list[dict[str, Any]]:
    """Per policy: decision accuracy (with its Wilson interval over the trials) and sound
    actions per bottle, two trials per bottle (its own contents, and another one)."""
    rng = np.random.default_rng(stable_seed(seed, "listening-targets"))
    trials = []
    for b in bottles:
        other = int(rng.choice([c for c in range(len(classes)) if c != b.contents]))
        trials += [(b, b.contents), (b, other)]
    rows = []
    for label, (policy, settings) in policies.items():
        right, spent = 0, 0
        for b, t in trials:
            heard = policy.listen(_performer(b, pools, seed), classes[t], QUESTION_PRIOR)
            right += int(bool(heard.is_target) == (t == b.contents))
            spent += len(heard.actions)
        n = max(len(trials), 1)
        rows.append(
            {
                "policy": label,
                "accuracy": round(right / n, 4),
                "accuracy_ci": wilson(right, n),
                "actions_per_bottle": round(spent / n, 3),
                "trials": len(trials),
                **settings,
            }
        )
    return rows


def run_listening(
    pool_ds: Dataset,
    split: str,
    model_ds: Dataset,
    paper_dir: Path,
    ours_dir: Path,
    ours: ActiveListen,
    seed: int,
) -> dict[str, Any]:
    """The listening section's JSON: ``{"temperature", "reliability": {"val": {"raw",
    "calibrated"}, split: {...}}, "curve": [rows], "split", "bottles"}``; ``ours`` is our
    system's policy at the run's settings (its model, confusions and temperature)."""
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.audio.table import load_audio
    from avgcli.pipeline.eval_audio import clip_probs_for
    from avgcli.task.confusions import load_validation

    data = load_audio(pool_ds)
    clips = np.arange(len(data)) if split == "all" else np.flatnonzero(data.splits == split)
    bottles = _bottles(data, clips)
    pools: dict[tuple[int, str], list[int]] = {}
    for local, i in enumerate(clips.tolist()):
        key = (int(data.objects[i]), data.action_names[int(data.actions[i])])
        pools.setdefault(key, []).append(local)
    sr, actions = data.sample_rate, data.action_names
    paper_clf = AudioClassifier.load(paper_dir)
    ours_clf = AudioClassifier.load(ours_dir)
    paper_probs = clip_probs_for(paper_clf, pool_ds, data, clips)
    ours_probs = clip_probs_for(ours_clf, pool_ds, data, clips)
    classes = ours_clf.classes
    view = load_validation(ours_dir, model_ds)
    temp = view.temperature()
    conf = view.confusions
    labels = data.objects[clips]

    def active(c: float, n: int, t: float) -> tuple[ActiveListen, dict[str, Any]]:
        p = ActiveListen(_Lookup(ours_probs, classes), actions, sr, conf, c, temperature=t,
                         max_actions=n)  # fmt: skip
        return p, {"confidence": c, "max_actions": n, "calibrated": t != 1.0}

    paper = FullListen(_Lookup(paper_probs, paper_clf.classes), actions, sr, "vote")
    policies: dict[str, tuple[Any, dict[str, Any]]] = {
        "paper's system": (
            paper,
            {"confidence": None, "max_actions": len(actions), "calibrated": False},
        ),
        "ours, earlier (0.97, 4 actions, uncalibrated)": active(0.97, len(actions), 1.0),
        f"ours ({ours.threshold}, {ours.max_actions} actions"
        f"{', calibrated' if ours.temperature != 1.0 else ''})": active(
            ours.threshold, ours.max_actions, ours.temperature
        ),
    }
    for c in SWEEP:
        policies[f"sweep: confidence {c}"] = active(c, ours.max_actions, temp)
    curve = decision_curve(policies, bottles, pools, classes, seed)
    val_post, val_labels = view.pooled()
    return {
        "split": split,
        "bottles": len(bottles),
        "temperature": temp,
        "reliability": {
            "val": {
                "raw": reliability(val_post, val_labels).to_json(),
                "calibrated": reliability(apply_temperature(val_post, temp), val_labels).to_json(),
            },
            split: {
                "raw": reliability(ours_probs, labels).to_json(),
                "calibrated": reliability(apply_temperature(ours_probs, temp), labels).to_json(),
            },
        },
        "curve": curve,
    }


def listening_markdown(res: dict[str, Any]) -> str:
    rel = res["reliability"]
    split = res["split"]
    lines = [
        f"Calibration of our model's posteriors: temperature T = {res['temperature']} (fitted "
        f"on the validation split). Expected calibration error, raw → calibrated: validation "
        f"{100 * rel['val']['raw']['ece']:.1f} → {100 * rel['val']['calibrated']['ece']:.1f} %, "
        f"{split} {100 * rel[split]['raw']['ece']:.1f} → "
        f"{100 * rel[split]['calibrated']['ece']:.1f} % (one clip each).",
        "",
        f"Per-bottle decisions ({res['bottles']} bottles of the {split} split, two questions "
        "each: its own contents and another):",
        "",
        "| policy | decisions right [95 % CI] | sound actions per bottle |",
        "|---|---|---|",
    ]
    for r in res["curve"]:
        lines.append(
            f"| {r['policy']} | {fmt(r['accuracy'], r['accuracy_ci'])} | "
            f"{r['actions_per_bottle']:.2f} |"
        )
    return "\n".join(lines)


def _label(split: str) -> str:
    return "the bench set's clips" if split == "all" else f"{split} split"


def listening_figures(rep: Report, res: dict[str, Any], prefix: str = "") -> str:
    """The accuracy-vs-actions plot and the reliability diagrams; Markdown image links."""
    fig, ax = figure(6.5, 4.2)
    sweep = [r for r in res["curve"] if r["policy"].startswith("sweep")]
    ax.plot([r["actions_per_bottle"] for r in sweep], [100 * r["accuracy"] for r in sweep],
            "o-", color="tab:blue", label="ours, confidence sweep")  # fmt: skip
    for r in sweep:
        ax.annotate(str(r["confidence"]), (r["actions_per_bottle"], 100 * r["accuracy"]),
                    fontsize=7, xytext=(3, -9), textcoords="offset points")  # fmt: skip
    marks = {"paper": ("s", "tab:red"), "ours, earlier": ("^", "tab:grey"), "ours (": ("*", "k")}
    for r in res["curve"]:
        for key, (m, c) in marks.items():
            if r["policy"].startswith(key):
                lo, hi = r["accuracy_ci"]
                ax.errorbar(r["actions_per_bottle"], 100 * r["accuracy"],
                            yerr=[[100 * (r["accuracy"] - lo)], [100 * (hi - r["accuracy"])]],
                            fmt=m, color=c, ms=9, capsize=3, label=r["policy"])  # fmt: skip
    ax.set_xlabel("sound-making actions per bottle")
    ax.set_ylabel("decisions right (%)")
    ax.set_title(f"Per-bottle decisions, {res['bottles']} bottles ({_label(res['split'])})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    link1 = rep.add_figure(f"{prefix}listening_curve", fig, "decisions vs actions")
    fig, _ = figure(9, 4)
    fig.clf()
    for k, (name, rel) in enumerate(res["reliability"].items()):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.plot([0, 1], [0, 1], ":", color="grey")
        for kind, c in (("raw", "tab:red"), ("calibrated", "tab:blue")):
            r = rel[kind]
            xs = [x for x, n in zip(r["confidence"], r["count"], strict=True) if n]
            ys = [y for y, n in zip(r["accuracy"], r["count"], strict=True) if n]
            ax.plot(xs, ys, "o-", color=c, label=f"{kind} (ECE {100 * r['ece']:.1f} %)")
        ax.set_title(f"reliability, {_label(name)}")
        ax.set_xlabel("confidence (largest posterior)")
        ax.set_ylabel("accuracy")
        ax.legend(fontsize=7)
    link2 = rep.add_figure(f"{prefix}reliability", fig, "reliability diagrams")
    return f"{link1}\n\n{link2}"


def listening_section(
    model_ds: Dataset,
    pool_ds: Dataset,
    split: str,
    rep: Report,
    settings: Any,
    paper_model: str | Path | None,
    our_model: str | Path | None,
    title: str,
    prefix: str = "",
) -> tuple[dict[str, Any], str]:
    """The "Listening" report section for ``eval-offline --compare``: the two systems' models
    (:func:`avgcli.pipeline.systems.pick_systems`), ours at ``settings``
    (:class:`~avgcli.pipeline.systems.ListenSettings`); returns (JSON, Markdown)."""
    from avgcli.audio.classifier import AudioClassifier
    from avgcli.pipeline.systems import active_listener, pick_systems

    systems = {s.name: s for s in pick_systems(model_ds, paper_model, our_model, "--model",
                                               no_audio=False)}  # fmt: skip
    paper, ours = systems["paper"], systems["ours"]
    assert paper.model_dir is not None and ours.model_dir is not None
    policy = active_listener(AudioClassifier.load(ours.model_dir), model_ds, ours.model_dir,
                             settings)  # fmt: skip
    res = run_listening(pool_ds, split, model_ds, paper.model_dir, ours.model_dir, policy,
                        model_ds.manifest.provenance.seed)  # fmt: skip
    text = listening_markdown(res)
    rep.add_section(title, text + "\n\n" + listening_figures(rep, res, prefix))
    rep.set("bench.listening" if prefix else "listening", res)
    return res, f"{title}\n\n{text}"
