"""What a depth image shows at a place target: a bowl, free table, or neither.

A driver that lowers a held bottle where the grounding said the destination is looks first:
into a bowl it drops the bottle from above the rim, onto free table it sets the bottle down
upright, and into anything else (another object, the table's edge) it does not lower at all.
The test needs only the table camera's depth image and its calibration:

* every valid depth pixel is back-projected into the robot frame (:func:`avgcli.camera
  .depth_to_points`); ``h`` is its height above the table plane ``z = table_z``, ``r`` its
  horizontal distance from the target's axis;
* **bowl**: a rim all round: in at least :data:`RIM_BINS_MIN` of :data:`RIM_BINS` angular
  sectors of the annulus ``RIM_R`` the highest point stands at least :data:`RIM_MIN_H` above
  the table, in at least half of them some point lies within :data:`RIM_SPREAD_M` of the rim's
  height (a bottle already in the bowl stands taller and hides the rim behind it), in at least
  a quarter of them the rim itself shows at that height, and inside the rim some floor lies at
  least :data:`FLOOR_BELOW_RIM_M` below it or (a bowl full of bottles) most of the inside stands
  3 cm above the rim and the rim shows in at least half of the sectors;
* **table**: of the measured points above the bottle's footprint plus a clearance
  (``r <= bottle_radius + clearance``) none stands higher than :data:`FLAT_H` (98th
  percentile);
* **occupied**: neither; **unseen**: fewer points lie above the footprint than half the pixels
  that would show it on an empty table (no depth there, or a taller neighbour in front);
  **off_table**: the target lies outside the table region the camera sees.

Units: metres and pixels throughout; the thresholds fit the paper's bowls (14 cm across,
6 cm high) and bottles (6 cm across) and a depth noise of a few millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avgcli.camera import depth_to_points, table_depth_image, visible_table_region
from avgcli.manifest.schema import Camera

RIM_R = (0.045, 0.10)
RIM_BINS = 16
RIM_BINS_MIN = 13
RIM_MIN_H = 0.025
RIM_SPREAD_M = 0.015
FLOOR_BELOW_RIM_M = 0.015
FLAT_H = 0.012
BOWL, TABLE, OCCUPIED, UNSEEN, OFF_TABLE = "bowl", "table", "occupied", "unseen", "off_table"


@dataclass(frozen=True)
class Surface:
    """What lies at a place target.

    Attributes:
        kind: ``"bowl"``, ``"table"``, ``"occupied"``, ``"unseen"`` or ``"off_table"``.
        detail: one line for a message or a trace (heights in mm).
    """

    kind: str
    detail: str


def classify_place(
    depth: np.ndarray,
    camera: Camera,
    xy: tuple[float, float],
    table_z: float = 0.0,
    bottle_radius: float = 0.03,
    clearance: float = 0.012,
) -> Surface:
    """Classify the place target ``xy`` (robot frame, m) from ``depth`` ((H, W) float metres
    along the optical axis, 0 = no reading) seen by ``camera``; see the module docstring."""
    x, y = float(xy[0]), float(xy[1])
    x0, x1, y0, y1 = visible_table_region(camera, table_z)
    r_b = bottle_radius
    if not (np.isfinite(x) and np.isfinite(y)) or not (
        x0 + r_b <= x <= x1 - r_b and y0 + r_b <= y <= y1 - r_b
    ):
        return Surface(OFF_TABLE, f"({x:.3f}, {y:.3f}) m lies off the table the camera sees")
    pts = depth_to_points(camera, np.asarray(depth, dtype=np.float32))
    dx, dy = pts[..., 0] - x, pts[..., 1] - y
    r = np.hypot(dx, dy)
    h = pts[..., 2] - table_z
    valid = np.isfinite(h)
    # the footprint: pixels whose ray meets the table plane within it (what an empty table
    # shows there), and the measured points whose robot-frame position lies above it (a
    # neighbour's top seen in front of the spot is not there)
    foot_r = r_b + clearance
    in_foot = _plane_distance(camera, x, y, table_z) <= foot_r
    above = valid & (r <= foot_r)
    if in_foot.sum() == 0 or above.sum() < 0.5 * in_foot.sum():
        return Surface(UNSEEN, f"{int(above.sum())} of {int(in_foot.sum())} pixels show the place")
    bowl = _bowl(r, h, valid, np.arctan2(dy, dx))
    if bowl is not None:
        return bowl
    top = float(np.percentile(h[above], 98))
    if top <= FLAT_H:
        return Surface(TABLE, f"free table: highest point {top * 1e3:.0f} mm")
    return Surface(OCCUPIED, f"an object stands {top * 1e3:.0f} mm high there")


def _plane_distance(camera: Camera, x: float, y: float, table_z: float) -> np.ndarray:
    """(H, W) horizontal distance from ``(x, y)`` of where each pixel's ray meets the table
    (the empty table's depth image is cached by :func:`avgcli.camera.table_depth_image`)."""
    p = depth_to_points(camera, table_depth_image(camera, table_z))
    return np.hypot(p[..., 0] - x, p[..., 1] - y)


def _bowl(r: np.ndarray, h: np.ndarray, valid: np.ndarray, angle: np.ndarray) -> Surface | None:
    ring = valid & (r >= RIM_R[0]) & (r <= RIM_R[1])
    if not ring.any():
        return None
    sector = ((angle[ring] + np.pi) / (2 * np.pi) * RIM_BINS).astype(int) % RIM_BINS
    hr = h[ring]
    tops = np.full(RIM_BINS, -np.inf)
    np.maximum.at(tops, sector, hr)
    high = tops >= RIM_MIN_H
    if int(high.sum()) < RIM_BINS_MIN:
        return None
    # the rim's height, and the sectors where it shows (a taller bottle in the bowl hides it)
    rim_h = float(np.percentile(tops[high], 25))
    at_rim = np.zeros(RIM_BINS, bool)
    at_rim[sector[np.abs(hr - rim_h) <= RIM_SPREAD_M]] = True
    if int(at_rim.sum()) < RIM_BINS // 4:
        return None
    inner = valid & (r < RIM_R[0])
    if not inner.any():
        return None
    floor = float(np.percentile(h[inner], 5))
    # floor seen below the rim; or a bowl full of bottles: most of the inside stands taller than
    # the rim (a flat-topped box is as high inside as at its edge) and the rim shows in half the
    # sectors
    full = float(np.median(h[inner])) > rim_h + 0.03 and int(at_rim.sum()) >= RIM_BINS // 2
    if floor > rim_h - FLOOR_BELOW_RIM_M and not full:
        return None
    return Surface(BOWL, f"a bowl: rim {rim_h * 1e3:.0f} mm, {int(at_rim.sum())} sectors")
