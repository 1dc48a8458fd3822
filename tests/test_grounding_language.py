"""Parse, vocabulary, relations and instruction generation (no network)."""

from __future__ import annotations

import numpy as np
import pytest

from avgcli.errors import UsageError
from avgcli.grounding.instructions import (
    bowl_words,
    generate_for_scene,
    relation_holds,
    templates_for,
    unambiguous_relations,
)
from avgcli.grounding.parse import parse_instruction
from avgcli.grounding.vocab import Vocab, tokenize
from avgcli.layout import Layout, SceneObject
from avgcli.manifest.paper import paper_manifest

M = paper_manifest()


def obj(oid: str, cls: str, box: tuple[float, float, float, float], **kw: object) -> SceneObject:
    c = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    return SceneObject(id=oid, cls=cls, box=box, centre=c, position=(0, 0, 0), **kw)  # type: ignore[arg-type]


def test_tokenize_and_vocab() -> None:
    assert tokenize("Find the bottle, put it in the LEFT bowl.") == [
        "find", "the", "bottle", "put", "it", "in", "the", "left", "bowl",
    ]  # fmt: skip
    v = Vocab.build(["the left bowl"])
    assert v.words[:2] == ["<pad>", "<unk>"]
    assert v.encode("the right bowl") == [v.index["the"], 1, v.index["bowl"]]
    assert Vocab.from_json(v.to_json()).words == v.words


@pytest.mark.parametrize(
    ("text", "itype", "content", "dest", "rel", "landmark"),
    [
        ("Find the bottle with the hawthorn, put it in the left bowl.", "existence",
         "hawthorn", "left", None, None),
        ("Find all the hawthorns and put them in the green bowl.", "classification",
         "hawthorn", "green", None, None),
        ("Check the bottle on the banana for hawthorn.", "exploratory",
         "hawthorn", None, "on", "banana"),
        ("Is there red dates in the bottle in front of the book?", "exploratory",
         "red_dates", None, "in front of", "book"),
        ("Sort every cicada shell bottle into the middle bowl.", "classification",
         "cicada_slough", "middle", None, None),
    ],
)  # fmt: skip
def test_parse(
    text: str, itype: str, content: str, dest: str | None, rel: str | None, landmark: str | None
) -> None:
    p = parse_instruction(text, M)
    assert (p.type, p.content, p.destination, p.relation, p.landmark) == (
        itype, content, dest, rel, landmark,
    )  # fmt: skip


def test_parse_unknown_words_is_one_line_usage_error() -> None:
    with pytest.raises(UsageError) as e:
        parse_instruction("quux frobnicate zork", M)
    assert "\n" not in str(e.value)


def _scene() -> Layout:
    return Layout(
        scene_type=5,
        image_size=(256, 256),
        objects=[
            obj("bottle_0", "bottle", (60, 100, 80, 120), contents="pill"),
            obj("bottle_1", "bottle", (150, 150, 170, 170), contents="hawthorn", on="banana_0"),
            obj("bottle_2", "bottle", (200, 40, 220, 60), contents="oyster"),
            obj("banana_0", "banana", (140, 145, 190, 175)),
            obj("book_0", "book", (100, 95, 140, 125)),
            obj("bowl_0", "bowl", (10, 10, 50, 50), colour="red"),
            obj("bowl_1", "bowl", (200, 200, 250, 250), colour="green"),
        ],
    )


def test_relations_are_unique_and_clear() -> None:
    lay = _scene()
    rels = {(r, lm.id, b.id) for r, lm, b in unambiguous_relations(lay, M.instructions.relations,
                                                                 ["banana", "book"])}  # fmt: skip
    assert ("on", "banana_0", "bottle_1") in rels
    assert ("left of", "book_0", "bottle_0") in rels
    # bottle_1 rests on the banana: it is never "left of"/"right of" the banana
    assert not relation_holds("left of", lay.get("bottle_1"), lay.get("banana_0"), 256)
    # nothing is "behind" the banana within reach except possibly bottle_2, far away
    assert all(b != "bottle_1" or r == "on" for r, lm, b in rels if lm == "banana_0")


def test_bowl_words() -> None:
    words = bowl_words(_scene())
    assert words == {"bowl_0": ["red", "left"], "bowl_1": ["green", "right"]}


def test_generation_targets_and_heldout() -> None:
    lay = _scene()
    rng = np.random.default_rng(0)
    tr = templates_for(M, "existence", "train")
    assert tr and not any(t.heldout for t in tr)
    ex = generate_for_scene("5/00000", lay, M, "existence", 5, tr, rng)
    assert len(ex) == 5
    for x in ex:
        assert x.target_ids == ["bottle_0", "bottle_1", "bottle_2"]
        assert x.destination_id in ("bowl_0", "bowl_1")
        assert parse_instruction(x.text, M).content == x.content
    tpl = templates_for(M, "exploratory", "test")
    exp = generate_for_scene("5/00000", lay, M, "exploratory", 6, tpl, rng)
    for x in exp:
        assert len(x.target_ids) == 1 and x.destination_id is None
        p = parse_instruction(x.text, M)
        assert p.type == "exploratory" and p.relation == x.relation


def test_directional_share_of_training_relations() -> None:
    """The training split asks directional relations more often than "on" (the weak spot);
    without a share every relation word comes equally often."""
    lay = _scene()
    rels = unambiguous_relations(lay, M.instructions.relations, ["banana", "book"])
    words = {r for r, _, _ in rels}
    assert "on" in words and len(words) >= 2
    tpl = templates_for(M, "exploratory", "train")

    def share_on(directional_share: float | None) -> float:
        rng = np.random.default_rng(3)
        xs = generate_for_scene("5/00000", lay, M, "exploratory", 2000, tpl, rng, directional_share)
        return sum(x.relation == "on" for x in xs) / len(xs)

    assert share_on(None) == pytest.approx(1 / len(words), abs=0.03)
    assert share_on(0.8) == pytest.approx(0.2, abs=0.03)
