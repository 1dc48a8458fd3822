"""Instructions as people type them and the contents' phrase forms.

The parse (quantifiers, pronouns, misspellings, refusals), the phrasings-file parser, the
held-out phrasings' parse accuracy, refusals with zero motion commands on the sim driver, and
the ``--phrasings`` JSON of ``eval-offline`` and ``run-task`` on a toy data set.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from avgcli.errors import UsageError
from avgcli.grounding.absent import absent_message
from avgcli.grounding.infer import Grounding
from avgcli.grounding.instructions import generate_for_scene, templates_for
from avgcli.grounding.parse import InstructionRefused, parse_instruction
from avgcli.grounding.phrasings import (
    Phrasing,
    expected_parse,
    load_phrasings,
    parse_matches,
    parse_phrasings,
    render,
)
from avgcli.grounding.realise import fill
from avgcli.grounding.scores import SceneScores
from avgcli.grounding.vocab import Vocab, tokenize
from avgcli.manifest.io import Dataset
from avgcli.manifest.paper import paper_manifest
from avgcli.pipeline.run_task import RunTaskConfig, run_task

REPO = Path(__file__).resolve().parents[1]
HELDOUT = REPO / "datasets" / "phrasings" / "heldout.tsv"
M = paper_manifest()
runner = CliRunner()


def parse(text: str) -> tuple[Any, ...]:
    p = parse_instruction(text, M)
    return (p.type, p.content, p.destination, p.relation, p.landmark)


# --- the parse ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("Could you please put one of these bottles with pills in the red bowl?",
         ("existence", "pill", "red", None, None)),
        ("Grab whichever bottle has hawthorns and drop it in the left-hand bowl",
         ("existence", "hawthorn", "left", None, None)),
        ("Which of the bottles holds the wax pills? Move it to the rightmost bowl.",
         ("existence", "wax_pill", "right", None, None)),
        ("Put any bottle with oysters in the bowl in the middle",
         ("existence", "oyster", "middle", None, None)),
        ("Check all the bottles and put the one with pills in the red bowl",
         ("existence", "pill", "red", None, None)),
        ("Put the bottle with the red dates in the green one",
         ("existence", "red_dates", "green", None, None)),
        ("Put every bottle of red dates into the bowl on the left, thanks",
         ("classification", "red_dates", "left", None, None)),
        ("My tablets: find them and put them in your green bowl",
         ("classification", "tablet", "green", None, None)),
        ("Gather the oysters into the yellow bowl",
         ("classification", "oyster", "yellow", None, None)),
        ("Into the blue bowl, put all the empty bottles.",
         ("classification", "empty", "blue", None, None)),
        ("Is the bottle behind the cup empty?", ("exploratory", "empty", None, "behind", "cup")),
        ("Does the bottle to the left of the book have any pills in it?",
         ("exploratory", "pill", None, "left of", "book")),
        ("Check the robot's bottle on top of the apple for alcohol",
         ("exploratory", "alcohol", None, "on", "apple")),
        ("Put the bottle with nothing in it into the middle bowl",
         ("existence", "empty", "middle", None, None)),
    ],
)  # fmt: skip
def test_parse_as_people_type(text: str, want: tuple[Any, ...]) -> None:
    assert parse(text) == want


def test_misspelling_one_edit_away_is_accepted_with_a_notice() -> None:
    p = parse_instruction("find the botle with the hawthron and put it in the purpel bowl", M)
    assert (p.type, p.content, p.destination) == ("existence", "hawthorn", "purple")
    assert "read 'hawthron' as 'hawthorn'" in p.notices
    assert "read 'purpel' as 'purple'" in p.notices
    # ordinary English words one edit from a known word are never "corrected"
    q = parse_instruction("Will you put the pill in the bowl at the centre, please?", M)
    assert q.notices == [] and q.destination == "middle"


@pytest.mark.parametrize(
    ("text", "missing", "word"),
    [
        ("Find the bottle with the sugar, put it in the left bowl", "contents", "'sugar'"),
        ("Find the bottle with the hawthorn", "destination", "no destination bowl"),
        ("Put the bottle with the pills in the magenta bowl", "destination", "'magenta'"),
        ("Check the bottle on the plate for pills", "landmark", "'plate'"),
        ("Put the bottle with pills next to the banana", "relation", "banana"),
    ],
)
def test_refusals_are_one_line_naming_what_is_missing(text: str, missing: str, word: str) -> None:
    with pytest.raises(InstructionRefused) as e:
        parse_instruction(text, M)
    assert e.value.missing == missing and word in str(e.value) and "\n" not in str(e.value)
    assert isinstance(e.value, UsageError)


# --- phrase forms ---------------------------------------------------------------------------
def test_no_generated_sentence_says_the_nothing_and_every_one_parses() -> None:
    empty = M.content("empty")
    forms = {"obj": (empty, False), "objs": (empty, True), "obj2": (empty, False)}
    values = {"dest": "left", "obj1": "banana", "rel": "on", "obj": "", "objs": "", "obj2": ""}
    for t in M.instructions.templates:
        text = fill(t.text, values, forms)
        assert "the nothing" not in text.lower() and "of nothing" not in text.lower(), text
        p = parse_instruction(text, M)
        assert (p.type, p.content) == (t.type, "empty"), text
    assert fill("Find the bottle with the {obj}.", {}, {"obj": (empty, False)}) == (
        "Find the bottle with nothing in it."
    )
    assert (
        fill("Sort every {obj} bottle.", {}, {"obj": (empty, False)}) == "Sort every empty bottle."
    )
    assert (
        fill("Find all the {objs}.", {}, {"objs": (empty, True)}) == "Find all the empty bottles."
    )
    # every other content reads exactly as the plain template did
    h = M.content("red_dates")
    assert fill("Find the bottle with the {obj}.", {}, {"obj": (h, False)}) == (
        "Find the bottle with the red dates."
    )


def test_training_vocabulary_covers_every_content_form() -> None:
    """Instructions drawn for the training split name each content in each of its forms, so
    a vocabulary built from them (as train-grounding builds it) knows every form's words."""
    from .test_grounding_language import _scene

    lay = _scene()
    texts = []
    for c in M.content_names:
        for b in lay.bottles:
            b.contents = c
        for itype in ("existence", "classification", "exploratory"):
            tpls = templates_for(M, itype, "train")  # type: ignore[arg-type]
            rng = np.random.default_rng(0)
            texts += [x.text for x in generate_for_scene("s", lay, M, itype, 40, tpls, rng)]
    vocab = Vocab.build(texts)
    for c in M.contents:
        f = c.forms
        for form in (c.display, f.adjective, f.with_phrase, f.noun, f.noun_plural):
            if form:
                assert all(w in vocab.index for w in tokenize(form)), (c.name, form)


# --- phrasings files ------------------------------------------------------------------------
def test_phrasings_file_good_lines_and_comments() -> None:
    text = (
        "# a comment\n\n"
        "existence\tPlease put the bottle with {obj} in the {bowl} bowl.\n"
        "classification\tAll the {objs} go in the {bowl} bowl.\n"
        "  # indented comment\n"
        "exploratory\tDoes the bottle {rel} the {landmark} hold {obj}?\n"
    )
    ph = parse_phrasings(text, "f.tsv")
    assert [(p.type, p.line) for p in ph] == [
        ("existence", 3), ("classification", 4), ("exploratory", 6),
    ]  # fmt: skip
    row = {"type": "exploratory", "content": "red_dates",
           "slots": {"dest": None, "obj1": "book", "rel": "left of"}}  # fmt: skip
    assert render(ph[2], row, M) == "Does the bottle left of the book hold red dates?"
    assert parse_matches(parse_instruction(render(ph[2], row, M), M), row)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("# c\nexistence\tPut the {obj} in the {colour} bowl.\n", "f.tsv:2: unknown slot {colour}"),
        ("existence\tok {obj} {bowl} bowl\nquestion\tIs it {obj}?\n", "f.tsv:2: unknown type"),
        ("existence Put the {obj} in the {bowl} bowl.\n", "f.tsv:1: expected TYPE<TAB>TEMPLATE"),
        ("existence\tPut the {obj} in the bowl.\n", "f.tsv:1: a existence phrasing needs"),
        ("exploratory\tDoes the bottle {rel} hold {obj}?\n", "needs the slot {landmark}"),
        ("existence\tPut the {obj!r} in the {bowl} bowl.\n", "f.tsv:1: unknown slot"),
        ("existence\tPut the {obj in the {bowl} bowl.\n", "f.tsv:1: bad braces"),
        ("# only comments\n", "no phrasings"),
    ],
)
def test_phrasings_file_refused_in_one_line_with_the_line_number(text: str, fragment: str) -> None:
    with pytest.raises(UsageError) as e:
        parse_phrasings(text, "f.tsv")
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_heldout_set_size_and_parse_accuracy() -> None:
    """At least 60 held-out phrasings across the three types, none a manifest template, and
    the parse reads >= 95 % of them right for every content, bowl word and relation."""
    ph = load_phrasings(HELDOUT)
    by_type = {t: sum(p.type == t for p in ph) for t in ("existence", "classification",
                                                        "exploratory")}  # fmt: skip
    assert len(ph) >= 60 and min(by_type.values()) >= 15
    templates = {" ".join(tokenize(t.text)) for t in M.instructions.templates}
    assert not templates & {" ".join(tokenize(p.template)) for p in ph}
    rows = _protocol_rows(ph)
    right = []
    for p, row in rows:
        try:
            parsed = parse_instruction(render(p, row, M), M)
        except InstructionRefused:
            parsed = None
        right.append(parse_matches(parsed, row))
    assert len(rows) > 2000
    assert sum(right) / len(right) >= 0.95


def _protocol_rows(ph: list[Phrasing]) -> list[tuple[Phrasing, dict[str, Any]]]:
    rels = [("on", "banana"), ("left of", "book"), ("right of", "cup"), ("behind", "box"),
            ("in front of", "apple")]  # fmt: skip
    out = []
    for k, p in enumerate(ph):
        for i, c in enumerate(M.content_names):
            rel, lm = rels[(k + i) % len(rels)]
            for bowl in ("left", "middle", "purple", "red"):
                slots = {"dest": bowl, "obj1": lm, "rel": rel}
                out.append((p, {"type": p.type, "content": c, "slots": slots}))
    return out


def test_expected_parse_of_a_row() -> None:
    row = {"type": "existence", "content": "pill", "slots": {"dest": "red", "obj1": None,
                                                              "rel": None}}  # fmt: skip
    assert expected_parse(row) == {
        "type": "existence", "content": "pill", "destination": "red", "relation": None,
        "landmark": None,
    }  # fmt: skip
    assert not parse_matches(None, row)


def test_absent_landmark_is_judged_on_faint_detections() -> None:
    """A landmark counts as seen when the head has any detection of its class at FAINT or
    above (a box under a bottle is often detected faintly); none at all: "I see no box"."""
    classes = ["bottle", "bowl", "banana", "box"]
    p = parse_instruction("Does the bottle on the box hold pills?", M)
    box = torch.tensor([[10.0, 10.0, 30.0, 30.0]])

    def scores(faint_classes: list[int]) -> SceneScores:
        n = len(faint_classes)
        return SceneScores(
            boxes=box, det_scores=torch.ones(1), classes=torch.tensor([0]), probs=[],
            faint=(box.repeat(n, 1), torch.full((n,), 0.02), torch.tensor(faint_classes)),
        )  # fmt: skip

    rgb = np.zeros((64, 64, 3), np.uint8)
    assert absent_message(rgb, scores([0, 3]), classes, p, ["red"]) is None
    assert absent_message(rgb, scores([0, 2]), classes, p, ["red"]) == "I see no box"


# --- refusals before anything moves ---------------------------------------------------------
class _Oracle:
    """A grounder that sees the sim's true layout (detections = true boxes, score 1) and
    runs the real ``absent_message`` on the real rendered image."""

    def __init__(self, drivers: list[Any]) -> None:
        self.drivers = drivers  # the one run-task makes after loading the grounder

    def ground(self, rgb: np.ndarray, depth: np.ndarray, text: str) -> Grounding:
        from .test_task import OracleGrounder

        layout = self.drivers[-1]._layout
        parsed = parse_instruction(text, M)
        classes = ["bottle", "bowl"]
        objs = [o for o in layout.objects if o.cls in classes]
        scores = SceneScores(
            boxes=torch.tensor([o.box for o in objs], dtype=torch.float32),
            det_scores=torch.ones(len(objs)),
            classes=torch.tensor([classes.index(o.cls) for o in objs]),
            probs=[],
        )
        g = OracleGrounder(layout).ground(rgb, depth, text)
        colours = sorted({c for st in M.scene_types for c in st.layout.bowl_colours})
        absent = absent_message(rgb, scores, classes, parsed, colours)
        return Grounding(parsed, g.candidates, g.destination, absent=absent)


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> dict[str, Any]:
    """Every sim driver made by run-task, with an oracle grounder bound to it."""
    from avgcli.drivers.sim import SimDriver
    from avgcli.grounding import infer
    from avgcli.pipeline import run_task as rt

    made: dict[str, Any] = {"drivers": []}
    real = rt.driver_for

    def spy(*a: Any, **kw: Any) -> Any:
        d = real(*a, **kw)
        made["drivers"].append(d)
        return d

    monkeypatch.setattr(rt, "driver_for", spy)
    monkeypatch.setattr(
        infer.Grounder, "load", classmethod(lambda cls, d, m: _Oracle(made["drivers"]))
    )
    assert SimDriver.name == "sim"
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "config.json").write_text("{}")  # the oracle stands in for the model
    made["model"] = tmp_path / "g"
    return made


def _cfg(ds: Dataset, text: str, model: Path, seed: int) -> RunTaskConfig:
    return RunTaskConfig(
        instruction=text, dataset=ds.root, scene=1, policy="no-audio", seed=seed,
        grounding_model=model, trace_dir=ds.root / "trace",
    )  # fmt: skip


@pytest.mark.parametrize(
    "text",
    ["Find the bottle with the sugar, put it in the left bowl",
     "Find the bottle with the hawthorn"],
)  # fmt: skip
def test_run_task_refuses_before_the_driver_connects(
    paper_ds: Dataset, counted: dict[str, Any], text: str
) -> None:
    with pytest.raises(InstructionRefused) as e:
        run_task(_cfg(paper_ds, text, counted["model"], 0))
    assert "\n" not in str(e.value)
    assert counted["drivers"] == []  # no driver was even made, so none connected or moved


def _seed_without(ds: Dataset, colour: str) -> tuple[int, list[str]]:
    """A run-task seed whose first scene-1 episode has no bowl of ``colour``."""
    from avgcli.drivers.sim import SimDriver
    from avgcli.seeding import stable_seed

    m = ds.manifest
    for seed in range(50):
        d = SimDriver()
        d.connect()
        d.configure(sample_rate=16000, camera=m.camera, contents=m.content_names)
        d.new_scene(m.scene_type(1), stable_seed(seed, "episode", 0))
        have = [b.colour for b in d._layout.bowls]
        if colour not in have:
            return seed, have
    raise AssertionError("no such scene")


def test_unseen_bowl_answered_in_one_line_with_zero_motion(
    paper_ds: Dataset, counted: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The table as it is (as on a real cell: the sim would otherwise draw a scene that has
    the purple bowl), and the sentence names a bowl the picture does not show."""
    seed, have = _seed_without(paper_ds, "purple")
    text = "Find the bottle with the hawthorn, put it in the purple bowl"
    with monkeypatch.context() as mp:
        mp.setattr("avgcli.pipeline.run_task._fit_scene", lambda driver, st, s, *a: s)
        with pytest.raises(UsageError) as e:
            run_task(_cfg(paper_ds, text, counted["model"], seed))
    assert str(e.value).startswith("I see no purple bowl") and "\n" not in str(e.value)
    (driver,) = counted["drivers"]
    assert driver._commands == 0 and not driver.connected  # captured, never moved; closed
    steps = [json.loads(s)["step"] for s in (paper_ds.root / "trace" / "trace.jsonl").open()]
    assert "refused" in steps and "pick" not in steps and steps[-1] == "end"
    # the same sentence naming a bowl that is there runs and moves the arm
    ok = text.replace("purple", have[0])
    run_task(_cfg(paper_ds, ok, counted["model"], seed))
    assert counted["drivers"][-1]._commands > 0


def test_run_task_prints_the_spelling_notice_and_runs(
    paper_ds: Dataset, counted: dict[str, Any]
) -> None:
    seed, have = _seed_without(paper_ds, "purple")
    lines: list[str] = []
    text = f"Pleese find the botle with the hawthron, put it in the {have[0]} bowl"
    result = run_task(_cfg(paper_ds, text, counted["model"], seed), on_step=lines.append)
    assert lines[:2] == ["note: read 'botle' as 'bottle'", "note: read 'hawthron' as 'hawthorn'"]
    assert result.notices == [ln[len("note: ") :] for ln in lines if ln.startswith("note: ")]
    assert len(result.reports[0].episodes) == 1 and counted["drivers"][-1]._commands > 0


# --- --phrasings on a toy data set ----------------------------------------------------------
@pytest.fixture(scope="module")
def toy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from avgcli.grounding.synthetic import write_toy_scenes
    from avgcli.grounding.tables import build_scene_tables
    from avgcli.manifest.schema import SplitCounts
    from avgcli.pipeline.train_grounding import TrainGroundingConfig, run_train_grounding

    folder = tmp_path_factory.mktemp("phr")
    ds = Dataset(folder, paper_manifest(seed=3))
    for k in ds.manifest.instructions.counts:
        ds.manifest.instructions.counts[k] = SplitCounts(train=12, val=3, test=6)
    write_toy_scenes(ds, {"train": 2, "val": 1, "test": 1})
    build_scene_tables(ds)
    ds.save()
    run_train_grounding(TrainGroundingConfig(dataset=folder, epochs=1, images_per_step=8))
    return folder


def _avg(*args: str) -> dict[str, Any]:
    from avgcli.cli.main import app

    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout[result.stdout.index("{") :])


def test_eval_offline_phrasings_json(toy: Path) -> None:
    out = _avg("eval-offline", "-d", str(toy), "--grounding-only", "--phrasings", str(HELDOUT))
    p = out["phrasings"]
    assert set(p) == {"file", "n", "parse_accuracy"} and p["file"] == str(HELDOUT)
    assert p["n"] > 0 and 0.95 <= p["parse_accuracy"] <= 1.0
    g = out["grounding"]
    assert sum(g["n"].values()) == p["n"] and set(g["tra"]) <= {"1", "2", "3", "4", "5", "6"}


def test_phrasings_and_templates_share_one_report(toy: Path, tmp_path: Path) -> None:
    """make demo writes the re-worded grounding into the report that holds the templated one."""
    rep = tmp_path / "rep"
    plain = _avg("eval-offline", "-d", str(toy), "--grounding-only", "--report", str(rep))
    _avg("eval-offline", "-d", str(toy), "--grounding-only", "--phrasings", str(HELDOUT),
         "--report", str(rep))
    md = (rep / "report.md").read_text()
    assert "## Grounding\n" in md
    assert f"## Grounding, instructions re-worded by {HELDOUT.name}" in md
    assert f"## Phrasings: {HELDOUT.name}" in md
    # each section shows its own example pictures: the second does not overwrite the first's
    pictures = [ln[ln.index("(") + 1 : -1] for ln in md.splitlines() if ln.startswith("![")]
    assert len(pictures) == len(set(pictures)) > 0
    assert all((rep / name).is_file() for name in pictures)
    saved = json.loads((rep / "report.json").read_text())
    assert saved["grounding"]["tra"] == plain["grounding"]["tra"]  # not overwritten
    assert saved["phrasings"]["grounding"]["n"]


def test_run_task_phrasings_json_and_bad_file(toy: Path, tmp_path: Path) -> None:
    from avgcli.cli.main import app

    args = ["run-task", "-d", str(toy), "--scene", "1", "--episodes", "2", "--policy",
            "no-audio", "--trace", str(tmp_path / "t")]  # fmt: skip
    out = _avg(*args, "--phrasings", str(HELDOUT))
    assert out["phrasings"]["n"] == 2 and out["phrasings"]["file"] == str(HELDOUT)
    assert out["episodes"] == 2 and out["phrasings"]["parse_accuracy"] == 1.0
    bad = tmp_path / "bad.tsv"
    bad.write_text("# mine\nexistence\tPut the {thing} in the {bowl} bowl.\n")
    args[-1] = str(tmp_path / "t2")
    res = runner.invoke(app, [*args, "--phrasings", str(bad)])
    assert res.exit_code == 2 and f"{bad}:2: unknown slot {{thing}}" in res.output
    assert not (tmp_path / "t2").exists()  # refused before anything ran


def test_table3_on_reworded_instructions(toy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Table III's rows come from the re-worded sentences (no audio model: the no-audio
    listener stands in), and a sentence the parse refuses is a miss, not a crash."""
    from avgcli.grounding.phrasings import Rephraser
    from avgcli.pipeline import eval_system, systems
    from avgcli.pipeline.models import model_dir
    from avgcli.task.listen import NoAudio

    real = model_dir
    monkeypatch.setattr(
        eval_system,
        "model_dir",
        lambda ds, kind, ref=None, flag="": real(ds, "grounding") if kind == "grounding" else toy,
    )
    monkeypatch.setattr(systems, "make_listener", lambda *a, **k: NoAudio())
    ds = Dataset.open(toy)
    good = Rephraser.load(HELDOUT, ds.manifest)
    rows = eval_system.run_table3(eval_system.Table3Config(dataset=toy, rewrite=good))
    assert sum(r["n"] for r in rows) == good.summary()["n"] > 0
    # a file whose existence phrasing names a bowl no test scene has: refused, counted, n kept
    odd = parse_phrasings("existence\tPut the bottle with {obj} in the bowl by the {bowl}.\n")
    bad = Rephraser(Path("odd.tsv"), odd, ds.manifest)
    rows = eval_system.run_table3(eval_system.Table3Config(dataset=toy, rewrite=bad))
    assert {r["type"] for r in rows} == {"existence"} and bad.summary()["n"] > 0
    assert all(0.0 <= r["otsr"] <= 1.0 for r in rows)


def test_eval_offline_phrasings_refuses_audio_only(toy: Path) -> None:
    from avgcli.cli.main import app

    res = runner.invoke(
        app, ["eval-offline", "-d", str(toy), "--audio-only", "--phrasings", str(HELDOUT)]
    )
    assert res.exit_code == 2 and "--audio-only" in res.output


def test_templates_file_is_the_manifest_templates() -> None:
    """datasets/phrasings/templates.tsv: the manifest's templates in phrasings-file slots."""
    ph = load_phrasings(HELDOUT.parent / "templates.tsv")
    want = [
        (t.type, t.text.replace("{dest}", "{bowl}").replace("{obj1}", "{landmark}")
         .replace("{obj2}", "{obj}"))
        for t in M.instructions.templates
    ]  # fmt: skip
    assert [(p.type, p.template) for p in ph] == want


def test_cli_refusal_is_one_line_and_exit_2(paper_ds: Dataset) -> None:
    from avgcli.cli.main import app

    for text in ("Find the bottle with the sugar, put it in the left bowl",
                 "Find the bottle with the hawthorn"):  # fmt: skip
        res = runner.invoke(app, ["run-task", text, "-d", str(paper_ds.root)])
        assert res.exit_code == 2, res.output
        assert len(res.output.strip().splitlines()) == 1, res.output
        assert not (paper_ds.root / "traces").exists()  # nothing ran, no trace
