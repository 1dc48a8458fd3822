"""Phrasings files: how a lab's own people word the protocol's instructions.

A phrasings file has one phrasing a line, ``TYPE<TAB>TEMPLATE``; blank lines and lines whose
first non-blank character is ``#`` are skipped. TYPE is ``existence``, ``classification`` or
``exploratory``; TEMPLATE has the slots

* ``{obj}`` the contents, singular ("hawthorn"), ``{objs}`` plural ("hawthorns"), each in the
  form its sentence frame needs ("the bottle with {obj}" -> "with nothing in it" for an empty
  bottle, :mod:`avgcli.grounding.realise`);
* ``{bowl}`` a bowl's colour or position word, as in "the {bowl} bowl";
* ``{rel}`` a relation ("left of"), ``{landmark}`` a landmark class ("banana").

Each line must name the contents; an existence or classification line must name ``{bowl}``,
an exploratory line ``{rel}`` and ``{landmark}``. A line that breaks a rule is refused with
one line naming the file and line number. :func:`render` writes a protocol instruction (a row
of ``instructions.parquet`` or an :class:`~avgcli.grounding.instructions.Instruction`) with a
phrasing; :func:`parse_matches` says whether the parse of the result is what the protocol
drew.
"""

from __future__ import annotations

import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np

from avgcli.errors import UsageError
from avgcli.grounding.realise import fill
from avgcli.manifest.schema import InstructionType, Manifest
from avgcli.seeding import stable_seed

SLOTS = ("obj", "objs", "bowl", "rel", "landmark")
TYPES: tuple[str, ...] = get_args(InstructionType)


@dataclass(frozen=True)
class Phrasing:
    """One line of a phrasings file (``line`` counts from 1)."""

    type: InstructionType
    template: str
    line: int


def parse_phrasings(text: str, source: str = "phrasings") -> list[Phrasing]:
    """The phrasings in ``text`` (a file's contents; ``source`` names it in errors).

    Raises:
        UsageError: a line without a tab, with an unknown type or slot, bad braces, or
            missing a slot its type needs; or no phrasing at all.
    """
    out: list[Phrasing] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r\n")
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{source}:{n}"
        if "\t" not in line:
            raise UsageError(f"{where}: expected TYPE<TAB>TEMPLATE, found no tab")
        itype, template = (s.strip() for s in line.split("\t", 1))
        if itype not in TYPES:
            raise UsageError(f"{where}: unknown type {itype!r}; use one of: {', '.join(TYPES)}")
        try:
            fields = [
                (f, spec, conv) for _, f, spec, conv in string.Formatter().parse(template) if f
            ]
        except ValueError as e:
            raise UsageError(f"{where}: bad braces in the template ({e})") from None
        names = {f for f, _, _ in fields}
        bad = sorted(names - set(SLOTS)) + [f for f, s, c in fields if s or c]
        if bad:
            raise UsageError(
                f"{where}: unknown slot {{{bad[0]}}}; the slots are "
                + ", ".join(f"{{{s}}}" for s in SLOTS)
            )
        need = ["bowl"] if itype != "exploratory" else ["rel", "landmark"]
        missing = [s for s in need if s not in names]
        if not names & {"obj", "objs"}:
            missing.insert(0, "obj")
        if missing:
            raise UsageError(f"{where}: a {itype} phrasing needs the slot {{{missing[0]}}}")
        out.append(Phrasing(itype, template, n))  # type: ignore[arg-type]
    if not out:
        raise UsageError(f"{source}: no phrasings in it (one 'TYPE<TAB>TEMPLATE' a line)")
    return out


def load_phrasings(path: Path) -> list[Phrasing]:
    """:func:`parse_phrasings` of the file at ``path``.

    Raises:
        UsageError: the file is missing or unreadable, or :func:`parse_phrasings` refuses it.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"--phrasings {path}: cannot read it ({e.__class__.__name__})") from None
    return parse_phrasings(text, str(path))


def _get(instr: Any, key: str) -> Any:
    return instr.get(key) if isinstance(instr, dict) else getattr(instr, key, None)


def slot_values(instr: Any) -> dict[str, str | None]:
    """The protocol's draw for ``instr`` as phrasings-file slots (bowl, rel, landmark)."""
    slots = _get(instr, "slots") or {}
    return {"bowl": slots.get("dest"), "rel": slots.get("rel"), "landmark": slots.get("obj1")}


def render(ph: Phrasing, instr: Any, m: Manifest) -> str:
    """``instr`` (its contents, bowl, relation and landmark as drawn) in phrasing ``ph``."""
    values: dict[str, str | None] = dict.fromkeys(SLOTS, "")
    values.update(slot_values(instr))
    content = _get(instr, "content")
    forms = {}
    if content is not None:
        c = m.content(content)
        forms = {"obj": (c, False), "objs": (c, True)}
    return fill(ph.template, values, forms)


def choose(phrasings: list[Phrasing], itype: str, *key: object) -> Phrasing | None:
    """A phrasing of type ``itype`` drawn deterministically from ``key``, or ``None``."""
    of_type = [p for p in phrasings if p.type == itype]
    if not of_type:
        return None
    rng = np.random.default_rng(stable_seed("phrasing", *key))
    return of_type[int(rng.integers(len(of_type)))]


def expected_parse(instr: Any) -> dict[str, str | None]:
    """What a right parse of ``instr`` gives: type, content, destination, relation, landmark."""
    s = slot_values(instr)
    itype = _get(instr, "type")
    explo = itype == "exploratory"
    return {
        "type": itype,
        "content": _get(instr, "content"),
        "destination": None if explo else s["bowl"],
        "relation": s["rel"] if explo else None,
        "landmark": s["landmark"] if explo else None,
    }


def parse_matches(parsed: Any, instr: Any) -> bool:
    """Whether ``parsed`` (a ParsedInstruction, or ``None`` when refused) reads ``instr`` right."""
    if parsed is None:
        return False
    want = expected_parse(instr)
    return all(getattr(parsed, k) == v for k, v in want.items())


class Rephraser:
    """Re-words protocol instructions (rows of ``instructions.parquet``) with a file's
    phrasings and keeps the parse accuracy, once per instruction id.

    ``rephraser(row)`` is the row's sentence in a phrasing of its type drawn from the row's
    ``instruction_id``, or ``None`` when the file has no phrasing of that type (the caller
    leaves the instruction out)."""

    def __init__(self, file: Path, phrasings: list[Phrasing], m: Manifest) -> None:
        self.file, self.phrasings, self.manifest = Path(file), phrasings, m
        self.right: dict[str, bool] = {}

    @classmethod
    def load(cls, file: Path, m: Manifest) -> Rephraser:
        return cls(file, load_phrasings(file), m)

    def __call__(self, row: dict[str, Any]) -> str | None:
        from avgcli.grounding.parse import InstructionRefused, parse_instruction

        ph = choose(self.phrasings, row["type"], row.get("instruction_id"))
        if ph is None:
            return None
        text = render(ph, row, self.manifest)
        key = str(row.get("instruction_id"))
        if key not in self.right:
            try:
                parsed = parse_instruction(text, self.manifest)
            except InstructionRefused:
                parsed = None
            self.right[key] = parse_matches(parsed, row)
        return text

    def summary(self) -> dict[str, Any]:
        """``{"file", "n", "parse_accuracy"}`` over the instructions re-worded so far."""
        n = len(self.right)
        acc = round(sum(self.right.values()) / n, 4) if n else None
        return {"file": str(self.file), "n": n, "parse_accuracy": acc}
