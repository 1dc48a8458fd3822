"""One-edit spelling correction of the words an instruction must get right.

A word the parse needs (a content, a colour, a position, a landmark, a relation word) typed one
edit away (a letter dropped, added, changed, or two neighbours swapped: Damerau-Levenshtein
distance 1) is read as that word, with a notice. Ordinary English words are never corrected
("will" is one edit from "pill", "light" from "right", "look" from "book"): a word in
:data:`COMMON` or in the caller's ``known`` set is left alone, and so is a word shorter than
four letters unless the caller allows it (a colour right before "bowl": "rde bowl").
"""

from __future__ import annotations

from collections.abc import Iterable

#: English words that sit one edit from a content, colour, position or landmark word, plus the
#: function words, politeness and verbs that instructions use. Never corrected.
COMMON = frozenset(
    """
    a about above after again all also am an and any anything are as ask at away back be
    because been before being below beside between both bring but by can cannot carefully
    check choose clear close come could dear did do does done down drop each either empty
    every everything few fill filled find first for from full get give go good grab had has
    have having he hello help her here hi him his hold holding holds how i if in inside into
    is it its just keep kind kindly know last leave let like look looks make may me mine more
    most move much must my near need next no none not nothing now of off on once one only onto
    or other our out over own pick place please pull put quick quickly rather really right
    see select set shall she should show so some something sort take tell than thank thanks
    that the their them then there these they thing things this those to too top try under up
    us use very want was we well were what whatever when where whether which whichever while
    who whose why will with would yes yet you your
    bill boat boot cook fellow fight fill hill hook kill light lift loft mellow might mill
    night pile read riddle rod sight spill still tight till took glue clue blur bed greet
    greed bright bowel boom cap coat date dates data tale table tables type types bottom
    total apply ample
    """.split()
)


def edit1(a: str, b: str) -> bool:
    """Whether ``a`` and ``b`` differ by exactly one edit (Damerau-Levenshtein distance 1)."""
    if a == b:
        return False
    la, lb = len(a), len(b)
    if abs(la - lb) > 1:
        return False
    if la == lb:
        diff = [i for i in range(la) if a[i] != b[i]]
        if len(diff) == 1:
            return True
        i = diff[0]
        return len(diff) == 2 and diff[1] == i + 1 and a[i] == b[i + 1] and a[i + 1] == b[i]
    s, t = (a, b) if la < lb else (b, a)  # t is one letter longer
    for i in range(len(t)):
        if t[:i] + t[i + 1 :] == s:
            return True
    return False


def correct(
    word: str, targets: Iterable[str], known: Iterable[str] = (), short_ok: bool = False
) -> str | None:
    """The one target ``word`` is a one-edit misspelling of, or ``None``.

    ``None`` when ``word`` is a target, a known or :data:`COMMON` word, shorter than four
    letters (three with ``short_ok``), or one edit from several targets that are not just
    singular and plural of one word (then the caller cannot know which was meant).
    """
    targets = set(targets)
    if word in targets or word in COMMON or word in set(known):
        return None
    if len(word) < (3 if short_ok else 4):
        return None
    hits = sorted(t for t in targets if edit1(word, t))
    if not hits:
        return None
    stems = {h[:-1] if h.endswith("s") and h[:-1] in targets else h for h in hits}
    if len(stems) != 1:
        return None
    return min(hits, key=len)
