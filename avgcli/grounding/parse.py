"""Lexical parse of an instruction as a person types it, against the manifest's words.

No learning: the grounding network reads the sentence itself; this parse tells the rest of the
system what was asked: the instruction type, the referred content (canonical name, for the
audio side: ``"hawthorns"`` -> ``"hawthorn"``), the bowl word, and for an exploratory
instruction the relation and its landmark. Words it does not know are ignored ("please",
"jar", "could you"). Rules, in order:

1. **Spelling.** A content, colour, position, landmark or relation word typed one edit away
   ("hawthron", "purpel bowl") is read as that word and a notice says so
   (:mod:`avgcli.grounding.spelling`; ordinary English words are never corrected).
2. **Relation.** A manifest relation ("on", "left of", ...; also "on top of", "to the left
   of", "on the right of", "in back of") followed by up to two determiners or colours and a
   landmark class ("the bottle *on the yellow banana*") -> ``exploratory``.
3. **Content.** The longest match among every content's display, plural, name, aliases and
   phrase forms ("nothing in it", "empty bottles"), outside the relation.
4. **Bowl.** A position or colour word just before "bowl" ("the left bowl", "the left-hand
   bowl", "the leftmost bowl") or just after it ("the bowl on the left", "the bowl that is
   green"); without the word "bowl", "in/into/to the <word> one"; "centre", "center" and
   "central" mean "middle".
5. **Type** (no relation): a singular quantifier ("one of", "whichever", "which of",
   "either", "a single", "just one", "the one") -> ``existence``; else a universal one
   ("all", "every", "each", "both") -> ``classification``; else a plural pronoun ("them",
   "they", "those", "these") -> classification, "it" -> existence; else "bottles" ->
   classification, "bottle" -> existence; else a plural content standing as the object
   ("gather the hawthorns") -> classification; else existence. So "put one of these bottles
   with pills in the red bowl" is an existence instruction although it says "bottles".

Refused with one line (:class:`InstructionRefused`, a :class:`~avgcli.errors.UsageError`,
``missing`` says what): a sentence naming no content the data set knows; an existence or
classification sentence naming no bowl (or a bowl word the data set does not know); a
sentence naming a landmark but no relation, or a relation and an unknown landmark.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from avgcli.errors import UsageError
from avgcli.grounding.spelling import COMMON, correct
from avgcli.grounding.vocab import tokenize
from avgcli.manifest.schema import InstructionType, Manifest

_SINGULAR = [["one", "of"], ["whichever"], ["which", "of"], ["either"], ["single"],
             ["just", "one"], ["only", "one"], ["any", "one"], ["the", "one"]]  # fmt: skip
_UNIVERSAL = {"all", "every", "each", "both"}
_PLURAL_PRONOUNS = {"them", "they", "those", "these"}
_HOLD_WORDS = {"with", "of", "containing", "contains", "contain", "holds", "hold", "holding",
               "has", "have", "filled", "for", "the", "any", "some"}  # fmt: skip
_FILLERS = {"the", "a", "an", "that", "this", "big", "small", "little"}
_BOWL_SKIP = {"hand", "side", "most", "coloured", "colored", "one", "the"}
_POSITION_ALIASES = {
    "leftmost": "left", "rightmost": "right", "centre": "middle", "center": "middle",
    "central": "middle",
}  # fmt: skip
# Multi-word relation phrasings -> the manifest's words (applied to the tokens first).
_RELATION_ALIASES = [
    (["to", "the", "left", "of"], ["left", "of"]),
    (["on", "the", "left", "of"], ["left", "of"]),
    (["to", "the", "right", "of"], ["right", "of"]),
    (["on", "the", "right", "of"], ["right", "of"]),
    (["on", "top", "of"], ["on"]),
    (["in", "back", "of"], ["behind"]),
    (["at", "the", "back", "of"], ["behind"]),
    (["just", "behind"], ["behind"]),
    (["sitting", "on"], ["on"]),
    (["standing", "on"], ["on"]),
    (["resting", "on"], ["on"]),
]


class InstructionRefused(UsageError):
    """An instruction the robot will not start on; ``missing`` is ``"contents"``,
    ``"destination"``, ``"relation"`` or ``"landmark"``. One line, exit code 2."""

    def __init__(self, message: str, missing: str) -> None:
        super().__init__(message)
        self.missing = missing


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
        tokens: the word tokens, misspellings corrected.
        notices: what the parse read differently from what was typed
            (``"read 'hawthron' as 'hawthorn'"``), for the user to see.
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
    notices: list[str] = field(default_factory=list)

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
        f = c.forms
        forms = {c.display, c.plural, c.name.replace("_", " "), *c.aliases}
        forms |= {x for x in (f.adjective, f.with_phrase, f.noun, f.noun_plural) if x}
        for form in forms:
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


def _replace(tokens: list[str], old: list[str], new: list[str]) -> list[str]:
    i = _find(tokens, old)
    while i >= 0:
        tokens = tokens[:i] + new + tokens[i + len(old) :]
        i = _find(tokens, old, i + len(new))
    return tokens


@dataclass
class _Lexicon:
    contents: list[tuple[list[str], str]]
    landmarks: list[str]
    colours: list[str]
    positions: list[str]
    relations: list[str]

    @classmethod
    def of(cls, m: Manifest) -> _Lexicon:
        s = m.instructions
        return cls(
            content_phrases(m),
            landmark_classes(m),
            bowl_colours(m),
            s.bowl_positions if s else [],
            s.relations if s else [],
        )

    def targets(self) -> set[str]:
        words = {w for toks, _ in self.contents for w in toks}
        words |= set(self.landmarks) | {lm + "s" for lm in self.landmarks}
        words |= set(self.colours) | set(self.positions) | set(_POSITION_ALIASES)
        words |= {w for r in self.relations for w in tokenize(r)} | {"bowl", "bottle", "front"}
        return words

    def known(self, m: Manifest) -> set[str]:
        """Words the parse takes as they are (never 'corrected'): targets and template words."""
        words = self.targets() | COMMON
        if m.instructions is not None:
            for t in m.instructions.templates:
                words |= set(tokenize(t.text))
        return words


def _landmark_at(tokens: list[str], j: int, lex: _Lexicon) -> tuple[str | None, int]:
    """The landmark class named at ``tokens[j:]`` after up to two fillers, and the end index."""
    for k in range(j, min(j + 3, len(tokens))):
        w = tokens[k]
        lm = w if w in lex.landmarks else (w[:-1] if w[:-1] in lex.landmarks else None)
        if lm is not None:
            return lm, k + 1
        if w not in _FILLERS and w not in lex.colours:
            return None, k
    return None, j


def _relation(tokens: list[str], lex: _Lexicon) -> tuple[str | None, str | None, tuple[int, int]]:
    """``(relation, landmark, token span)``; a relation with an unknown landmark gives
    ``(relation, None, (i, index of the unknown word))``."""
    dangling: tuple[str | None, str | None, tuple[int, int]] = (None, None, (0, 0))
    for rel in sorted(lex.relations, key=lambda r: -len(r.split())):
        rt = tokenize(rel)
        i = _find(tokens, rt)
        while i >= 0:
            j = i + len(rt)
            lm, end = _landmark_at(tokens, j, lex)
            if lm is not None:
                return rel, lm, (i, end)
            if (
                dangling[0] is None
                and j < len(tokens)
                and tokens[j] in ("the", "a", "an")
                and end < len(tokens)
                and tokens[end] not in lex.targets()
            ):
                dangling = (rel, None, (i, end))
            i = _find(tokens, rt, i + 1)
    return dangling


def _bowl_word(tokens: list[str], lex: _Lexicon) -> tuple[str | None, str | None, str | None]:
    """``(word, kind, unknown word)`` for the bowl the sentence names (see rule 4)."""

    def kind(w: str) -> tuple[str | None, str | None]:
        w = _POSITION_ALIASES.get(w, w)
        if w in lex.positions:
            return w, "position"
        if w in lex.colours:
            return w, "colour"
        return None, None

    unknown = None
    for i, w in enumerate(tokens):
        if w not in ("bowl", "bowls"):
            continue
        for k in range(i - 1, max(-1, i - 4), -1):  # before: "the left(-hand) bowl"
            word, kd = kind(tokens[k])
            if word is not None:
                return word, kd, None
            if tokens[k] not in _BOWL_SKIP:
                if unknown is None and tokens[k] not in COMMON and k == i - 1:
                    unknown = tokens[k]
                break
        for k in range(i + 1, min(len(tokens), i + 5)):  # after: "the bowl on the left"
            word, kd = kind(tokens[k])
            if word is not None:
                return word, kd, None
            if tokens[k] not in ("on", "in", "at", "to", "the", "that", "which", "is", "s"):
                break
    if "bowl" not in tokens and "bowls" not in tokens:  # "put it in the left one"
        for k in range(len(tokens) - 3):
            if tokens[k] in ("in", "into", "to") and tokens[k + 1] == "the":
                word, kd = kind(tokens[k + 2])
                if word is not None and tokens[k + 3] == "one":
                    return word, kd, None
    return None, None, unknown


def _itype(tokens: list[str], content_at: int, plural: bool) -> str:
    """The type of a sentence without a relation (rule 5)."""
    if any(_find(tokens, p) >= 0 for p in _SINGULAR):
        return "existence"
    if _UNIVERSAL & set(tokens):
        return "classification"
    pron = {w for k, w in enumerate(tokens) if k == 0 or tokens[k - 1] not in ("in", "inside")}
    if _PLURAL_PRONOUNS & pron:
        return "classification"
    if "it" in pron:
        return "existence"
    if "bottles" in tokens:
        return "classification"
    if "bottle" in tokens:
        return "existence"
    if plural and content_at >= 0:
        before = tokens[max(0, content_at - 2) : content_at]
        if not (set(before) - {"the"}) & _HOLD_WORDS:
            return "classification"
    return "existence"


def parse_instruction(text: str, m: Manifest) -> ParsedInstruction:
    """Parse ``text`` against manifest ``m`` (see the module docstring for the rules).

    Raises:
        InstructionRefused: no known content, no bowl where one is needed, a landmark without
            a relation or a relation to an unknown landmark; one line naming what is missing.
    """
    lex = _Lexicon.of(m)
    typed = tokenize(text)
    if not typed:  # "" and "   " alike: nothing to read at all
        raise InstructionRefused(
            "the instruction is empty; say what to find and where to put it, e.g. "
            "\"Find the bottle with the hawthorn, put it in the left bowl\"",
            missing="contents",
        )
    tokens, notices = list(typed), []
    targets, known = lex.targets(), lex.known(m)
    for i, w in enumerate(typed):
        nxt = typed[i + 1] if i + 1 < len(typed) else ""
        fix = correct(w, targets, known, short_ok=nxt in ("bowl", "bowls"))
        if fix is not None:
            tokens[i] = fix
            notices.append(f"read {w!r} as {fix!r}")
    for old, new in _RELATION_ALIASES:
        tokens = _replace(tokens, old, new)

    relation, landmark, span = _relation(tokens, lex)
    content = phrase = None
    content_at, plural = -1, False
    for ptoks, name in lex.contents:
        i = _find(tokens, ptoks)
        while i >= 0 and relation is not None and span[0] <= i < span[1]:
            i = _find(tokens, ptoks, i + 1)
        if i >= 0:
            content, phrase, content_at = name, " ".join(ptoks), i
            c = m.content(name)
            plural = phrase == " ".join(tokenize(c.plural)) and c.plural != c.display
            break
    destination, kind, unknown_bowl = _bowl_word(tokens, lex)
    itype: InstructionType
    if relation is not None and landmark is not None:
        itype = "exploratory"
    else:
        itype = _itype(tokens, content_at, plural)  # type: ignore[assignment]

    quoted = " ".join(text.split())
    if content is None:
        unknown = [w for w in typed if w not in known and len(w) > 2]
        said = f" ({', '.join(repr(w) for w in unknown[:3])} is not one)" if unknown else ""
        names = ", ".join(c.display for c in m.contents)
        raise InstructionRefused(
            f"{quoted!r} names no contents this data set knows{said}; name one of: {names}",
            "contents",
        )
    if relation is not None and landmark is None and destination is None:
        word = tokens[span[1]] if span[1] < len(tokens) else "?"
        raise InstructionRefused(
            f"{quoted!r}: {word!r} is not a landmark this data set knows; use one of: "
            f"{', '.join(lex.landmarks)}",
            "landmark",
        )
    if itype != "exploratory" and destination is None:
        named = [w for w in tokens if w in lex.landmarks]
        if named and unknown_bowl is None:
            raise InstructionRefused(
                f"{quoted!r} names the {named[0]} but no relation to it ("
                f"{', '.join(lex.relations)}) and no bowl to put the bottle in",
                "relation",
            )
        what = f"no bowl is called {unknown_bowl!r}" if unknown_bowl else "no destination bowl"
        raise InstructionRefused(
            f"{quoted!r}: {what}; say where to put it, e.g. '... put it in the "
            f"{lex.positions[0] if lex.positions else 'left'} bowl' (bowls by colour: "
            f"{', '.join(lex.colours)}; by position: {', '.join(lex.positions)})",
            "destination",
        )
    return ParsedInstruction(
        text=text,
        type=itype,
        content=content,
        content_phrase=phrase,
        destination=destination if itype != "exploratory" else None,
        destination_kind=kind if itype != "exploratory" else None,
        relation=relation if itype == "exploratory" else None,
        landmark=landmark if itype == "exploratory" else None,
        tokens=tokens,
        notices=notices,
    )
