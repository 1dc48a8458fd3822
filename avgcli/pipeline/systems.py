"""The systems compared side by side (``--compare`` of ``eval-offline`` and ``run-task``).

A *system* is an audio model plus the policy that listens with it:

* ``paper`` — the paper's system: the paper recipe's model (MFCC + Bi-GRU), all four actions,
  majority vote (whatever the manifest's ``audio.decision`` says);
* ``no-audio`` — the paper's baseline: no sound, a uniform random choice (online only);
* ``ours`` — the best recipe's model, active listening (expected-information-gain action
  choice with an early stop; its belief update is posterior fusion), and a relational
  reference and the bowl word checked on the detected boxes (:mod:`avgcli.grounding.relations`);
  the paper's system and the baseline take the network's own choice.

Which model each system uses: the flag (``--paper-model``; ``--model`` in eval-offline,
``--audio-model`` in run-task) where given, else the data set's model trained with that
recipe: the active audio model when it is one, else the newest, never one trained with
``--hold-out`` (``manifest.models``; `make demo` trains ``audio-paper`` and ``audio-best``).
The output names the model each system used and how it was chosen.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avgcli.errors import UsageError
from avgcli.manifest.io import Dataset
from avgcli.pipeline.models import latest_of_recipe, recipe_of, resolve
from avgcli.task.listen import ActiveListen, FullListen, ListenPolicy, NoAudio

#: System name -> (recipe of its default model, listening policy, decision rule).
SYSTEMS: dict[str, tuple[str | None, str, str | None]] = {
    "paper": ("paper", "audio-visual", "vote"),
    "no-audio": (None, "no-audio", None),
    "ours": ("best", "active", "fusion"),
}


#: Whether a system's grounding checks a relational reference and the bowl word on the boxes.
RELATIONS: dict[str, bool] = {"paper": False, "no-audio": False, "ours": True}


def with_relations(grounder: Any, relations: bool) -> Any:
    """``grounder`` with its relation check on or off (:meth:`Grounder.variant`); a grounder
    without one (a layout oracle in tests and benchmarks) is used as it is."""
    variant = getattr(grounder, "variant", None)
    return grounder if variant is None else variant(relations)


@dataclass(frozen=True)
class System:
    name: str  # paper, no-audio, ours
    policy: str  # the listening policy: audio-visual, no-audio, active
    method: str | None  # the decision rule over clips: vote, fusion (None: no audio)
    model: str | None  # model key or folder name (None: no audio)
    model_dir: Path | None
    chosen_by: str  # how the model was found: the flag, or "newest 'paper' model"

    @property
    def relations(self) -> bool:
        """Whether its grounding checks relations by geometry (:data:`RELATIONS`)."""
        return RELATIONS.get(self.name, True)

    @property
    def grounding(self) -> str:
        if self.relations:
            return "network + relation, bowl and height checks"
        return "network (the paper's)"

    def to_json(self) -> dict[str, Any]:
        return {
            "system": self.name,
            "policy": self.policy,
            "method": self.method,
            "model": self.model,
            "model_dir": None if self.model_dir is None else str(self.model_dir),
            "recipe": None if self.model_dir is None else recipe_of(self.model_dir),
            "chosen_by": self.chosen_by,
            "grounding": self.grounding,
        }

    def describe(self) -> str:
        """One line: ``paper: model audio-paper (recipe paper; newest 'paper' model), ...``."""
        if self.model_dir is None:
            return f"{self.name}: no audio ({self.policy}); grounding: {self.grounding}"
        recipe = recipe_of(self.model_dir) or "?"
        return (
            f"{self.name}: model {self.model} (recipe {recipe}; {self.chosen_by}), "
            f"{self.policy} listening, {self.method}; grounding: {self.grounding}"
        )


def _system(ds: Dataset, name: str, ref: str | Path | None, flag: str) -> System:
    recipe, policy, method = SYSTEMS[name]
    if recipe is None:
        return System(name, policy, method, None, None, "no model")
    if ref is not None:
        key, folder = resolve(ds, "audio", ref, flag)
        return System(name, policy, method, key, folder, f"from {flag}")
    found = latest_of_recipe(ds, recipe)
    if found is None:
        raise UsageError(
            f"--compare needs a {recipe!r}-recipe audio model for the {name!r} system; train it "
            f"with `avg train-audio --dataset {ds.root} --recipe {recipe}` or pass {flag}"
        )
    how = "active" if found[0] == ds.manifest.active_models.get("audio") else "newest"
    return System(name, policy, method, found[0], found[1], f"{how} {recipe!r} model")


def pick_systems(
    ds: Dataset,
    paper_model: str | Path | None,
    our_model: str | Path | None,
    our_flag: str,
    no_audio: bool,
) -> list[System]:
    """``paper`` (, ``no-audio``), ``ours`` for data set ``ds``; ``our_flag`` names the flag of
    ``our_model`` in messages (``--model`` or ``--audio-model``).

    Raises:
        UsageError: a flag names no model, or the data set lacks a recipe's model and no flag
            was given (says how to train it).
    """
    names = ["paper", "no-audio", "ours"] if no_audio else ["paper", "ours"]
    refs = {"paper": (paper_model, "--paper-model"), "ours": (our_model, our_flag)}
    return [_system(ds, n, *refs.get(n, (None, ""))) for n in names]


@dataclass(frozen=True)
class ListenSettings:
    """How active listening stops: ``confidence`` (P(target) or P(not target)), the budget of
    ``max_actions`` per bottle, ``calibrate`` (temperature-scaled posteriors), and whether the
    task logic uses the ``scene_rules``; ``None`` takes the manifest's ``audio.active_*``."""

    confidence: float | None = None
    max_actions: int | None = None
    calibrate: bool | None = None
    scene_rules: bool | None = None
    unknown: bool | None = None  # put back a bottle whose sound fits no known contents

    def check(self) -> None:
        """Refuse settings no policy can use (a one-line :class:`UsageError`)."""
        if self.confidence is not None and not 0.5 < self.confidence < 1.0:
            raise UsageError(f"--confidence {self.confidence} is not in (0.5, 1); try 0.99")
        if self.max_actions is not None and not 1 <= self.max_actions <= 32:
            raise UsageError(f"--max-actions {self.max_actions} is not in 1..32; try 8")


def active_listener(
    clf: Any, ds: Dataset, model_dir: Path, settings: ListenSettings | None = None
) -> ActiveListen:
    """Active listening with ``clf`` (loaded from ``model_dir``), its confusion matrices and
    calibration temperature from the data set's validation split (cached in the folder)."""
    from avgcli.task.confusions import load_validation

    m, st = ds.manifest, settings or ListenSettings()
    st.check()
    view = load_validation(model_dir, ds)
    calibrate = m.audio.active_calibrate if st.calibrate is None else st.calibrate
    return ActiveListen(
        clf,
        m.action_names,
        m.audio.sample_rate,
        view.confusions,
        threshold=m.audio.active_threshold if st.confidence is None else st.confidence,
        temperature=view.temperature() if calibrate else 1.0,
        max_actions=m.audio.active_max_actions if st.max_actions is None else st.max_actions,
        scene_rules=m.audio.active_scene_rules if st.scene_rules is None else st.scene_rules,
        unknown=_unknown_check(clf, m.audio.sample_rate)
        if (m.audio.unknown_check if st.unknown is None else st.unknown)
        else None,
    )


def _unknown_check(clf: Any, sample_rate: int) -> Any:
    """The model's unknown-sound test for the listening (None: a model without a rule)."""
    if getattr(clf, "unknown_rule", None) is None:
        return None
    return lambda clips, actions: clf.sounds_unknown(clips, actions, sample_rate)


def build_listener(
    system: System, ds: Dataset, settings: ListenSettings | None = None
) -> ListenPolicy:
    """The listening policy of ``system`` with its model loaded; ``ds`` gives the sample rate,
    the actions and (active listening) the validation split for the confusion matrices and
    the calibration; ``settings`` are ignored by the paper's and the no-audio policy."""
    if system.policy == "no-audio" or system.model_dir is None:
        return NoAudio()
    from avgcli.audio.classifier import AudioClassifier

    m = ds.manifest
    clf = AudioClassifier.load(system.model_dir)
    if system.policy == "audio-visual":
        return FullListen(clf, m.action_names, m.audio.sample_rate, system.method or "vote")
    return active_listener(clf, ds, system.model_dir, settings)


def make_listener(
    policy: str,
    ds: Dataset,
    audio_dir: Path | None,
    settings: ListenSettings | None = None,
) -> ListenPolicy:
    """Build a listening policy with the data set's audio model."""
    m = ds.manifest
    if policy == "no-audio":
        return NoAudio()
    from avgcli.audio.classifier import AudioClassifier

    assert audio_dir is not None
    clf = AudioClassifier.load(audio_dir)
    if policy == "audio-visual":
        return FullListen(clf, m.action_names, m.audio.sample_rate, m.audio.decision)
    return active_listener(clf, ds, audio_dir, settings)


def pick_system(ds: Dataset, name: str, ref: str | Path | None, flag: str) -> System:
    """One system for ``run-task --system NAME``; ``ours`` without a best-recipe model (and
    no ``flag``) listens actively with the data set's active audio model instead, and says so
    in :attr:`System.chosen_by`."""
    if name == "ours" and ref is None and latest_of_recipe(ds, "best") is None:
        from avgcli.pipeline.models import model_dir

        folder = model_dir(ds, "audio", None, flag)
        _, policy, method = SYSTEMS["ours"]
        return System("ours", policy, method, folder.name, folder, "active model, no 'best' one")
    return _system(ds, name, ref, flag)
