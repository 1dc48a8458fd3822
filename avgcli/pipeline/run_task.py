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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avgcli.drivers.base import ActionSpec, Driver, DriverError
from avgcli.drivers.registry import driver_for
from avgcli.errors import UsageError, unknown
from avgcli.fsio import claim_folder
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import Manifest
from avgcli.pipeline.draw import draw_instruction
from avgcli.pipeline.models import model_dir
from avgcli.pipeline.online import PolicyReport, RunTaskResult
from avgcli.pipeline.phrasing_runs import Phrasings
from avgcli.pipeline.systems import ListenSettings, make_listener, with_relations
from avgcli.seeding import stable_seed
from avgcli.task.episode import EpisodeResult, make_safe, run_episode
from avgcli.task.listen import ListenPolicy
from avgcli.task.trace import Trace, TraceObserver
from avgcli.task.truth import (
    Truth,
    judge,
    truth_from_instruction,
    truth_from_text,
    truth_line,
    unfit_reason,
)

POLICIES = ("audio-visual", "no-audio", "active")
#: ``--system``: a system of :mod:`avgcli.pipeline.systems` (model and listening policy).
SYSTEM_NAMES = ("ours", "paper", "no-audio")
#: Scenes drawn for a typed instruction before saying that the scene type cannot carry it out.
FIT_DRAWS = 200
StepFn = Callable[[str], None]

__all__ = ["PolicyReport", "RunTaskConfig", "RunTaskResult", "run_task"]


@dataclass
class RunTaskConfig:
    instruction: str | None = None
    dataset: Path = Path("datasets/paper")
    scene: int | None = None
    episodes: int | None = None
    policy: str | None = None  # a listening policy with the active (or --audio-model) model
    system: str | None = None  # a system (default: ours, unless a policy is given)
    compare: bool = False
    seed: int | None = None
    driver: str | None = None
    driver_options: dict[str, Any] = field(default_factory=dict)
    audio_model: Path | None = None
    grounding_model: Path | None = None
    listen: ListenSettings | None = None  # active listening: --confidence, --max-actions
    trace_dir: Path | None = None
    observer: TraceObserver | None = None  # sees every trace line (e.g. avgcli.view's recorder)
    paper_model: Path | None = None  # --compare: the paper system's audio model
    phrasings: Path | None = None  # render drawn instructions with these
    device: str = "cpu"  # where the networks run: cpu, cuda, cuda:N or auto (compute.py)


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


def _ask_operator(text: str) -> bool | None:
    if not sys.stdin.isatty():
        return None
    import typer

    return typer.confirm(f"Did the robot carry out {text!r} correctly?")


def run_task(cfg: RunTaskConfig, on_step: StepFn | None = None) -> RunTaskResult:
    """Run the closed loop as ``cfg`` says. Faults and Ctrl-C end the run with ``error`` set
    after the world is made safe and the trace saved; they do not raise. The networks run on
    ``cfg.device`` (:func:`avgcli.compute.using`)."""
    from avgcli import compute

    with compute.using(cfg.device):
        return _run_task(cfg, on_step)


def _run_task(cfg: RunTaskConfig, on_step: StepFn | None) -> RunTaskResult:
    ds = Dataset.open(cfg.dataset)
    m = ds.manifest
    _check(cfg)
    from avgcli.grounding.infer import Grounder
    from avgcli.grounding.parse import parse_instruction

    # Everything that can refuse the sentence happens here, before the driver connects;
    # `is not None`: an empty instruction is parsed, and refused, like a blank one.
    parsed = parse_instruction(cfg.instruction, m) if cfg.instruction is not None else None
    phrasing = Phrasings.load(cfg, m)
    g_dir = model_dir(ds, "grounding", cfg.grounding_model, "--grounding-model")
    # `policies` names the runs: the listening policy, or the systems.
    policies, listeners, reports, described, relations = _runs(cfg, ds)
    net = Grounder.load(g_dir, m)
    grounders = {p: with_relations(net, relations[p]) for p in policies}  # one network
    seed = cfg.seed if cfg.seed is not None else m.provenance.seed
    driver = driver_for(m.driver, cfg.driver, cfg.driver_options)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = "compare" if cfg.compare else policies[0]
    folder = cfg.trace_dir or claim_folder(ds.root / "traces", f"{stamp}-{name}")
    actions = {
        a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
        for a in m.actions
    }
    result = RunTaskResult(list(reports.values()), str(folder))
    result.notices = list(parsed.notices) if parsed else []
    say = on_step if on_step is not None else (lambda line: None)
    for line in described:  # which model each system listens with, once all loaded
        say(line)
    for note in result.notices:  # "read 'hawthron' as 'hawthorn'", before anything runs
        say(f"note: {note}")
    n_episodes = cfg.episodes or 1
    meta = {
        "instruction": cfg.instruction,
        "policies": policies,
        "driver": driver.name,
        "seed": seed,
        "scene": cfg.scene,
        "episodes": n_episodes,
        "contents": m.content_names,  # the order of the posteriors in `classify` steps
    }
    with Trace(folder, meta, cfg.observer) as trace:
        try:
            driver.connect()
            driver.check_actions(actions.values())  # before anything moves: exit 2
            driver.configure(
                sample_rate=m.audio.sample_rate, camera=m.camera, contents=m.content_names
            )
            index = 0
            for k in range(n_episodes):
                ep_seed = stable_seed(seed, "episode", k)
                st = _scene_for(m, cfg.scene, parsed.type if parsed else None)
                scene_seed = _fit_scene(driver, st, ep_seed, cfg, m, parsed)
                for policy in policies:
                    # Same scene and instruction for every policy: a paired comparison.
                    _set_scene(driver, st, scene_seed, cfg)
                    layout = driver.capture().layout
                    text, truth = _instruction_and_truth(cfg, m, parsed, layout, st, ep_seed)
                    refused = None
                    if phrasing is not None:
                        text, refused = phrasing.rephrase(
                            m, layout, st, ep_seed, policy == policies[0]
                        )
                    trace.begin_episode(
                        index, policy=policy, text=text, scene_type=st.id, seed=scene_seed
                    )
                    index += 1
                    rng = np.random.default_rng(stable_seed(ep_seed, "policy-rng", policy))
                    if refused is not None:  # the parse refused it: nothing moves
                        ep = EpisodeResult(text, st.instruction_type, None, policy, refused=refused)
                        trace.step("refused", message=refused)
                    else:
                        ep = run_episode(
                            driver, grounders[policy], listeners[policy], actions, text, rng, trace
                        )
                        _drain(driver, trace)
                    if ep.refused is not None and cfg.instruction is not None:
                        raise UsageError(f"{ep.refused}; nothing was moved")
                    _judge(ep, truth, driver, text)
                    reports[policy].episodes.append(ep)
                    reports[policy].successes.append(ep.success)
                    trace.step(
                        "result",
                        policy=policy,
                        success=ep.success,
                        sound_actions=ep.sound_actions,
                        error=ep.error,
                        misses=[m["kind"] for m in ep.misses],
                        none_found=ep.none_found,
                        unknown=ep.unknown,
                        truth=None if truth is None else asdict(truth),
                    )
                    say(_episode_line(policy, k, text, ep))
                    if truth is not None and ep.error is None and ep.refused is None:
                        say("    " + truth_line(ep, truth, layout))
                    if ep.error is not None:
                        result.error, result.interrupted = ep.error, ep.interrupted
                        return result
        except KeyboardInterrupt:
            result.error, result.interrupted = "interrupted (Ctrl-C)", True
            make_safe(driver, trace)  # the arm first, the trace line after
            trace.step("error", message=result.error)
        except UsageError:
            raise
        except Exception as e:  # a driver's own exception (RuntimeError, OSError, DriverError)
            result.error = f"{type(e).__name__}: {e}"
            make_safe(driver, trace)
            trace.step("error", message=result.error)
        finally:
            _drain(driver, trace)
            driver.disconnect()
            if phrasing is not None:
                result.phrasings = phrasing.summary()
            trace.step(
                "end", error=result.error, summary=[r.to_json(str(folder)) for r in result.reports]
            )
    return result


def _check(cfg: RunTaskConfig) -> None:
    """Refuse flags that do not go together, before anything is loaded."""
    if cfg.policy is not None and cfg.policy not in POLICIES:
        raise unknown("policy", cfg.policy, list(POLICIES), "--policy")
    if cfg.system is not None and cfg.system not in SYSTEM_NAMES:
        raise unknown("system", cfg.system, list(SYSTEM_NAMES), "--system")
    if cfg.system is not None and cfg.policy is not None:
        raise UsageError(
            f"--system {cfg.system} and --policy {cfg.policy} both say how to listen; give one"
        )
    if cfg.compare and (cfg.system is not None or cfg.policy is not None):
        raise UsageError("--compare runs every system; it does not go with --system/--policy")
    if cfg.instruction is None and cfg.episodes is None:
        raise UsageError('give an instruction ("Find the bottle with ...") or --episodes K')
    if cfg.episodes is not None and cfg.episodes < 1:
        raise UsageError(f"--episodes {cfg.episodes} must be at least 1")
    if cfg.paper_model is not None and not cfg.compare:
        raise UsageError("--paper-model names the paper system's model; it goes with --compare")


def _judge(ep: EpisodeResult, truth: Truth | None, driver: Driver, text: str) -> None:
    """Set ``ep.success``: from the driver's true layout after the episode where it has one,
    else by asking the operator; a fault or a refusal is a failure."""
    after = driver.capture().layout if ep.error is None else None
    if ep.error is not None or ep.refused is not None:
        ep.success = False
    elif truth is not None and after is not None:
        ep.success = judge(ep, truth, after)
    else:
        ep.success = _ask_operator(text)


def _episode_line(policy: str, k: int, text: str, ep: EpisodeResult) -> str:
    """``[ours] #1: Find the bottle ...  -> ok (5 sound actions)``."""
    mark = {True: "ok", False: "FAIL", None: "?"}[ep.success]
    why = f", refused: {ep.refused}" if ep.refused else ""
    if ep.misses:
        why += ", grounding miss: " + ", ".join(m["kind"] for m in ep.misses)
    if ep.unknown:
        which = ", ".join(f"#{c + 1}" for c in ep.unknown)
        why += f", put back as an unknown sound (fits no known contents): bottle {which}"
    if ep.none_found:
        why += f", no bottle here holds {ep.content}"
    return f"[{policy}] #{k + 1}: {text}  -> {mark} ({ep.sound_actions} sound actions{why})"


def _runs(
    cfg: RunTaskConfig, ds: Dataset
) -> tuple[
    list[str], dict[str, ListenPolicy], dict[str, PolicyReport], list[str], dict[str, bool]
]:
    """The runs of one episode: ``--compare``: the systems paper, no-audio and ours
    (:mod:`avgcli.pipeline.systems`); ``--policy P``: that listening policy with the active
    (or ``--audio-model``) model; else one system, ours by default. Also one line per system
    saying which model it listens with, and per run whether its grounding checks relations by
    geometry (ours and a bare ``--policy``: yes; the paper's system and the baseline: no)."""
    from avgcli.pipeline.systems import build_listener, pick_system, pick_systems

    if cfg.policy is not None:
        a_dir = (
            model_dir(ds, "audio", cfg.audio_model, "--audio-model")
            if cfg.policy != "no-audio"
            else None
        )
        listener = make_listener(cfg.policy, ds, a_dir, cfg.listen)
        one = cfg.policy
        return [one], {one: listener}, {one: PolicyReport(one)}, [], {one: True}
    if cfg.compare:
        systems = pick_systems(ds, cfg.paper_model, cfg.audio_model, "--audio-model", True)
    else:
        systems = [pick_system(ds, cfg.system or "ours", cfg.audio_model, "--audio-model")]
    names = [s.name for s in systems]
    listeners = {s.name: build_listener(s, ds, cfg.listen) for s in systems}
    reports = {s.name: PolicyReport(s.policy, system=s.name, model=s.model) for s in systems}
    return names, listeners, reports, [s.describe() for s in systems], {
        s.name: s.relations for s in systems
    }


def _fit_scene(
    driver: Driver, st: Any, seed: int, cfg: RunTaskConfig, m: Manifest, parsed: Any
) -> int:
    """The seed of a scene of type ``st`` in which the typed instruction can be carried out.

    A drawn instruction fits its scene by construction (``seed`` itself). A typed one is
    resolved against the true layout of scenes drawn from ``seed`` on (the first that fits,
    :func:`avgcli.task.truth.unfit_reason`); a driver without scenes or without a true
    layout works on the table as it is. Nothing moves here: scenes are set, not touched.

    Raises:
        UsageError: no scene of :data:`FIT_DRAWS` fits (names the most frequent reason).
    """
    if parsed is None:
        return seed
    reasons: dict[str, int] = {}
    for j in range(FIT_DRAWS):
        s = seed if j == 0 else stable_seed(seed, "fit", j)
        if not _set_scene(driver, st, s, cfg):
            return seed
        layout = driver.capture().layout
        if layout is None:
            return seed
        why = unfit_reason(parsed, truth_from_text(parsed, layout, m))
        if why is None:
            return s
        reasons[why] = reasons.get(why, 0) + 1
    worst = max(reasons, key=lambda r: reasons[r])
    raise UsageError(
        f"scene type {st.id} cannot carry out {cfg.instruction!r}: in {FIT_DRAWS} scenes drawn "
        f"for it, {worst} ({reasons[worst]} times); try another --scene or sentence"
    )


def _instruction_and_truth(
    cfg: RunTaskConfig, m: Manifest, parsed: Any, layout: Any, st: Any, seed: int
) -> tuple[str, Truth | None]:
    if cfg.instruction is not None:
        truth = truth_from_text(parsed, layout, m) if layout is not None else None
        return cfg.instruction, truth
    if layout is None:
        raise UsageError("this driver cannot draw instructions; give the instruction text")
    rng = np.random.default_rng(stable_seed(seed, "instruction"))
    instr = draw_instruction(m, layout, st.instruction_type, rng)
    if instr is None:
        raise UsageError(f"scene type {st.id} gave a scene with no valid instruction")
    return instr.text, truth_from_instruction(instr)


def _set_scene(driver: Driver, st: Any, seed: int, cfg: RunTaskConfig) -> bool:
    """A fresh scene where the driver can make one (True); a real cell works on the table as
    it is (False)."""
    try:
        driver.new_scene(st, seed)
    except DriverError as e:
        if cfg.instruction is None or cfg.scene is not None:
            raise UsageError(
                f"driver {driver.name!r} cannot set up scenes ({e}); arrange the table and "
                "give the instruction text without --scene/--episodes"
            ) from e
        return False
    return True


def _drain(driver: Driver, trace: Trace) -> None:
    """Write the motions the driver planned (drivers that keep them, e.g. ``ur``) to the trace."""
    try:
        for event in driver.drain_events():
            trace.step("motion", **{k: v for k, v in event.items() if k != "kind"})
    except Exception:  # a trace line is not worth masking the run's own outcome
        pass
