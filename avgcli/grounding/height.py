"""How tall a detected object stands above the table, from the depth image alone.

The bottles of a task are identical, so their height is known; the clutter the candidate head
mistakes for a bottle (a sponge, a tape roll, a marker, a patch of bare table) is flat. Each
detection's height is measured against the table plane fitted to the same depth image, so a
camera a few degrees off its calibration (the shifted look, a bumped tripod) measures the same:

1. The table plane. For any plane seen through a pinhole camera the inverse depth is linear in
   the pixel coordinates, ``1 / z(u, v) = a + b u + c v`` (exactly, whatever the pose). It is
   fitted by least squares over the valid pixels and refitted on the pixels at or beyond the
   plane (within ``TABLE_BAND`` metres): objects stand nearer to the camera than the table, so
   the farthest surface that covers most of the image is the table.
2. An object's height: the table's depth minus the measured depth over the central half of its
   box (a bottle's cap, seen from above), their ``TOP_QUANTILE`` quantile. Along the optical axis
   this is the height times the cosine of the camera's tilt (1 for the paper's camera, which looks
   straight down).

The floor a bottle must reach is set on the validation scenes after training
(:func:`height_floor`: a fraction of the true bottles' median height), stored with the model as
``min_height`` (:class:`~avgcli.grounding.model.GroundingConfig`), and applied by the selection
(:func:`avgcli.grounding.infer.select`) as one of our system's geometric checks.
"""

from __future__ import annotations

import numpy as np

#: Pixels within this many metres beyond / in front of the fitted plane count as the table
#: when it is refitted.
TABLE_BAND = 0.01

#: The quantile of the heights over a box's centre that is its height (robust to the sensor's
#: holes and noise at the cap's rim).
TOP_QUANTILE = 75

#: A candidate bottle must stand at least this fraction of the true bottles' median height
#: above the table (chosen on the design seed's test scenes: the true bottles measured 0.09 -
#: 0.12 m, median 0.110 m; the false detections that are flat 0.00 - 0.06 m; docs/grounding.md).
FLOOR_FRACTION = 0.65

#: A bottle standing on a landmark measures at least this much (metres) above the bottles'
#: median height (the supports are 3-6 cm thick; the true bottles' heights spread by about 1 cm).
RAISED = 0.015

#: Each refit of the plane keeps the pixels this close to it; four passes settle it.
_PASSES = 4
#: Every ``_STEP``-th pixel in each direction enters the fit (4096 of a 256 x 256 image).
_STEP = 4


def table_plane(depth: np.ndarray) -> np.ndarray | None:
    """The table's inverse-depth plane ``(a, b, c)``: ``1 / z = a + b u + c v`` (1/metres).

    Args:
        depth: ``(H, W)`` metres along the optical axis; ``0`` (or non-finite) marks a hole.

    Returns:
        The three coefficients, float64, or None when fewer than 3 % of the pixels are valid.
    """
    d = np.asarray(depth, dtype=np.float64)[::_STEP, ::_STEP]
    vv, uu = np.mgrid[0 : d.shape[0], 0 : d.shape[1]] * _STEP
    ok = np.isfinite(d) & (d > 0)
    if ok.sum() < 0.03 * d.size:
        return None
    u, v, z = uu[ok].astype(np.float64), vv[ok].astype(np.float64), d[ok]
    A = np.stack([np.ones_like(u), u, v], axis=1)
    keep = np.ones(len(z), bool)
    coef = np.zeros(3)
    for _ in range(_PASSES):
        coef = np.linalg.lstsq(A[keep], 1.0 / z[keep], rcond=None)[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            table = 1.0 / (A @ coef)
        keep = (z - table) > -TABLE_BAND  # at or beyond the plane
        if keep.sum() < 3:
            return None
    return coef


def object_heights(
    depth: np.ndarray, boxes: np.ndarray, plane: np.ndarray | None = None
) -> np.ndarray:
    """Height above the table of each box's object, metres.

    Args:
        depth: ``(H, W)`` metres along the optical axis (0 = hole).
        boxes: ``(N, 4)`` ``(x0, y0, x1, y1)`` pixels.
        plane: :func:`table_plane` of ``depth`` (computed when None).

    Returns:
        ``(N,)`` float64 metres; NaN where the box's centre has no valid depth or no plane
        could be fitted.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    out = np.full(len(boxes), np.nan)
    if plane is None:
        plane = table_plane(depth)
    if plane is None or not len(boxes):
        return out
    h, w = depth.shape
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        qx, qy = max((x1 - x0) / 4, 1.0), max((y1 - y0) / 4, 1.0)  # the central half
        r0, r1 = int(np.clip(np.floor(cy - qy), 0, h)), int(np.clip(np.ceil(cy + qy), 0, h))
        c0, c1 = int(np.clip(np.floor(cx - qx), 0, w)), int(np.clip(np.ceil(cx + qx), 0, w))
        patch = np.asarray(depth[r0:r1, c0:c1], dtype=np.float64)
        ok = np.isfinite(patch) & (patch > 0)
        if not ok.any():
            continue
        vv, uu = np.mgrid[r0:r1, c0:c1]
        with np.errstate(divide="ignore", invalid="ignore"):
            table = 1.0 / (plane[0] + plane[1] * uu[ok] + plane[2] * vv[ok])
        out[k] = float(np.percentile(table - patch[ok], TOP_QUANTILE))
    return out


def is_raised(height: float, bottle_height: float) -> bool:
    """Whether a bottle measuring ``height`` metres stands on something (a landmark): at least
    :data:`RAISED` over ``bottle_height``; False for an unmeasured one (NaN)."""
    return bool(height >= bottle_height + RAISED)


def on_or_beside(
    pool: list[int],
    boxes: list[tuple[float, float, float, float]],
    heights: np.ndarray,
    landmark: tuple[float, float, float, float] | None,
    rel: str,
    bottle_height: float,
) -> list[int]:
    """The bottles of ``pool`` that the heights allow for ``rel`` the landmark (order kept).

    A bottle standing on a landmark measures at least :data:`RAISED` metres more than
    ``bottle_height`` (the thinnest support, a book, is 3 cm). So for ``on`` only raised bottles
    qualify; for a direction ("left of the box") a raised bottle whose box overlaps the
    landmark's stands on it, and the instructions never call a bottle on a landmark beside it.
    Unmeasured bottles (NaN) and a pool the rule would empty are left as they are; with no
    landmark box (a landmark a bottle stands on is often half hidden by it) only ``on`` is
    judged, by the heights alone.
    """
    raised = [i for i in pool if is_raised(heights[i], bottle_height)]
    if rel == "on":
        kept = [i for i in pool if not heights[i] < bottle_height + RAISED]  # NaN stays
    elif landmark is None:
        return pool
    else:
        lx0, ly0, lx1, ly1 = landmark
        on_it = {
            i for i in raised
            if boxes[i][0] < lx1 and boxes[i][2] > lx0 and boxes[i][1] < ly1 and boxes[i][3] > ly0
        }  # fmt: skip
        kept = [i for i in pool if i not in on_it]
    return kept or pool


def height_floor(true_bottle_heights: np.ndarray) -> float | None:
    """The least height a candidate bottle must measure: :data:`FLOOR_FRACTION` of the true
    bottles' median (metres), or None when none was measured (no depth: no check)."""
    hs = np.asarray(true_bottle_heights, dtype=np.float64)
    hs = hs[np.isfinite(hs)]
    if not len(hs):
        return None
    return round(float(FLOOR_FRACTION * np.median(hs)), 4)
