"""The simulated depth sensor: Kinect-like noise, quantisation, holes and drop-outs.

Noise grows with distance (``sigma = a + b (z - 0.4)^2``, metres), depth is quantised to
1 mm, and readings vanish along depth edges (plus the projector's shadow) and at random.
"""

from __future__ import annotations

import cv2
import numpy as np

from avgcli.drivers.sim.style import RenderStyle
from avgcli.drivers.sim.textures import normal_noise, uniform_noise
from avgcli.manifest.schema import Camera


# --- depth sensor -------------------------------------------------------------------------------
def simulate_depth(depth: np.ndarray, ids: np.ndarray, camera: Camera,
                  rng: np.random.Generator, style: RenderStyle) -> np.ndarray:
    """Kinect-like read-out of an ideal depth image ``(H, W)`` float32 (modified in place).

    ``ids`` ``(H, W)`` uint8: which object each pixel shows (0 = table); holes open where
    the depth jumps between different objects (or an object and the table).
    """
    edge = None
    if style.depth_edge_holes > 0:
        # holes follow the true geometry's depth jumps (mixed pixels, occluded IR pattern)
        grad = cv2.morphologyEx(depth, cv2.MORPH_GRADIENT, _KERNEL3)
        idj = cv2.morphologyEx(ids, cv2.MORPH_GRADIENT, _KERNEL3)
        edge = (grad > style.depth_edge_threshold) & (idj > 0)
        # the IR projector sits beside the camera: its shadow widens edges on one side
        edge[:, 2:] |= edge[:, :-2].copy()
    a, b = style.depth_noise
    if a > 0 or b > 0:
        sigma = depth - np.float32(0.4)
        sigma *= sigma
        sigma *= np.float32(b)
        sigma += np.float32(a)
        sigma *= normal_noise(rng, depth.shape)
        depth += sigma
    if style.depth_quantum > 0:
        np.rint(depth * np.float32(1.0 / style.depth_quantum), out=depth)
        depth *= np.float32(style.depth_quantum)
    lo, hi = camera.depth_range
    holes = (depth < lo) | (depth > hi)
    if style.depth_edge_holes > 0 or style.depth_speckle > 0:
        u = uniform_noise(rng, depth.shape)
        if edge is not None:
            holes |= edge & (u < style.depth_edge_holes)
        if style.depth_speckle > 0:
            holes |= u > 1.0 - style.depth_speckle
    depth[holes] = 0.0
    return depth


_KERNEL3 = np.ones((3, 3), np.uint8)


