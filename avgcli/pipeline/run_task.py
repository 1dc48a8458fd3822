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
from avgcli.fsio import claim_folder
from avgcli.manifest.io import Dataset
from avgcli.manifest.schema import Manifest
from avgcli.pipeline.models import model_dir
from avgcli.seeding import stable_seed
from avgcli.task.episode import (
    MISS_KINDS,
    EpisodeResult,
    Truth,
    judge,
    make_safe,
    run_episode,
)
from avgcli.task.listen import ActiveListen, FullListen, ListenPolicy, NoAudio
from avgcli.task.trace import Trace, TraceObserver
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
    observer: TraceObserver | None = None  # sees every trace line (e.g. avgcli.view's recorder)
    paper_model: Path | None = None  # --compare: the paper system's audio model
    phrasings: Path | None = None  # render drawn instructions with these (issue 12 §4)


@dataclass
class PolicyReport:
    policy: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    successes: list[bool | None] = field(default_factory=list)
    system: str | None = None  # --compare: paper, no-audio, ours (avgcli.pipeline.systems)
    model: str | None = None  # the audio model the system listened with

    @property
    def otsr_ci(self) -> list[float] | None:
        """95 % Wilson interval of the OTSR: each episode is a fresh scene, an independent
        trial (:func:`avgcli.stats.proportion_ci`)."""
        from avgcli.stats import proportion_ci

        return proportion_ci([bool(s) for s in self.successes if s is not None])

    @property
    def otsr(self) -> float:
        judged = [s for s in self.successes if s is not None]
        return sum(judged) / len(judged) if judged else float("nan")

    @property
    def actions_per_task(self) -> float:
        n = len(self.episodes)
        return sum(e.sound_actions for e in self.episodes) / n if n else float("nan")

    @property
    def misses(self) -> dict[str, int]:
        """Grounding misses counted by kind over the episodes (each kind of
        :data:`avgcli.task.episode.MISS_KINDS`, zeros included)."""
        out = dict.fromkeys(MISS_KINDS, 0)
        for e in self.episodes:
            for m in e.misses:
                out[m["kind"]] += 1
        return out

    def to_json(self, trace: str) -> dict[str, Any]:
        head = {} if self.system is None else {"system": self.system, "model": self.model}
        return {
            **head,
            "episodes": len(self.episodes),
            "policy": self.policy,
            "otsr": round(self.otsr, 4),
            "otsr_ci": self.otsr_ci,
            "actions_per_task": round(self.actions_per_task, 3),
            "misses": self.misses,
            "trace": trace,
        }


@dataclass
class RunTaskResult:
    reports: list[PolicyReport]
    trace: str
    error: str | None = None
    interrupted: bool = False
    notices: list[str] = field(default_factory=list)  # how the parse read the instruction
    phrasings: dict[str, Any] | None = None  # {"file", "n", "parse_accuracy"}

    def ours_minus_paper(self) -> dict[str, Any] | None:
        """``--compare``: OTSR of ``ours`` minus ``paper``, paired by episode (both judged),
        with its 95 % interval (Newcombe, paired); None without both systems."""
        from avgcli.stats import paired_difference

        by = {r.system: r for r in self.reports if r.system is not None}
        if "ours" not in by or "paper" not in by:
            return None
        pairs = [
            (float(o), float(p))
            for o, p in zip(by["ours"].successes, by["paper"].successes, strict=False)
            if o is not None and p is not None
        ]
        d, ci = paired_difference([o for o, _ in pairs], [p for _, p in pairs])
        actions = by["ours"].actions_per_task - by["paper"].actions_per_task
        return {
            "otsr": d,
            "otsr_ci": ci,
            "actions_per_task": round(actions, 3),
            "episodes": len(pairs),
        }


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
    if cfg.paper_model is not None and not cfg.compare:
        raise UsageError("--paper-model names the paper system's model; it goes with --compare")
    from avgcli.grounding.infer import Grounder
    from avgcli.grounding.parse import parse_instruction

    # Everything that can refuse the sentence happens here, before the driver connects;
    # `is not None`: an empty instruction is parsed, and refused, like a blank one.
    parsed = parse_instruction(cfg.instruction, m) if cfg.instruction is not None else None
    phrasing = _Phrasings.load(cfg, m)
    g_dir = model_dir(ds, "grounding", cfg.grounding_model, "--grounding-model")
    # `policies` names the runs: the listening policy, or with --compare the systems.
    policies, listeners, reports = _runs(cfg, ds, on_step)
    grounder = Grounder.load(g_dir, m)
    seed = cfg.seed if cfg.seed is not None else m.provenance.seed
    driver = driver_for(m.driver, cfg.driver, cfg.driver_options)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    folder = cfg.trace_dir or claim_folder(
        ds.root / "traces", f"{stamp}-{'compare' if cfg.compare else cfg.policy}"
    )
    actions = {
        a.name: ActionSpec(a.name, a.angular_velocity, a.angular_acceleration, a.duration)
        for a in m.actions
    }
    result = RunTaskResult(list(reports.values()), str(folder))
    result.notices = list(parsed.notices) if parsed else []
    for note in result.notices:  # "read 'hawthron' as 'hawthorn'", before anything runs
        if on_step is not None:
            on_step(f"note: {note}")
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
                    refused = None
                    if phrasing is not None:
                        text, refused = phrasing.rephrase(
                            m, layout, st, ep_seed, policy == policies[0]
                        )
                    trace.begin_episode(
                        index, policy=policy, text=text, scene_type=st.id, seed=ep_seed
                    )
                    index += 1
                    rng = np.random.default_rng(stable_seed(ep_seed, "policy-rng", policy))
                    if refused is not None:  # the parse refused it: nothing moves
                        ep = EpisodeResult(text, st.instruction_type, None, policy, refused=refused)
                        trace.step("refused", message=refused)
                    else:
                        ep = run_episode(
                            driver, grounder, listeners[policy], actions, text, rng, trace
                        )
                        _drain(driver, trace)
                    if ep.refused is not None and cfg.instruction is not None:
                        raise UsageError(f"{ep.refused}; nothing was moved")
                    after = driver.capture().layout if ep.error is None else None
                    success: bool | None
                    if ep.error is not None or ep.refused is not None:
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
                        misses=[m["kind"] for m in ep.misses],
                    )
                    if on_step is not None:
                        mark = {True: "ok", False: "FAIL", None: "?"}[success]
                        why = f", refused: {ep.refused}" if ep.refused else ""
                        if ep.misses:
                            why += ", grounding miss: " + ", ".join(m["kind"] for m in ep.misses)
                        on_step(
                            f"[{policy}] #{k + 1}: {text}  -> {mark} "
                            f"({ep.sound_actions} sound actions{why})"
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
            if phrasing is not None:
                result.phrasings = phrasing.summary()
            trace.step(
                "end", error=result.error, summary=[r.to_json(str(folder)) for r in result.reports]
            )
    return result


def _runs(
    cfg: RunTaskConfig, ds: Dataset, on_step: StepFn | None
) -> tuple[list[str], dict[str, ListenPolicy], dict[str, PolicyReport]]:
    """The runs of one episode: one policy, or with ``--compare`` the systems paper,
    no-audio and ours (:mod:`avgcli.pipeline.systems`), each with its listener."""
    if cfg.compare:
        from avgcli.pipeline.systems import build_listener, pick_systems

        systems = pick_systems(ds, cfg.paper_model, cfg.audio_model, "--audio-model", True)
        for s in systems:
            if on_step is not None:
                on_step(s.describe())
        names = [s.name for s in systems]
        listeners = {s.name: build_listener(s, ds, cfg.threshold) for s in systems}
        reports = {s.name: PolicyReport(s.policy, system=s.name, model=s.model) for s in systems}
        return names, listeners, reports
    a_dir = (
        model_dir(ds, "audio", cfg.audio_model, "--audio-model")
        if cfg.policy != "no-audio"
        else None
    )
    listener = make_listener(cfg.policy, ds, a_dir, cfg.threshold)
    return [cfg.policy], {cfg.policy: listener}, {cfg.policy: PolicyReport(cfg.policy)}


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


@dataclass
class _Phrasings:
    """``--phrasings FILE``: each drawn instruction re-worded with a phrasing from FILE."""

    file: Path
    items: list[Any]
    parsed_right: list[bool] = field(default_factory=list)

    @classmethod
    def load(cls, cfg: RunTaskConfig, m: Manifest) -> _Phrasings | None:
        from avgcli.grounding.phrasings import load_phrasings

        if cfg.phrasings is None:
            return None
        if cfg.instruction is not None:
            raise UsageError(
                "--phrasings re-words the drawn instructions of --episodes K; it does not go "
                "with an instruction text"
            )
        items = load_phrasings(cfg.phrasings)
        if cfg.scene is not None and cfg.scene in {st.id for st in m.scene_types}:
            itype = m.scene_type(cfg.scene).instruction_type
            if not any(p.type == itype for p in items):
                raise UsageError(
                    f"--phrasings {cfg.phrasings}: no {itype} phrasing for --scene {cfg.scene}"
                )
        return cls(cfg.phrasings, items)

    def rephrase(
        self, m: Manifest, layout: Any, st: Any, seed: int, count: bool
    ) -> tuple[str, str | None]:
        """``(text, refusal)`` of the episode's drawn instruction in a phrasing from the file;
        ``count``: score its parse (once per episode, not per policy)."""
        from avgcli.grounding.parse import InstructionRefused, parse_instruction
        from avgcli.grounding.phrasings import choose, parse_matches, render

        rng = np.random.default_rng(stable_seed(seed, "instruction"))
        instr = _draw_instruction(m, layout, st.instruction_type, rng)
        ph = choose(self.items, st.instruction_type, seed)
        if instr is None or ph is None:
            raise UsageError(
                f"{self.file}: no {st.instruction_type} phrasing for scene type {st.id}; "
                "add one or pick another --scene"
            )
        text = render(ph, instr, m)
        try:
            parsed, refusal = parse_instruction(text, m), None
        except InstructionRefused as e:
            parsed, refusal = None, str(e)
        if count:
            self.parsed_right.append(parse_matches(parsed, instr))
        return text, refusal

    def summary(self) -> dict[str, Any]:
        n = len(self.parsed_right)
        acc = round(sum(self.parsed_right) / n, 4) if n else None
        return {"file": str(self.file), "n": n, "parse_accuracy": acc}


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
