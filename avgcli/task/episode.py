"""One instruction carried out in the closed loop: capture, ground, pick, listen, place or put back.

The action space is the paper's {pick, yaw, roll, pitch, shake, place} plus put-back. The task
logic per instruction type (paper, Sec. V-C):

* existence: try the candidate bottles best first; the first one heard to hold the referred
  contents goes to the destination bowl, the others go back; when every one was heard and
  none holds it, the episode ends with ``none_found`` ("no bottle here holds hawthorn");
* classification: every candidate is heard; each one holding the contents goes to the bowl
  (none heard to hold it: ``none_found``);
* exploratory: the referred bottle is picked, heard and put back; the answer is whether it
  holds the contents.

Scene rules (a policy that keeps a belief, i.e. active listening): what the instruction
implies about the table is used as evidence. An existence instruction presupposes exactly one
holder among the candidates, and a classification instruction at least one; a bottle put back
is still on the table where it was. So when every candidate was heard and put back, the one
whose clips spoke most for the contents (the largest likelihood ratio) is picked again and
placed, without listening again (``fallback``); the paper's policy ends with ``none_found``.

The no-audio baseline hears nothing and chooses uniformly at random: one candidate for
existence, a uniformly drawn non-empty subset of the candidates for classification, a coin
flip for the exploratory answer.

A grounding whose ``absent`` is set (the sentence names a bowl or landmark the image does not
show: "I see no purple bowl") is refused after the capture, before any motion command.

A miss of the grounding is the episode's failure, never the run's: a candidate with nothing
to grasp (:class:`~avgcli.drivers.base.GraspError`: the next candidate is tried), a destination
that is no bowl (the driver sets the bottle down on free table there, or puts it back and
raises :class:`~avgcli.drivers.base.PlaceError`: the episode stops), no candidate or no
destination at all. Each is kept in ``misses`` with its kind (:data:`MISS_KINDS`).

A driver fault, a timeout or Ctrl-C makes the world safe (a held bottle is put back, the arm
goes home), is written to the trace, and ends the episode with ``error`` set.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from avgcli.drivers.base import PLACED_ON_TABLE, ActionSpec, Driver, GraspError, PlaceError, Target
from avgcli.layout import Layout
from avgcli.task.listen import (
    QUESTION_PRIOR,
    Heard,
    ListenPolicy,
    NoAudio,
    classification_prior,
    existence_prior,
)
from avgcli.task.trace import Trace

SOUND_ACTIONS = ("yaw", "roll", "pitch", "shake")

#: The kinds of grounding miss an episode counts (``EpisodeResult.misses``): no candidate
#: found, no destination found, a candidate with nothing to grasp, a destination with no bowl
#: but free table (the bottle was set down there), a destination with neither (put back).
MISS_KINDS = ("no_candidates", "no_destination", "empty_grasp", "not_a_bowl", "place_refused")


class GroundedLike(Protocol):
    cls: str
    box: tuple[float, float, float, float]
    centre: tuple[float, float]
    position: tuple[float, float, float]
    score: float


class ParsedLike(Protocol):
    type: str
    content: str | None


class GroundingLike(Protocol):
    parsed: Any
    candidates: list[Any]
    destination: Any


class GrounderLike(Protocol):
    def ground(self, rgb: np.ndarray, depth: np.ndarray, text: str) -> Any: ...


@dataclass
class Examined:
    """One bottle the robot picked up."""

    candidate: int
    true_id: str | None
    true_contents: str | None
    heard: Heard


@dataclass
class EpisodeResult:
    text: str
    type: str
    content: str | None
    policy: str
    examined: list[Examined] = field(default_factory=list)
    placed: list[str | None] = field(default_factory=list)  # true ids of bottles placed
    answer: bool | None = None
    success: bool | None = None
    error: str | None = None
    interrupted: bool = False
    refused: str | None = None  # "I see no purple bowl": nothing was moved
    missed: list[int] = field(default_factory=list)  # candidates with nothing to grasp
    misses: list[dict[str, Any]] = field(default_factory=list)  # {"kind", "candidate", "message"}
    none_found: bool = False  # every bottle found was heard and none holds the contents
    fallback: int | None = None  # every one rejected: this candidate was picked again, placed
    unknown: list[int] = field(default_factory=list)  # candidates whose sound fit no contents

    def miss(self, kind: str, candidate: int | None = None, message: str = "") -> None:
        """Count a grounding miss of ``kind`` (one of :data:`MISS_KINDS`)."""
        assert kind in MISS_KINDS, kind
        self.misses.append({"kind": kind, "candidate": candidate, "message": message})

    @property
    def sound_actions(self) -> int:
        return sum(len(e.heard.actions) for e in self.examined)

    @property
    def audio_correct(self) -> list[bool]:
        """Per examined bottle that was heard: was the recognised contents right?"""
        return [
            e.heard.decided == e.true_contents
            for e in self.examined
            if e.heard.decided is not None and e.true_contents is not None
        ]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["sound_actions"] = self.sound_actions
        return d


def match_true_bottle(layout: Layout | None, pixel: tuple[float, float]) -> Any:
    """The true bottle whose box holds ``pixel`` (nearest centre on ties), or None."""
    if layout is None:
        return None
    inside = [
        b
        for b in layout.bottles
        if b.box[0] <= pixel[0] < b.box[2] and b.box[1] <= pixel[1] < b.box[3]
    ]
    if not inside:
        return None
    return min(inside, key=lambda b: np.hypot(b.centre[0] - pixel[0], b.centre[1] - pixel[1]))


def _target(obj: Any) -> Target:
    return Target(pixel=tuple(obj.centre), position=tuple(obj.position))


def run_episode(
    driver: Driver,
    grounder: GrounderLike,
    listener: ListenPolicy,
    actions: dict[str, ActionSpec],
    text: str,
    rng: np.random.Generator,
    trace: Trace | None = None,
) -> EpisodeResult:
    """Carry out ``text`` on ``driver``; see the module docstring. Never raises DriverError (nor a
    driver library's own exception) once the first capture is grounded."""
    frame = driver.capture()
    layout = frame.layout
    grounding = grounder.ground(frame.rgb, frame.depth, text)
    parsed = grounding.parsed
    result = EpisodeResult(text, parsed.type, parsed.content, listener.name)
    if trace is not None:
        trace.step("capture", rgb=frame.rgb, depth=frame.depth)
        trace.step(
            "ground",
            parsed=parsed.to_json() if hasattr(parsed, "to_json") else str(parsed),
            candidates=[_obj_json(c) for c in grounding.candidates],
            destination=_obj_json(grounding.destination) if grounding.destination else None,
            detections=getattr(grounding, "detections", None),  # every box, for the viewer
        )
    absent = getattr(grounding, "absent", None)
    if absent:  # the sentence names what the table does not show: refuse before moving
        result.refused = absent
        if trace is not None:
            trace.step("refused", message=absent)
        return result
    try:
        _execute(driver, grounding, listener, actions, rng, trace, layout, result)
    except (Exception, KeyboardInterrupt) as e:  # any driver library's own exception too
        result.interrupted = isinstance(e, KeyboardInterrupt)
        result.error = "interrupted (Ctrl-C)" if result.interrupted else f"{type(e).__name__}: {e}"
        make_safe(driver, trace)
        if trace is not None:
            trace.step("error", message=result.error)
    return result


def _execute(
    driver: Driver,
    grounding: Any,
    listener: ListenPolicy,
    actions: dict[str, ActionSpec],
    rng: np.random.Generator,
    trace: Trace | None,
    layout: Layout | None,
    result: EpisodeResult,
) -> None:
    parsed = grounding.parsed
    cands = list(grounding.candidates)
    target_contents = parsed.content or ""
    dest = grounding.destination

    def log(kind: str, **kw: Any) -> None:
        if trace is not None:
            trace.step(kind, **kw)

    def pick(i: int) -> Examined | None:
        c = cands[i]
        try:
            driver.pick(_target(c))
        except GraspError as e:  # nothing to grasp there (a false candidate): try the next
            result.missed.append(i)
            result.miss("empty_grasp", i, str(e))
            log("missed", candidate=i, pixel=list(c.centre), message=str(e))
            return None
        true = match_true_bottle(layout, tuple(c.centre))
        log("pick", candidate=i, pixel=list(c.centre), position=list(c.position))
        return Examined(
            i, true.id if true else None, true.contents if true else None, Heard(None, None)
        )

    def perform(name: str) -> np.ndarray:
        clip = driver.perform(actions[name])
        samples = np.asarray(clip.samples, dtype=np.float32)
        samples = samples.mean(axis=1) if samples.ndim == 2 else samples
        if trace is not None:
            trace.clip(name, samples, clip.sample_rate, clip.meta)
        return samples

    def listen(ex: Examined, prior: float | None = None) -> Heard:
        heard = listener.listen(perform, target_contents, prior)
        ex.heard = heard
        log(
            "classify",
            candidate=ex.candidate,
            decided=heard.decided,
            is_target=heard.is_target,
            actions=heard.actions,
            p_target=heard.p_target,
            prior_target=heard.prior_target,
            posteriors=heard.posteriors,  # per clip, in the order of `actions`
            beliefs=heard.beliefs or None,
            gains=heard.gains or None,
        )
        if heard.unknown:  # the task puts it back below (it is not the target), and says so
            result.unknown.append(ex.candidate)
            log("unknown_sound", candidate=ex.candidate, actions=len(heard.actions))
        return heard

    def place(ex: Examined) -> bool:
        """Place ``ex`` at the destination; False when the destination proved no bowl (the
        bottle stands on free table there, or was put back): the episode stops, failed."""
        try:
            where = driver.place(_target(dest))
        except PlaceError as e:  # neither bowl nor free table: the driver put the bottle back
            result.miss("place_refused", ex.candidate, str(e))
            log("place_refused", candidate=ex.candidate, pixel=list(dest.centre), message=str(e))
            return False
        log("place", candidate=ex.candidate, pixel=list(dest.centre), where=where)
        if where == PLACED_ON_TABLE:
            msg = "no bowl at the destination: the bottle was set down on the table there"
            result.miss("not_a_bowl", ex.candidate, msg)
            return False
        result.placed.append(ex.true_id)
        return True

    def put_back(ex: Examined) -> None:
        driver.put_back()
        log("put_back", candidate=ex.candidate)

    def fall_back() -> bool:
        """The scene rule for a table where every bottle heard was put back: the most likely
        holder is picked again and placed. False when no belief was kept (the paper's
        policy), nothing was heard, or a bottle was called an unknown sound (it may be the
        holder: placing another would be a guess against the evidence)."""
        if not rules or result.unknown:  # a bottle that fits no contents may be the one
            return False
        scored = [(e.heard.likelihood_ratio(), e) for e in result.examined]
        kept = [(lr, e) for lr, e in scored if lr is not None]
        if not kept:
            return False
        lr, ex = max(kept, key=lambda x: x[0])
        try:
            driver.pick(_target(cands[ex.candidate]))
        except GraspError as e:  # it is no longer where it was heard: count it, stop
            result.miss("empty_grasp", ex.candidate, str(e))
            log("missed", candidate=ex.candidate, message=str(e))
            return True
        result.fallback = ex.candidate
        log("fallback", candidate=ex.candidate, likelihood_ratio=round(float(lr), 6))
        place(ex)
        return True

    if not cands:
        result.miss("no_candidates")
        log("no_candidates")
        return
    if dest is None and parsed.type != "exploratory":
        result.miss("no_destination")
        log("no_destination")  # nothing to place into: fail without touching the table
        return
    no_audio = isinstance(listener, NoAudio)
    rules = bool(getattr(listener, "scene_rules", False))  # only a policy that keeps a belief
    if parsed.type == "existence":
        order = [int(rng.integers(len(cands)))] if no_audio else list(range(len(cands)))
        ratios: list[float] = []  # what the bottles put back said (the active policy's prior)
        for k, i in enumerate(order):
            picked = pick(i)
            if picked is None:
                continue
            ex = picked
            result.examined.append(ex)
            if no_audio:
                place(ex)
                break
            heard = listen(ex, existence_prior(ratios, len(order) - k))
            if heard.is_target:
                place(ex)
                break
            lr = heard.likelihood_ratio()
            # no belief kept, or a sound of no known contents: nothing learnt about the rest
            ratios.append(1.0 if lr is None or heard.unknown else lr)
            put_back(ex)
        else:  # every candidate was heard (or had nothing to grasp) and none was the target
            if not fall_back():
                result.none_found = not no_audio and bool(result.examined)
    elif parsed.type == "classification":
        if no_audio:
            chosen = _random_nonempty_subset(len(cands), rng)
            for i in chosen:
                picked = pick(i)
                if picked is None:
                    continue
                result.examined.append(picked)
                if not place(picked):
                    break
        else:
            ratios = []
            for i in range(len(cands)):
                picked = pick(i)
                if picked is None:
                    continue
                ex = picked
                result.examined.append(ex)
                prior = (
                    classification_prior(ratios, len(cands) - i, n_classes(listener))
                    if rules
                    else None
                )
                heard = listen(ex, prior)
                lr = heard.likelihood_ratio()
                ratios.append(1.0 if lr is None or heard.unknown else lr)
                if heard.is_target:
                    if not place(ex):
                        break
                else:
                    put_back(ex)
            placing = {"not_a_bowl", "place_refused"} & {m["kind"] for m in result.misses}
            if not result.placed and not placing and not fall_back():
                result.none_found = bool(result.examined)
    else:  # exploratory: the referred bottle only
        picked = pick(0)
        if picked is not None:  # a miss leaves the question unanswered (a failed task)
            result.examined.append(picked)
            prior = QUESTION_PRIOR if rules else None
            result.answer = (
                bool(rng.integers(2)) if no_audio else bool(listen(picked, prior).is_target)
            )
            log("answer", answer=result.answer)
            put_back(picked)
    driver.home()


def n_classes(listener: ListenPolicy) -> int:
    """How many contents the listener's model knows."""
    return len(listener.classifier.classes) if hasattr(listener, "classifier") else 1


def _random_nonempty_subset(n: int, rng: np.random.Generator) -> list[int]:
    """Uniform over the 2^n - 1 non-empty subsets of range(n)."""
    while True:
        mask = rng.integers(0, 2, size=n).astype(bool)
        if mask.any():
            return [int(i) for i in np.flatnonzero(mask)]


def make_safe(driver: Driver, trace: Trace | None) -> None:
    """After a fault: put a held bottle back, send the arm home; never raise. The motions come
    first and the trace lines after, so a trace that cannot be written (a full disk) never
    keeps the arm from being made safe."""
    lines: list[tuple[str, dict[str, str]]] = []
    for what, fn in (("put_back", driver.put_back), ("home", driver.home)):
        if what == "put_back" and not driver.holding:
            continue
        try:
            fn()
            lines.append((f"safe_{what}", {}))
        except Exception as e:  # the arm may be unreachable; report, do not mask the fault
            lines.append((f"safe_{what}_failed", {"message": str(e)}))
    for kind, kw in lines:
        try:
            if trace is not None:
                trace.step(kind, **kw)
        except Exception:  # the trace is the casualty, not the arm
            pass




def _obj_json(obj: Any) -> dict[str, Any]:
    d = {
        "cls": getattr(obj, "cls", None),
        "box": [round(float(v), 2) for v in obj.box],
        "centre": [round(float(v), 2) for v in obj.centre],
        "position": [round(float(v), 4) for v in obj.position],
        "score": round(float(getattr(obj, "score", 0.0)), 4),
    }
    att = getattr(obj, "attention", None)
    if att is not None:  # region attention (h, w), for the viewer
        d["attention"] = np.round(np.asarray(att, dtype=np.float64), 4).tolist()
    return d
