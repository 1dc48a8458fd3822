"""Lexical parse of an instruction against the manifest: no learning, only the manifest's words.

The grounding network reads the sentence itself; this parse tells the rest of the system what
was asked: the instruction type, the referred content (canonical name, for the audio side:
``"hawthorns"`` -> ``"hawthorn"``), the bowl phrase, and for exploratory instructions the
relation and its landmark. Rules, in order:

* relation: one of the manifest's ``relations`` followed by ``the`` and a landmark class
  ("the bottle *on the banana*") -> ``exploratory``;
* otherwise a plural or quantifier word (``all``, ``every``, ``each``, ``bottles``, ``them``)
  -> ``classification``; otherwise ``existence``;
* content: the longest match among every content's ``display``, ``plural``, ``aliases`` and
  name; bowl phrase: a bowl position word or colour directly before ``bowl``.

A sentence with none of these known words raises :class:`~avgcli.errors.UsageError`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from avgcli.errors import UsageError
from avgcli.grounding.vocab import tokenize
from avgcli.manifest.schema import InstructionType, Manifest

_PLURAL_CUES = {"all", "every", "each", "bottles", "them"}


@dataclass
class ParsedInstruction:
    """What an instruction asks for, in the manifest's terms.

    Attributes:
        text: the instruction as given.
        type: ``existence``, ``classification`` or ``exploratory``.
        content: canonical content name (``"red_dates"``) or ``None``.
        content_phrase: the words that named it (``"red dates"``).
        destination: bowl word (``"left"``, ``"green"``) or ``None`` (exploratory).
        destination_kind: ``"position"``, ``"colour"`` or ``None``.
        relation: ``"on"``, ``"left of"``, ... or ``None``.
        landmark: landmark class (``"banana"``) or ``None``.
        tokens: the word tokens.
    """

    text: str
    type: InstructionType
    content: str | None = None
    content_phrase: str | None = None
    destination: str | None = None
    destination_kind: str | None = None
    relation: str | None = None
    landmark: str | None = None
    tokens: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _find(tokens: list[str], phrase: list[str], start: int = 0) -> int:
    """Index of the first occurrence of ``phrase`` in ``tokens`` at or after ``start``, or -1."""
    n = len(phrase)
    for i in range(start, len(tokens) - n + 1):
        if tokens[i : i + n] == phrase:
            return i
    return -1


def content_phrases(m: Manifest) -> list[tuple[list[str], str]]:
    """Every way a content may be written, as ``(tokens, canonical name)``, longest first."""
    out: list[tuple[list[str], str]] = []
    for c in m.contents:
        for form in {c.display, c.plural, c.name.replace("_", " "), *c.aliases}:
            toks = tokenize(form)
            if toks:
                out.append((toks, c.name))
    out.sort(key=lambda p: (-len(p[0]), p[1]))
    return out


def landmark_classes(m: Manifest) -> list[str]:
    """Every landmark class any scene type may contain, sorted."""
    return sorted({lm for st in m.scene_types for lm in st.layout.landmarks})


def bowl_colours(m: Manifest) -> list[str]:
    return sorted({c for st in m.scene_types for c in st.layout.bowl_colours})


def parse_instruction(text: str, m: Manifest) -> ParsedInstruction:
    """Parse ``text`` against manifest ``m`` (see the module docstring for the rules).

    Raises:
        UsageError: the sentence names no content, bowl, relation or landmark that ``m`` knows.
    """
    tokens = tokenize(text)
    settings = m.instructions
    relations = settings.relations if settings else []
    positions = settings.bowl_positions if settings else []
    landmarks = landmark_classes(m)

    relation = landmark = None
    rel_span: tuple[int, int] | None = None
    for rel in sorted(relations, key=lambda r: -len(r.split())):
        rt = tokenize(rel)
        i = _find(tokens, rt)
        while i >= 0:
            j = i + len(rt)
            if j < len(tokens) and tokens[j] == "the":
                j += 1
            if j < len(tokens) and tokens[j] in landmarks:
                relation, landmark, rel_span = rel, tokens[j], (i, j + 1)
                break
            i = _find(tokens, rt, i + 1)
        if relation is not None:
            break

    content = phrase = None
    for ptoks, name in content_phrases(m):
        i = _find(tokens, ptoks)
        if i >= 0 and not (rel_span and rel_span[0] <= i < rel_span[1]):
            content, phrase = name, " ".join(ptoks)
            break

    destination = kind = None
    for i, w in enumerate(tokens[:-1]):
        if tokens[i + 1] == "bowl":
            if w in positions:
                destination, kind = w, "position"
            elif w in bowl_colours(m):
                destination, kind = w, "colour"

    if content is None and destination is None and relation is None:
        lm = next((w for w in tokens if w in landmarks), None)
        if lm is None:
            raise UsageError(
                f"instruction {text!r} names no content, bowl or landmark this data set knows; "
                f"try e.g. 'Find the bottle with the {m.contents[0].display}, put it in the "
                "left bowl.'"
            )
        landmark = lm
    if relation is not None:
        itype: InstructionType = "exploratory"
    elif _PLURAL_CUES & set(tokens):
        itype = "classification"
    else:
        itype = "existence"
    return ParsedInstruction(
        text=text,
        type=itype,
        content=content,
        content_phrase=phrase,
        destination=destination,
        destination_kind=kind,
        relation=relation,
        landmark=landmark,
        tokens=tokens,
    )
