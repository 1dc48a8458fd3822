"""The simulated world's changes as the robot picks, places and puts back bottles.

:func:`remove_object` takes a bottle off the table into the hand, :func:`place_in_bowl` puts
it into a bowl (several share a bowl as well as they fit), :func:`restore` returns it to where
it was picked from. Each keeps the layout's boxes and visibility up to date.
"""

from __future__ import annotations

import math

import numpy as np

from avgcli.drivers.sim.layers import CAMERA_ATTR, update_boxes
from avgcli.drivers.sim.shapes import BOWL_FLOOR_Z, BOWL_RADIUS, base_z
from avgcli.layout import BOTTLE, BOWL, Layout, SceneObject
from avgcli.manifest.schema import Camera

# --- world updates -----------------------------------------------------------------------
_HOME = "_avg_home"


def _id_number(o: SceneObject) -> int:
    try:
        return int(o.id.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        return 0


def _insert_bottle(layout: Layout, bottle: SceneObject) -> None:
    if any(o is bottle for o in layout.objects):
        return
    idx = 0
    for i, o in enumerate(layout.objects):
        if o.cls == BOTTLE and _id_number(o) < _id_number(bottle):
            idx = i + 1
    if bottle.cls != BOTTLE:
        idx = len(layout.objects)
    layout.objects.insert(idx, bottle)


def remove_object(layout: Layout, obj_id: str, camera: Camera | None = None) -> SceneObject:
    """Take an object out of the scene (a bottle lifted into the hand) and return it.

    Its pose is remembered so that :func:`restore` can put it back. The other objects' boxes
    and visible fractions are updated (what it hid is now visible), with ``camera`` or else
    the camera this layout's boxes were last computed with (if any).
    """
    obj = layout.get(obj_id)
    layout.objects = [o for o in layout.objects if o is not obj]
    setattr(obj, _HOME, (obj.position, obj.yaw, obj.on, obj.in_bowl))
    cam = camera if camera is not None else getattr(layout, CAMERA_ATTR, None)
    if cam is not None:
        update_boxes(layout, cam)
    return obj


def place_in_bowl(layout: Layout, bottle: SceneObject, bowl_id: str, camera: Camera,
                  rng: np.random.Generator) -> None:
    """Stand ``bottle`` upright inside bowl ``bowl_id`` (on its floor), beside any bottles
    already there, put it (back) into ``layout`` and update every box.

    Several bottles share a bowl as well as they fit (centres up to 4 cm off the bowl's axis,
    at least 6.2 cm apart where possible); their lean on the bowl's wall is not modelled.
    """
    bowl = layout.get(bowl_id)
    if bowl.cls != BOWL:
        raise ValueError(f"{bowl_id} is a {bowl.cls}, not a bowl")
    others = [o for o in layout.objects
              if o.cls == BOTTLE and o.in_bowl == bowl_id and o is not bottle]
    r_bowl = 0.5 * bowl.size[0]
    reach = max(0.0, min(0.04, r_bowl - 0.03)) * r_bowl / BOWL_RADIUS
    rel = [(o.position[0] - bowl.position[0], o.position[1] - bowl.position[1]) for o in others]
    best, best_d = (0.0, 0.0), -1.0
    for k in range(48):
        a = float(rng.uniform(0, 2 * math.pi))
        # a lone bottle leans somewhere off the centre; the next ones go along the wall
        rr = reach * float(rng.uniform(0.6, 1.0) if not others else rng.uniform(0.85, 1.0))
        cand = (rr * math.cos(a), rr * math.sin(a))
        if not others:
            best = cand
            break
        d = min(math.hypot(cand[0] - x, cand[1] - y) for x, y in rel)
        if d > best_d:
            best, best_d = cand, d
        if d >= 0.062 and k >= 8:
            break
    floor = base_z(bowl) + BOWL_FLOOR_Z
    bottle.position = (
        round(bowl.position[0] + best[0], 5),
        round(bowl.position[1] + best[1], 5),
        round(floor + bottle.size[2], 5),
    )
    bottle.on = None
    bottle.in_bowl = bowl_id
    _insert_bottle(layout, bottle)
    update_boxes(layout, camera)


def restore(layout: Layout, bottle: SceneObject, camera: Camera) -> None:
    """Put ``bottle`` back where :func:`remove_object` took it from and update every box."""
    home = getattr(bottle, _HOME, None)
    if home is not None:
        bottle.position, bottle.yaw, bottle.on, bottle.in_bowl = home
    layout.objects = [o for o in layout.objects if o is not bottle]
    _insert_bottle(layout, bottle)
    update_boxes(layout, camera)


#: Gap kept between a bottle set down on free table and its neighbours' bounding circles (m),
#: the clearance the ur driver's depth test asks for (:mod:`avgcli.drivers.surface`).
SET_DOWN_CLEARANCE_M = 0.012


def blocked_at(layout: Layout, bottle: SceneObject, xy: tuple[float, float],
               camera: Camera) -> str | None:
    """Why ``bottle`` cannot stand on the table with its axis at ``xy`` (robot frame, m), or
    None when that is free table: "off the table" (outside the region the camera sees, less
    the bottle's radius) or "on <object id>" (its footprint would overlap that object's
    bounding circle, widened by :data:`SET_DOWN_CLEARANCE_M`)."""
    from avgcli.camera import visible_table_region

    r = 0.5 * max(bottle.size[0], bottle.size[1])
    x_min, x_max, y_min, y_max = visible_table_region(camera)
    x, y = xy
    if not (math.isfinite(x) and math.isfinite(y)):
        return "off the table"
    if not (x_min + r <= x <= x_max - r and y_min + r <= y <= y_max - r):
        return "off the table"
    for o in layout.objects:
        if o is bottle or o.in_bowl is not None:
            continue
        r_o = 0.5 * math.hypot(o.size[0], o.size[1]) if o.cls != BOWL else 0.5 * o.size[0]
        if math.hypot(o.position[0] - x, o.position[1] - y) < r + r_o + SET_DOWN_CLEARANCE_M:
            return f"on {o.id}"
    return None


def set_down(layout: Layout, bottle: SceneObject, xy: tuple[float, float],
             camera: Camera) -> None:
    """Stand ``bottle`` upright on the table with its axis at ``xy`` (free table, see
    :func:`blocked_at`), put it (back) into ``layout`` and update every box."""
    bottle.position = (round(float(xy[0]), 5), round(float(xy[1]), 5), round(bottle.size[2], 5))
    bottle.on = None
    bottle.in_bowl = None
    layout.objects = [o for o in layout.objects if o is not bottle]
    _insert_bottle(layout, bottle)
    update_boxes(layout, camera)
