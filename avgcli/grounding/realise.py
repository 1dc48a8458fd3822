"""Fill a phrasing's slots with a content in the form its sentence frame needs.

A template names the contents with ``{obj}`` (singular) or ``{objs}`` (plural); most contents
read right in every position ("the bottle with the hawthorn", "all the hawthorns"), but
``empty`` does not ("the bottle that holds the nothing"). The manifest gives each content its
:class:`~avgcli.manifest.schema.PhraseForms`; this module looks at the words around the slot
and picks the frame, in this order:

==========  =============================================  ===================================
frame       the slot is ...                                empty
==========  =============================================  ===================================
adjective   followed by "bottle(s)"                        "the **empty** bottle"
with        after "bottle(s) with [the]", not "... inside"  "the bottle **with nothing in it**"
of          after "bottle(s) of"                           "each **empty bottle**"
hold        after a verb of holding ("holds [the]",        "that holds **nothing**"
            "containing", "has", "for", "filled with")
noun        after a determiner ("all the", "every")        "find all the **empty bottles**"
bare        anywhere else                                  "is there **nothing** in ..."
==========  =============================================  ===================================

For a content whose forms are unset (every content but ``empty`` in the paper's manifest) the
filled sentence is exactly ``template.format(...)``. Whitespace is collapsed and "a" becomes
"an" before a vowel.
"""

from __future__ import annotations

import re
import string
from collections.abc import Mapping

from avgcli.grounding.vocab import tokenize
from avgcli.manifest.schema import Content

_BOTTLE = {"bottle", "bottles"}
_HOLD = {
    "with", "holds", "hold", "holding", "has", "have", "having", "contains", "contain",
    "containing", "for", "filled",
}  # fmt: skip
_DETERMINERS = {"the", "all", "every", "each", "any", "a", "an", "these", "those", "some"}
_TRAILING_ARTICLE = re.compile(r"\b(the|a|an)\s*$", re.IGNORECASE)
_TRAILING_BOTTLE_OF = re.compile(r"\b(bottles?)\s+of\s*$", re.IGNORECASE)
_A_VOWEL = re.compile(r"\b([Aa])\s+(?=[aeiouAEIOU])")


def frame(before: str, after: str) -> str:
    """The frame of a slot between the texts ``before`` and ``after`` (see the module table)."""
    prev = tokenize(before)[-3:]
    nxt = tokenize(after)[:1]
    last = prev[-1] if prev else ""
    if nxt and nxt[0] in _BOTTLE:
        return "adjective"
    if not (nxt and nxt[0] in ("inside", "in")):
        if last == "with" and len(prev) >= 2 and prev[-2] in _BOTTLE:
            return "with"
        if last == "the" and len(prev) >= 3 and prev[-2] == "with" and prev[-3] in _BOTTLE:
            return "with"
    if last == "of" and len(prev) >= 2 and prev[-2] in _BOTTLE:
        return "of"
    if last in _HOLD or (last in _DETERMINERS and len(prev) >= 2 and prev[-2] in _HOLD):
        return "hold"
    if last in _DETERMINERS:
        return "noun"
    return "bare"


def fill(
    template: str,
    values: Mapping[str, str | None],
    contents: Mapping[str, tuple[Content, bool]] | None = None,
) -> str:
    """``template`` with its ``{slots}`` filled.

    Args:
        template: a phrasing, e.g. ``"Find the bottle with the {obj}, put it in the {dest} bowl."``.
        values: slot -> text for every slot (``None`` fills in nothing).
        contents: slot -> ``(content, plural)`` for the slots that name a content; these are
            written in the form their frame needs instead of ``values[slot]``.

    Raises:
        KeyError: a slot of ``template`` that ``values`` lacks.
    """
    contents = contents or {}
    parts = list(string.Formatter().parse(template))
    out = ""
    for k, (literal, field, _spec, _conv) in enumerate(parts):
        out += literal
        if field is None:
            continue
        if field not in values and field not in contents:
            raise KeyError(field)
        if field not in contents:
            out += values[field] or ""
            continue
        c, plural = contents[field]
        after = parts[k + 1][0] if k + 1 < len(parts) else ""
        out, word = _form(c, plural, frame(out, after), out)
        out += word
    text = " ".join(out.split())
    return _A_VOWEL.sub(lambda m: m.group(1) + "n ", text)


def _form(c: Content, plural: bool, where: str, out: str) -> tuple[str, str]:
    """``(text so far, possibly rewritten; the content's words)`` for frame ``where``."""
    f = c.forms
    bare = c.plural if plural else c.display
    if where == "adjective":
        return out, f.adjective or c.display
    if where == "with" and f.with_phrase:  # "bottles with nothing in them"
        many = "bottles" in tokenize(out)[-3:]
        phrase = re.sub(r"\bit$", "them", f.with_phrase) if many else f.with_phrase
        return _TRAILING_ARTICLE.sub("", out), phrase
    if where == "of" and not f.article:
        m = _TRAILING_BOTTLE_OF.search(out)
        if m:  # "each bottle of nothing" -> "each empty bottle"
            return out[: m.start()] + f"{f.adjective or c.display} {m.group(1)}", ""
    if where == "hold" and not f.article:
        return _TRAILING_ARTICLE.sub("", out), bare
    if where == "noun":
        return out, (f.noun_plural if plural else f.noun) or bare
    return out, bare
