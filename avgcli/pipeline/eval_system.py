"""The paper's Table III: the whole audio-visual system on the offline test split.

For each test instruction (``instructions.parquet``), its scene (``scenes.parquet``) is served
by the ``replay`` driver: the grounding model finds the candidate bottles and the destination;
for every bottle the robot picks, one held-out clip per action is drawn from the pool of that
bottle's true contents (the audio table's test split) and the audio model decides; the
instruction type's policy then places, puts back or answers (:mod:`avgcli.task.episode`).

Metrics per scene type, fractions in [0, 1]:

* TRA: the grounding is right (:func:`avgcli.task.score.grounding_correct`);
* ARA: of the audio decisions made, the fraction that recognised the bottle's true contents;
* OTSR: the whole task succeeded (:func:`avgcli.task.truth.judge`) — it needs both.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from avgcli.drivers.base import ActionSpec
from avgcli.drivers.replay import ReplayDriver
from avgcli.errors import UsageError
from avgcli.grounding.parse import InstructionRefused
from avgcli.manifest.io import Dataset
from avgcli.pipeline.models import model_dir
from avgcli.pipeline.systems import ListenSettings, with_relations
from avgcli.seeding import stable_seed
from avgcli.stats import clustered_ci, fmt, fmt_points, paired_difference
from avgcli.tables import read_table
from avgcli.task.episode import run_episode
from avgcli.task.score import grounding_correct
from avgcli.task.truth import judge, truth_from_instruction

Progress = Callable[[int, int, str], None]


@dataclass
class Table3Config:
    dataset: Path
    scene: int | None = None
    policy: str = "audio-visual"
    audio_model: Path | None = None
    grounding_model: Path | None = None
    seed: int | None = None
    limit: int | None = None  # at most this many instructions per scene type (quick runs)
    #: the test split scored already by ``evaluate_grounding(scored=...)``: (scene id, text)
    #: -> (SceneScores, expression index); Table III then grounds nothing again
    scored: dict[tuple[str, str], Any] | None = None
    paper_model: str | Path | None = None  # --compare: the paper system's model
    clip_split: str = "test"  # the audio table split clips are drawn from ("all": the bench)
    model_dataset: Path | None = None  # whose models and val split to use (default: dataset)
    # row -> the sentence to use instead (``--phrasings``; None leaves the instruction out)
    rewrite: Callable[[dict[str, Any]], str | None] | None = None
    listen: ListenSettings | None = None  # active listening: confidence, budget, calibration
    #: --compare: every system grounds as ours does (the relation check on), so the difference
    #: is the listening's alone; default: each system its own grounding (systems.RELATIONS)
    same_grounding: bool = False


def decode_scene(row: dict[str, Any], depth_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """RGB uint8 ``(H, W, 3)`` and depth float32 metres ``(H, W)`` from a scenes-table row."""
    bgr = cv2.imdecode(np.frombuffer(row["image"]["bytes"], np.uint8), cv2.IMREAD_COLOR)
    dep = cv2.imdecode(np.frombuffer(row["depth"]["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
    if bgr is None or dep is None:
        raise UsageError(f"scene {row['scene_id']} has an unreadable image; rebuild the tables")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dep.astype(np.float32) * depth_scale


def run_table3(cfg: Table3Config, progress: Progress | None = None) -> list[dict[str, Any]]:
    """Table III rows: ``{"scene", "type", "tra", "tra_ci", "ara", "ara_ci", "otsr",
    "otsr_ci", "n", "actions_per_task"}`` per scene type, for ``cfg.policy`` with
    ``cfg.audio_model`` (default: the active model)."""
    from avgcli.pipeline.systems import make_listener

    ds = Dataset.open(cfg.dataset)
    mds = Dataset.open(cfg.model_dataset) if cfg.model_dataset is not None else ds
    audio_dir = model_dir(mds, "audio", cfg.audio_model, "--model")
    listener = make_listener(cfg.policy, mds, audio_dir, cfg.listen)
    return _evaluate(cfg, ds, {"system": listener}, progress)[0]["system"]


def run_table3_compare(cfg: Table3Config, progress: Progress | None = None) -> dict[str, Any]:
    """Table III for the paper's system and ours on the same instructions, scenes, groundings
    and drawn clips (:mod:`avgcli.pipeline.systems`).

    Returns ``{"paper": [rows], "ours": [rows], "ours_minus_paper": [{"scene", "otsr",
    "otsr_ci", "actions_per_task", "n"}], "systems": [...], "paired": {"instructions": n,
    "shared_clips": k, "mismatched_clips": 0}}``; rows as in :func:`run_table3`; the OTSR
    difference is paired by instruction (:func:`avgcli.stats.paired_difference`). A clip is
    *shared* when both systems performed the same action on the same bottle of the same
    instruction; ``mismatched_clips`` counts shared ones where they heard different clips
    (always 0: the replay driver draws by bottle and action, not by call order).
    """
    from avgcli.pipeline.systems import build_listener, pick_systems

    ds = Dataset.open(cfg.dataset)
    mds = Dataset.open(cfg.model_dataset) if cfg.model_dataset is not None else ds
    systems = pick_systems(mds, cfg.paper_model, cfg.audio_model, "--model", no_audio=False)
    listeners = {s.name: build_listener(s, mds, cfg.listen) for s in systems}
    relations = {s.name: s.relations or cfg.same_grounding for s in systems}
    rows, paired, raw = _evaluate(cfg, ds, listeners, progress, relations)
    gain = []
    for st_id in sorted(raw["ours"]):
        o, p = raw["ours"][st_id], raw["paper"][st_id]
        d, ci = paired_difference(o["otsr"], p["otsr"], o["scene"])
        gain.append(
            {
                "scene": st_id,
                "otsr": d,
                "otsr_ci": ci,
                "actions_per_task": round(_mean(o["actions"]) - _mean(p["actions"]), 4),
                "n": len(o["otsr"]),
            }
        )
    described = []
    for s in systems:
        desc = s.to_json()
        if cfg.same_grounding:
            desc["grounding"] = "network + relation, bowl and height checks (--same-grounding)"
        described.append(desc)
    return {
        **rows,
        "ours_minus_paper": gain,
        "systems": described,
        "paired": paired,
        "same_grounding": cfg.same_grounding,
    }


def _test_instructions(cfg: Table3Config, ds: Dataset) -> list[dict[str, Any]]:
    m = ds.manifest
    instr = [r for r in read_table(ds, "instructions").to_pylist() if r["split"] == "test"]
    if cfg.rewrite is not None:
        worded = [(r, cfg.rewrite(r)) for r in instr]
        instr = [{**r, "text": t} for r, t in worded if t]
    if cfg.scene is not None:
        if cfg.scene not in {s.id for s in m.scene_types}:
            raise UsageError(f"--scene {cfg.scene}: no such scene type in the manifest")
        instr = [r for r in instr if r["scene_type"] == cfg.scene]
    if cfg.limit is not None:
        per: dict[int, int] = defaultdict(int)
        kept = []
        for r in instr:
            if per[r["scene_type"]] < cfg.limit:
                per[r["scene_type"]] += 1
                kept.append(r)
        instr = kept
    if not instr:
        raise UsageError("no test instructions to evaluate; run `avg build-dataset` with scenes")
    return instr


class _Logged(ReplayDriver):
    """The replay driver, noting which recorded clip it served for each bottle and action."""

    def __init__(self, options: dict[str, Any]) -> None:
        super().__init__(options)
        self.heard: dict[tuple[str, str, int], str] = {}
        self.replayed = 0  # clips served again after their pool was exhausted

    def perform(self, action: ActionSpec) -> Any:
        clip = super().perform(action)
        held = self._held.id if self._held is not None else "hand"
        n = sum(1 for k in self.heard if k[:2] == (held, action.name))
        self.heard[(held, action.name, n)] = str(clip.meta.get("source"))
        self.replayed += int(bool(clip.meta.get("replayed")))
        return clip


def _evaluate(
    cfg: Table3Config,
    ds: Dataset,
    listeners: dict[str, Any],
    progress: Progress | None,
    relations: dict[str, bool] | None = None,
) -> tuple[dict[str, list[dict[str, Any]]], dict[str, int], dict[str, Any]]:
    """Rows per system name of ``listeners``, each instruction scored once and every system
    run on it from the same start (scene, episode seed, clip draws). ``relations``: per
    system, whether its grounding checks a relational reference by geometry (default: yes);
    the selection is then made per system from the same scores."""
    from avgcli.grounding.infer import Grounder
    from avgcli.grounding.parse import parse_instruction
    from avgcli.grounding.tables import layout_from_objects

    m = ds.manifest
    if m.camera is None:
        raise UsageError("the data set has no camera settings; Table III needs scenes")
    mds = Dataset.open(cfg.model_dataset) if cfg.model_dataset is not None else ds
    net = Grounder.load(model_dir(mds, "grounding", cfg.grounding_model, "--grounding-model"), m)
    rel = {name: (relations or {}).get(name, True) for name in listeners}
    grounders = {flag: with_relations(net, flag) for flag in set(rel.values())}
    scenes = {r["scene_id"]: r for r in read_table(ds, "scenes").to_pylist()}
    instr = _test_instructions(cfg, ds)
    driver = _Logged({"dataset": str(ds.root), "split": cfg.clip_split})
    driver.connect()
    actions = {
        a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
        for a in m.actions
    }
    seed = cfg.seed if cfg.seed is not None else m.provenance.seed
    stats: dict[str, dict[int, dict[str, list[Any]]]] = {
        name: defaultdict(lambda: defaultdict(list)) for name in listeners
    }
    paired = {"instructions": len(instr), "shared_clips": 0, "mismatched_clips": 0}
    decoded: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    try:
        for k, row in enumerate(instr):
            if progress is not None:
                progress(k, len(instr), f"scene {row['scene_type']}")
            srow = scenes[row["scene_id"]]
            if row["scene_id"] not in decoded:
                decoded = {row["scene_id"]: decode_scene(srow, m.camera.depth_scale)}
            rgb, depth = decoded[row["scene_id"]]
            size = int(rgb.shape[1])
            layout = layout_from_objects(int(srow["scene_type"]), srow["objects"], size)
            ep_seed = stable_seed(seed, "table3", row["instruction_id"])
            truth = truth_from_instruction(row)
            hit = cfg.scored.get((row["scene_id"], row["text"])) if cfg.scored else None
            try:
                groundings = {}
                for flag, g in grounders.items():
                    if hit is not None:  # scored already by the grounding evaluation: reuse
                        parsed = parse_instruction(row["text"], m)
                        groundings[flag] = g.from_scores(hit[0], hit[1], parsed, depth, rgb)
                    else:
                        groundings[flag] = g.ground(rgb, depth, row["text"])
            except InstructionRefused:  # a re-worded sentence the parse refuses: a miss
                for name in listeners:
                    st = stats[name][int(row["scene_type"])]
                    st["tra"].append(0.0)
                    st["otsr"].append(0.0)
                    st["actions"].append(0.0)
                    st["scene"].append(row["scene_id"])
                continue
            tras = {f: float(grounding_correct(g, truth, layout)) for f, g in groundings.items()}
            heard: list[dict[tuple[str, str, int], str]] = []
            for name, listener in listeners.items():
                driver.use_scene(rgb, depth, layout, ep_seed)  # the same start for each system
                driver.heard = {}
                rng = np.random.default_rng(ep_seed)
                grounding = groundings[rel[name]]
                ep = run_episode(driver, _Fixed(grounding), listener, actions, row["text"], rng)
                heard.append(driver.heard)
                st = stats[name][int(row["scene_type"])]
                st["tra"].append(tras[rel[name]])
                st["ara"].extend(float(c) for c in ep.audio_correct)
                st["ara_scene"].extend(row["scene_id"] for _ in ep.audio_correct)
                st["otsr"].append(float(judge(ep, truth, driver.layout)))
                st["actions"].append(float(ep.sound_actions))
                st["scene"].append(row["scene_id"])
            for other in heard[1:]:
                common = set(heard[0]) & set(other)
                paired["shared_clips"] += len(common)
                paired["mismatched_clips"] += sum(heard[0][c] != other[c] for c in common)
        if progress is not None:
            progress(len(instr), len(instr), "done")
        paired["replayed_clips"] = driver.replayed
    finally:
        driver.disconnect()
    return {name: _rows(m, st) for name, st in stats.items()}, paired, stats


def _rows(m: Any, stats: dict[int, dict[str, list[Any]]]) -> list[dict[str, Any]]:
    """Per scene type: the fractions with their 95 % intervals (a bootstrap over the recorded
    scenes, which several instructions share; :func:`avgcli.stats.clustered_ci`)."""
    rows = []
    for st_id in sorted(stats):
        s = stats[st_id]
        rows.append(
            {
                "scene": st_id,
                "type": m.scene_type(st_id).instruction_type,
                "tra": _mean(s["tra"]),
                "tra_ci": clustered_ci(s["tra"], s["scene"]),
                "ara": _mean(s["ara"]),
                "ara_ci": clustered_ci(s["ara"], s["ara_scene"]),
                "otsr": _mean(s["otsr"]),
                "otsr_ci": clustered_ci(s["otsr"], s["scene"]),
                "n": len(s["tra"]),
                "actions_per_task": _mean(s["actions"]),
            }
        )
    return rows


class _Fixed:
    """A grounder that returns a grounding computed already (so it is scored and run once)."""

    def __init__(self, grounding: Any) -> None:
        self.grounding = grounding

    def ground(self, rgb: np.ndarray, depth: np.ndarray, text: str) -> Any:
        return self.grounding


def _mean(xs: list[float]) -> float:
    return round(float(np.mean(xs)), 4) if xs else float("nan")


TABLE3_PAPER = {
    1: (0.875, 0.714, 0.683),
    2: (0.625, 0.687, 0.542),
    3: (0.517, 0.424, 0.396),
    4: (0.708, 0.564, 0.485),
    5: (0.458, 0.642, 0.401),
    6: (0.416, 0.665, 0.354),
}


def _pct(x: float | None, ci: list[float] | None = None) -> str:
    """A fraction as a percentage with its interval; '-' where nothing was measured."""
    return fmt(x, ci)


def table3_markdown(rows: list[dict[str, Any]]) -> str:
    """Table III as the paper lays it out, with the paper's numbers beside ours."""
    lines = [
        "| Scene type | manipulation type | TRA [95 % CI] | ARA [95 % CI] | OTSR [95 % CI] | n "
        "| paper TRA/ARA/OTSR |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = TABLE3_PAPER.get(r["scene"])
        paper = "/".join(f"{v:.1%}" for v in p) if p else "-"
        lines.append(
            f"| scene{r['scene']} | {r['type'].capitalize()} | {_pct(r['tra'], r.get('tra_ci'))} | "
            f"{_pct(r['ara'], r.get('ara_ci'))} | {_pct(r['otsr'], r.get('otsr_ci'))} | "
            f"{r['n']} | {paper} |"
        )
    return "\n".join(lines) + "\n\n" + CI_NOTE


CI_NOTE = (
    "95 % CI: Wilson at the effective sample size of a bootstrap over the recorded scenes "
    "(several instructions share a scene; docs/task.md, Intervals)."
)


def table3_compare_markdown(result: dict[str, Any]) -> str:
    """One table, three rows per scene type: the paper's published numbers, the paper's
    system on our data, ours (same instructions and clips)."""
    lines = [
        "| Scene type | manipulation type | system | TRA [95 % CI] | ARA [95 % CI] "
        "| OTSR [95 % CI] | actions / task | n |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ours = {r["scene"]: r for r in result["ours"]}
    gain = {r["scene"]: r for r in result.get("ours_minus_paper", [])}
    for r in result["paper"]:
        sc = r["scene"]
        p = TABLE3_PAPER.get(sc)
        kind = r["type"].capitalize()
        if p:
            lines.append(
                f"| scene{sc} | {kind} | paper, published | {fmt(p[0])} | {fmt(p[1])} | "
                f"{fmt(p[2])} | - | |"
            )
        for label, row in (("paper's system, this data set", r), ("ours", ours.get(sc))):
            if row is None:
                continue
            lines.append(
                f"| scene{sc} | {kind} | {label} | {_pct(row['tra'], row.get('tra_ci'))} | "
                f"{_pct(row['ara'], row.get('ara_ci'))} | "
                f"{_pct(row['otsr'], row.get('otsr_ci'))} | "
                f"{_num(row['actions_per_task'])} | {row['n']} |"
            )
        g = gain.get(sc)
        if g is not None:
            lines.append(
                f"| scene{sc} | {kind} | **ours − paper's system** | "
                f"{_tra_gain(ours[sc], r) if sc in ours else ''} | | "
                f"**{fmt_points(g['otsr'], g.get('otsr_ci'))}** | "
                f"{g['actions_per_task']:+.2f} | {g['n']} |"
            )
    used = "; ".join(_describe(s) for s in result.get("systems", []))
    pair = result.get("paired", {})
    return "\n".join(lines) + (
        f"\n\nSystems: {used}. Both ran on the same {pair.get('instructions', '?')} "
        f"instructions, detections and clip draws ({pair.get('shared_clips', 0)} clips heard "
        f"by both, {pair.get('mismatched_clips', 0)} differing, "
        f"{pair.get('replayed_clips', 0)} served again). {CI_NOTE} The difference is "
        "paired by instruction: Newcombe's interval for paired proportions at the same "
        "effective sample size."
    )


def _num(x: float | None) -> str:
    return "-" if x is None or x != x else f"{x:.2f}"


def _describe(s: dict[str, Any]) -> str:
    return (
        f"{s['system']} = model `{s['model']}` (recipe {s['recipe']}, {s['chosen_by']}), "
        f"{s['policy']} listening, {s['method']}; grounding: {s.get('grounding', '?')}"
    )


def _tra_gain(ours: dict[str, Any], paper: dict[str, Any]) -> str:
    """TRA of ours − the paper's system, in points ("same grounding" when equal)."""
    d = float(ours["tra"]) - float(paper["tra"])
    return "(same grounding)" if abs(d) < 1e-12 else f"{100 * d:+.1f} pts"
