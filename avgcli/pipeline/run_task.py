"""``avg run-task``: carry out instructions in the closed loop on a driver, live.

One instruction (``avg run-task "Find the bottle with the pills, put it in the left bowl"``)
or ``--episodes K`` fresh scenes with drawn instructions, under one listening policy or all
three side by side (``--compare``). Every step goes to a trace folder
(``<dataset>/traces/<run>/``); success is judged from the driver's ground truth where it has
one, else by asking the operator.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avgcli.drivers.base import ActionSpec, Driver, DriverError
from avgcli.drivers.registry import driver_for
from avgcli.errors import UsageError, unknown
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import Manifest
from avgcli.pipeline.models import model_dir
from avgcli.seeding import stable_seed
from avgcli.task.episode import EpisodeResult, Truth, judge, make_safe, run_episode
from avgcli.task.listen import ActiveListen, FullListen, ListenPolicy, NoAudio
from avgcli.task.trace import Trace
from avgcli.task.truth import truth_from_instruction, truth_from_text

POLICIES = ("audio-visual", "no-audio", "active")
StepFn = Callable[[str], None]


@dataclass
class RunTaskConfig:
    instruction: str | None = None
    dataset: Path = Path("datasets/paper")
    scene: int | None = None
    episodes: int | None = None
    policy: str = "audio-visual"
    compare: bool = False
    seed: int | None = None
    driver: str | None = None
    driver_options: dict[str, Any] = field(default_factory=dict)
    audio_model: Path | None = None
    grounding_model: Path | None = None
    threshold: float | None = None
    trace_dir: Path | None = None


@dataclass
class PolicyReport:
    policy: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    successes: list[bool | None] = field(default_factory=list)

    @property
    def otsr(self) -> float:
        judged = [s for s in self.successes if s is not None]
        return sum(judged) / len(judged) if judged else float("nan")

    @property
    def actions_per_task(self) -> float:
        n = len(self.episodes)
        return sum(e.sound_actions for e in self.episodes) / n if n else float("nan")

    def to_json(self, trace: str) -> dict[str, Any]:
        return {
            "episodes": len(self.episodes),
            "policy": self.policy,
            "otsr": round(self.otsr, 4),
            "actions_per_task": round(self.actions_per_task, 3),
            "trace": trace,
        }


@dataclass
class RunTaskResult:
    reports: list[PolicyReport]
    trace: str
    error: str | None = None
    interrupted: bool = False


def make_listener(
    policy: str,
    ds: Dataset,
    audio_dir: Path | None,
    threshold: float | None,
) -> ListenPolicy:
    """Build a listening policy with the data set's audio model."""
    m = ds.manifest
    if policy == "no-audio":
        return NoAudio()
    from avgcli.audio.classifier import AudioClassifier

    assert audio_dir is not None
    clf = AudioClassifier.load(audio_dir)
    actions = m.action_names
    if policy == "audio-visual":
        return FullListen(clf, actions, m.audio.sample_rate, m.audio.decision)
    from avgcli.task.confusions import load_confusions

    conf = load_confusions(audio_dir, ds)
    thr = threshold if threshold is not None else m.audio.active_threshold
    return ActiveListen(clf, actions, m.audio.sample_rate, conf, threshold=thr)


def _scene_for(m: Manifest, scene: int | None, itype: str | None) -> Any:
    if scene is not None:
        try:
            return m.scene_type(scene)
        except KeyError:
            ids = [s.id for s in m.scene_types]
            raise UsageError(
                f"--scene {scene}: no such scene type; the manifest has {ids}"
            ) from None
    for st in m.scene_types:
        if st.instruction_type == itype:
            return st
    raise UsageError("give --scene N: the manifest has no scene type for this instruction")


def _draw_instruction(m: Manifest, layout: Any, itype: str, rng: np.random.Generator) -> Any:
    from avgcli.grounding.instructions import generate_for_scene

    assert m.instructions is not None
    templates = [t for t in m.instructions.templates if t.type == itype]
    got = generate_for_scene("live", layout, m, itype, 1, templates, rng)  # type: ignore[arg-type]
    return got[0] if got else None


def _ask_operator(text: str) -> bool | None:
    if not sys.stdin.isatty():
        return None
    import typer

    return typer.confirm(f"Did the robot carry out {text!r} correctly?")


def run_task(cfg: RunTaskConfig, on_step: StepFn | None = None) -> RunTaskResult:
    """Run the closed loop as ``cfg`` says. Faults and Ctrl-C end the run with ``error`` set
    after the world is made safe and the trace saved; they do not raise."""
    ds = Dataset.open(cfg.dataset)
    m = ds.manifest
    if cfg.policy not in POLICIES:
        raise unknown("policy", cfg.policy, list(POLICIES), "--policy")
    if cfg.instruction is None and cfg.episodes is None:
        raise UsageError('give an instruction ("Find the bottle with ...") or --episodes K')
    if cfg.episodes is not None and cfg.episodes < 1:
        raise UsageError(f"--episodes {cfg.episodes} must be at least 1")
    policies = list(POLICIES) if cfg.compare else [cfg.policy]
    from avgcli.grounding.infer import Grounder
    from avgcli.grounding.parse import parse_instruction

    parsed = parse_instruction(cfg.instruction, m) if cfg.instruction else None
    g_dir = model_dir(ds, "grounding", cfg.grounding_model, "--grounding-model")
    a_dir = (
        model_dir(ds, "audio", cfg.audio_model, "--audio-model")
        if any(p != "no-audio" for p in policies)
        else None
    )
    grounder = Grounder.load(g_dir, m)
    listeners = {p: make_listener(p, ds, a_dir, cfg.threshold) for p in policies}
    seed = cfg.seed if cfg.seed is not None else m.provenance.seed
    driver = driver_for(m.driver, cfg.driver, cfg.driver_options)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = (
        cfg.trace_dir or ds.root / "traces" / f"{stamp}-{'compare' if cfg.compare else cfg.policy}"
    )
    actions = {
        a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
        for a in m.actions
    }
    reports = {p: PolicyReport(p) for p in policies}
    result = RunTaskResult(list(reports.values()), str(folder))
    n_episodes = cfg.episodes or 1
    meta = {
        "instruction": cfg.instruction,
        "policies": policies,
        "driver": driver.name,
        "seed": seed,
        "scene": cfg.scene,
        "episodes": n_episodes,
    }
    with Trace(folder, meta) as trace:
        try:
            driver.connect()
            driver.configure(
                sample_rate=m.audio.sample_rate, camera=m.camera, contents=m.content_names
            )
            index = 0
            for k in range(n_episodes):
                ep_seed = stable_seed(seed, "episode", k)
                st = _scene_for(m, cfg.scene, parsed.type if parsed else None)
                for policy in policies:
                    # Same scene and instruction for every policy: a paired comparison.
                    _set_scene(driver, st, ep_seed, cfg)
                    layout = driver.capture().layout
                    text, truth = _instruction_and_truth(cfg, m, parsed, layout, st, ep_seed)
                    trace.begin_episode(
                        index, policy=policy, text=text, scene_type=st.id, seed=ep_seed
                    )
                    index += 1
                    rng = np.random.default_rng(stable_seed(ep_seed, "policy-rng", policy))
                    ep = run_episode(driver, grounder, listeners[policy], actions, text, rng, trace)
                    _drain(driver, trace)
                    after = driver.capture().layout if ep.error is None else None
                    success: bool | None
                    if ep.error is not None:
                        success = False
                    elif truth is not None and after is not None:
                        success = judge(ep, truth, after)
                    else:
                        success = _ask_operator(text)
                    ep.success = success
                    reports[policy].episodes.append(ep)
                    reports[policy].successes.append(success)
                    trace.step(
                        "result",
                        policy=policy,
                        success=success,
                        sound_actions=ep.sound_actions,
                        error=ep.error,
                    )
                    if on_step is not None:
                        mark = {True: "ok", False: "FAIL", None: "?"}[success]
                        on_step(
                            f"[{policy}] #{k + 1}: {text}  -> {mark} "
                            f"({ep.sound_actions} sound actions)"
                        )
                    if ep.error is not None:
                        result.error, result.interrupted = ep.error, ep.interrupted
                        return result
        except KeyboardInterrupt:
            result.error, result.interrupted = "interrupted (Ctrl-C)", True
            trace.step("error", message=result.error)
            make_safe(driver, trace)
        except UsageError:
            raise
        except Exception as e:  # a driver's own exception (RuntimeError, OSError, DriverError)
            result.error = f"{type(e).__name__}: {e}"
            trace.step("error", message=result.error)
            make_safe(driver, trace)
        finally:
            _drain(driver, trace)
            driver.disconnect()
            trace.step(
                "end", error=result.error, summary=[r.to_json(str(folder)) for r in result.reports]
            )
    return result


def _instruction_and_truth(
    cfg: RunTaskConfig, m: Manifest, parsed: Any, layout: Any, st: Any, seed: int
) -> tuple[str, Truth | None]:
    if cfg.instruction is not None:
        truth = truth_from_text(parsed, layout, m) if layout is not None else None
        return cfg.instruction, truth
    if layout is None:
        raise UsageError("this driver cannot draw instructions; give the instruction text")
    rng = np.random.default_rng(stable_seed(seed, "instruction"))
    instr = _draw_instruction(m, layout, st.instruction_type, rng)
    if instr is None:
        raise UsageError(f"scene type {st.id} gave a scene with no valid instruction")
    return instr.text, truth_from_instruction(instr)


def _set_scene(driver: Driver, st: Any, seed: int, cfg: RunTaskConfig) -> None:
    """A fresh scene where the driver can make one; a real cell works on the table as it is."""
    try:
        driver.new_scene(st, seed)
    except DriverError as e:
        if cfg.instruction is None or cfg.scene is not None:
            raise UsageError(
                f"driver {driver.name!r} cannot set up scenes ({e}); arrange the table and "
                "give the instruction text without --scene/--episodes"
            ) from e


def _drain(driver: Driver, trace: Trace) -> None:
    """Write the motions the driver planned (drivers that keep them, e.g. ``ur``) to the trace."""
    try:
        for event in driver.drain_events():
            trace.step("motion", **{k: v for k, v in event.items() if k != "kind"})
    except Exception:  # a trace line is not worth masking the run's own outcome
        pass
