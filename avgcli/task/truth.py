"""What a correct execution of an instruction is, from a scene's true layout."""

from __future__ import annotations

from typing import Any

from avgcli.layout import Layout
from avgcli.manifest.schema import Manifest
from avgcli.task.episode import Truth


def truth_from_instruction(instr: Any) -> Truth:
    """From a generated instruction (a row of ``instructions.parquet`` or an ``Instruction``)."""
    get = instr.get if isinstance(instr, dict) else lambda k: getattr(instr, k)
    holders = list(get("holder_ids") or [])
    itype = get("type")
    return Truth(
        referred_ids=list(get("target_ids") or []),
        holder_ids=holders,
        destination_id=get("destination_id"),
        answer=bool(holders) if itype == "exploratory" else None,
    )


def truth_from_text(parsed: Any, layout: Layout, m: Manifest) -> Truth | None:
    """Resolve a free-text instruction against the true layout; None when it is ambiguous."""
    from avgcli.grounding.instructions import bowl_words, unambiguous_relations

    bottles = [b for b in layout.bottles if b.in_bowl is None and b.referable]
    if parsed.type == "exploratory":
        assert m.instructions is not None
        landmarks = sorted({lm for st in m.scene_types for lm in st.layout.landmarks})
        hits = [
            b
            for rel, lm, b in unambiguous_relations(layout, m.instructions.relations, landmarks)
            if rel == parsed.relation and lm.cls == parsed.landmark
        ]
        if len(hits) != 1:
            return None
        b = hits[0]
        holds = b.contents == parsed.content
        return Truth([b.id], [b.id] if holds else [], None, answer=holds)
    dest = [bid for bid, words in bowl_words(layout).items() if parsed.destination in words]
    if len(dest) != 1:
        return None
    return Truth(
        referred_ids=[b.id for b in bottles],
        holder_ids=[b.id for b in bottles if b.contents == parsed.content],
        destination_id=dest[0],
    )
