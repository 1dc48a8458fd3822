"""The paper's Table III: the whole audio-visual system on the offline test split.

For each test instruction (``instructions.parquet``), its scene (``scenes.parquet``) is served
by the ``replay`` driver: the grounding model finds the candidate bottles and the destination;
for every bottle the robot picks, one held-out clip per action is drawn from the pool of that
bottle's true contents (the audio table's test split) and the audio model decides; the
instruction type's policy then places, puts back or answers (:mod:`avgcli.task.episode`).

Metrics per scene type, fractions in [0, 1]:

* TRA: the grounding is right (:func:`avgcli.task.score.grounding_correct`);
* ARA: of the audio decisions made, the fraction that recognised the bottle's true contents;
* OTSR: the whole task succeeded (:func:`avgcli.task.episode.judge`) — it needs both.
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
from avgcli.seeding import stable_seed
from avgcli.tables import read_table
from avgcli.task.episode import judge, run_episode
from avgcli.task.score import grounding_correct
from avgcli.task.truth import truth_from_instruction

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
    # row -> the sentence to use instead (``--phrasings``; None leaves the instruction out)
    rewrite: Callable[[dict[str, Any]], str | None] | None = None


def decode_scene(row: dict[str, Any], depth_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """RGB uint8 ``(H, W, 3)`` and depth float32 metres ``(H, W)`` from a scenes-table row."""
    bgr = cv2.imdecode(np.frombuffer(row["image"]["bytes"], np.uint8), cv2.IMREAD_COLOR)
    dep = cv2.imdecode(np.frombuffer(row["depth"]["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
    if bgr is None or dep is None:
        raise UsageError(f"scene {row['scene_id']} has an unreadable image; rebuild the tables")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dep.astype(np.float32) * depth_scale


def run_table3(cfg: Table3Config, progress: Progress | None = None) -> list[dict[str, Any]]:
    """Table III rows: ``{"scene", "type", "tra", "ara", "otsr", "n"}`` per scene type."""
    from avgcli.grounding.infer import Grounder
    from avgcli.grounding.tables import layout_from_objects
    from avgcli.pipeline.run_task import make_listener

    ds = Dataset.open(cfg.dataset)
    m = ds.manifest
    if m.camera is None:
        raise UsageError("the data set has no camera settings; Table III needs scenes")
    grounder = Grounder.load(
        model_dir(ds, "grounding", cfg.grounding_model, "--grounding-model"), m
    )
    audio_dir = model_dir(ds, "audio", cfg.audio_model, "--model")
    listener = make_listener(cfg.policy, ds, audio_dir, None)
    scenes = {r["scene_id"]: r for r in read_table(ds, "scenes").to_pylist()}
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
    driver = ReplayDriver({"dataset": str(ds.root), "split": "test"})
    driver.connect()
    actions = {
        a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
        for a in m.actions
    }
    seed = cfg.seed if cfg.seed is not None else m.provenance.seed
    stats: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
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
            driver.use_scene(rgb, depth, layout, ep_seed)
            truth = truth_from_instruction(row)
            rng = np.random.default_rng(ep_seed)
            st = stats[int(row["scene_type"])]
            try:
                grounding = grounder.ground(rgb, depth, row["text"])
            except InstructionRefused:  # a re-worded sentence the parse refuses: a miss
                st["tra"].append(0.0)
                st["otsr"].append(0.0)
                st["actions"].append(0.0)
                continue
            ep = run_episode(driver, _Fixed(grounding), listener, actions, row["text"], rng)
            after = driver.layout
            st["tra"].append(float(grounding_correct(grounding, truth, layout)))
            st["ara"].extend(float(c) for c in ep.audio_correct)
            st["otsr"].append(float(judge(ep, truth, after)))
            st["actions"].append(float(ep.sound_actions))
        if progress is not None:
            progress(len(instr), len(instr), "done")
    finally:
        driver.disconnect()
    rows = []
    for st_id in sorted(stats):
        s = stats[st_id]
        rows.append(
            {
                "scene": st_id,
                "type": m.scene_type(st_id).instruction_type,
                "tra": _mean(s["tra"]),
                "ara": _mean(s["ara"]),
                "otsr": _mean(s["otsr"]),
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


def _pct(x: float) -> str:
    """A fraction as a percentage; '-' where nothing was measured (no audio decision made)."""
    return "-" if x != x else f"{x:.1%}"


def table3_markdown(rows: list[dict[str, Any]]) -> str:
    """Table III as the paper lays it out, with the paper's numbers beside ours."""
    lines = [
        "| Scene type | manipulation type | TRA | ARA | OTSR | n | paper TRA/ARA/OTSR |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = TABLE3_PAPER.get(r["scene"])
        paper = "/".join(f"{v:.1%}" for v in p) if p else "-"
        lines.append(
            f"| scene{r['scene']} | {r['type'].capitalize()} | {_pct(r['tra'])} | "
            f"{_pct(r['ara'])} | {_pct(r['otsr'])} | {r['n']} | {paper} |"
        )
    return "\n".join(lines)
