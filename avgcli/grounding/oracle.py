"""A perfect grounder read from the simulator's true layout, for measuring the audio side alone.

``OracleGrounder(layout, manifest).ground(rgb, depth, text)`` answers like
:class:`avgcli.grounding.infer.Grounder` but from the layout the simulator (or the ``ur``
twin) rendered: every free bottle is a candidate (only the first for an exploratory
instruction, which picks one bottle), and the destination is the bowl the sentence names by
its colour or its position word (left / middle / right, from left to right in the image). The
pixels are not looked at. Tests and ``benchmarks/ur_twin_vs_sim.py`` use it so that a
difference between drivers or policies is not a difference in vision.
"""

from __future__ import annotations

import numpy as np

from avgcli.grounding.infer import GroundedObject, Grounding
from avgcli.grounding.parse import parse_instruction
from avgcli.layout import Layout, SceneObject
from avgcli.manifest.schema import Manifest


def _grounded(obj: SceneObject) -> GroundedObject:
    return GroundedObject(obj.cls, obj.box, obj.centre, obj.position, 1.0)


class OracleGrounder:
    """Grounding from the true layout; see the module docstring."""

    def __init__(self, layout: Layout, manifest: Manifest) -> None:
        self.layout = layout
        self.manifest = manifest

    def ground(self, rgb: np.ndarray, depth: np.ndarray | None, text: str) -> Grounding:
        p = parse_instruction(text, self.manifest)
        bottles = [_grounded(b) for b in self.layout.bottles]
        bowls = sorted(self.layout.bowls, key=lambda b: b.centre[0])
        words = ["left", "right"] if len(bowls) == 2 else ["left", "middle", "right"]
        position = {id(b): w for w, b in zip(words, bowls, strict=False)}
        named = [b for b in bowls if p.destination in (b.colour, position.get(id(b)))]
        if p.type == "exploratory":
            bottles = bottles[:1]
        return Grounding(p, bottles, _grounded(named[0]) if named else None)
