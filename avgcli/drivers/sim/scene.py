"""Simulated table scenes: object shapes, the layout sampler and the world updates.

This module is the simulator's scene as one name space; its parts live in
:mod:`~avgcli.drivers.sim.shapes` (sizes and parts), :mod:`~avgcli.drivers.sim.layers`
(projection, layers, boxes), :mod:`~avgcli.drivers.sim.sampling` (the layout sampler) and
:mod:`~avgcli.drivers.sim.world` (pick, place, put back).

The world is a table (the plane ``z = 0`` of the robot frame) seen from above by the
:class:`~avgcli.manifest.schema.Camera`. Every object is a small stack of extruded *parts*
(a footprint polygon swept from ``z0`` to ``z1`` above the object's base, possibly tapering),
defined in the object's own frame (x along ``yaw``, metres) by :func:`object_parts`; real-world
sizes:

==========  ==========================================================================
bottle      cylinder Ø 6 cm, 11 cm tall, shoulder and a Ø 3.3 cm cap; all identical
bowl        Ø 14 cm at the rim, 6 cm tall, Ø 8.4 cm floor 1 cm above the table
banana      18 × 4 cm curved, 3.5 cm tall          book   20 × 14 × 3 cm (± 6 %)
apple       Ø 8 cm, 7.5 cm tall, stem              cup    Ø 8 cm, 9 cm tall, handle
box         12 × 9 × 6 cm cardboard, tape strip
clutter     pen 14 × 1 cm, marker 13 × 1.8 cm, block 3-4.5 cm cube, tape roll Ø 9.6 cm,
            sponge 10 × 7 × 3 cm
==========  ==========================================================================

:func:`scene_layers` projects the parts into the image as painter's-algorithm *layers*
(sorted by height: side walls at their base height, tops at their top height), which both the
renderer (:mod:`avgcli.drivers.sim.render`) and :func:`update_boxes` (boxes and visible
fractions from an object-id buffer) draw, so boxes always match the rendered pixels.

:func:`sample_layout` draws a scene that follows a scene type's
:class:`~avgcli.manifest.schema.LayoutRules`; :func:`remove_object`, :func:`place_in_bowl` and
:func:`restore` change the world as the simulated robot picks, places and puts back bottles.
"""

from __future__ import annotations

from avgcli.drivers.sim.layers import (
    Layer,
    draw_layer,
    id_buffer,
    object_layers,
    scene_geometry,
    scene_layers,
    to_cv,
    update_boxes,
)
from avgcli.drivers.sim.paint import appearance_key
from avgcli.drivers.sim.sampling import (
    LayoutError,
    sample_layout,
)
from avgcli.drivers.sim.shapes import (
    BOTTLE_HEIGHT,
    BOTTLE_RADIUS,
    BOWL_FLOOR_Z,
    BOWL_HEIGHT,
    BOWL_RADIUS,
    CLUTTER_CLASSES,
    SUPPORT_CLASSES,
    Part,
    footprint,
    object_parts,
    outline_points,
)
from avgcli.drivers.sim.world import (
    blocked_at,
    place_in_bowl,
    remove_object,
    restore,
    set_down,
)
from avgcli.layout import BOTTLE, BOWL

__all__ = [
    "BOTTLE",
    "BOTTLE_HEIGHT",
    "BOTTLE_RADIUS",
    "BOWL",
    "BOWL_FLOOR_Z",
    "BOWL_HEIGHT",
    "BOWL_RADIUS",
    "CLUTTER_CLASSES",
    "SUPPORT_CLASSES",
    "Layer",
    "LayoutError",
    "Part",
    "appearance_key",
    "blocked_at",
    "draw_layer",
    "footprint",
    "id_buffer",
    "object_layers",
    "object_parts",
    "outline_points",
    "place_in_bowl",
    "remove_object",
    "restore",
    "sample_layout",
    "scene_geometry",
    "scene_layers",
    "set_down",
    "to_cv",
    "update_boxes",
]
