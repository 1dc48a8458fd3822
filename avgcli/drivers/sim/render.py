"""Fast top-down RGB-D rendering of a simulated table scene.

:func:`render` paints the layers of :func:`avgcli.drivers.sim.scene.scene_layers` (painter's
algorithm by height, anti-aliased cv2 polygons) over a procedural table and returns what a
Kinect above the table would deliver: an RGB ``uint8 (H, W, 3)`` image and a ``float32 (H, W)``
depth image in metres along the optical axis (0 = no reading).

Realism, all knobs in :class:`RenderStyle`:

* table: wood (planks, grain), cloth (weave, mottling) or laminate (speckle), random colour,
  crop, orientation;
* light: global brightness, colour temperature, a linear gradient and a soft spotlight; soft
  shadows cast away from a random light direction (length grows with object height), contact
  shadows, a highlight on each bottle;
* sensor: slight blur, Gaussian RGB noise, optional JPEG artefacts; depth noise growing with
  distance (Kinect v1 model, ``sigma = a + b (z - 0.4)^2``), 1 mm quantisation, holes along
  depth edges (plus the projector's shadow on one side) and a few random drop-outs.

Bottles are identical and their contents and fill never reach the renderer: two layouts that
differ only in contents give the same images for the same ``rng`` state. The table and the
light come from ``layout.seed`` when it is set (``RenderStyle.consistent_scene``), so the
captures of one scene before and after the robot moves a bottle share them; the sensor noise
always comes from ``rng``. About 2-4 ms per 256 x 256 scene on one core.

The parts: :mod:`~avgcli.drivers.sim.style` (the knobs, colour names),
:mod:`~avgcli.drivers.sim.textures` (tables, noise banks), :mod:`~avgcli.drivers.sim.paint`
(materials, shading, shadows, light) and :mod:`~avgcli.drivers.sim.depth_sensor`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from avgcli.camera import project, table_depth_image
from avgcli.drivers.sim.depth_sensor import simulate_depth
from avgcli.drivers.sim.layers import draw_layer, scene_geometry
from avgcli.drivers.sim.paint import (
    blend,
    bottle_details,
    light_gain_fast,
    material,
    object_colour,
    shadow_map,
    sphere,
)
from avgcli.drivers.sim.style import TABLES, RenderStyle, colour_rgb
from avgcli.drivers.sim.textures import normal_noise, table_texture
from avgcli.layout import BOTTLE, Layout
from avgcli.manifest.schema import Camera

__all__ = ["TABLES", "RenderStyle", "colour_rgb", "render"]


# --- the renderer -----------------------------------------------------------------------------
def render(
    layout: Layout,
    camera: Camera,
    rng: np.random.Generator,
    *,
    style: RenderStyle | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render the scene as the top-down RGB-D camera sees it.

    Args:
        layout: the scene (poses, sizes, colours; contents and fill are never looked at).
        camera: intrinsics, pose and depth range.
        rng: source of the sensor noise (and of the table and light when ``layout.seed`` is
            ``None`` or ``style.consistent_scene`` is off).
        style: the knobs; default :class:`RenderStyle()`, ``RenderStyle.clean()`` for exact
            colours and depths.

    Returns:
        ``rgb``: ``(H, W, 3)`` uint8; ``depth``: ``(H, W)`` float32 metres along the optical
        axis, 0 where the sensor has no reading.
    """
    st = style or RenderStyle()
    h, w = camera.height, camera.width
    if st.consistent_scene and layout.seed is not None:
        app_seed = int(layout.seed)
        app = np.random.default_rng([app_seed, 0x5CE7E])
    else:
        app_seed = int(rng.integers(1 << 31))
        app = np.random.default_rng([app_seed, 0x5CE7E])

    # table, light direction, shadows
    kind = st.tables[int(app.integers(len(st.tables)))]
    table = table_texture(kind, app, h, w, st)
    az = float(app.uniform(0, 2 * np.pi))
    el = math.radians(float(app.uniform(*st.light_elevation_deg)))
    light_xy = -np.array([math.cos(az), math.sin(az)]) / math.tan(el)  # shadow shift per metre
    gain = light_gain_fast(app, h, w, st)
    shadow_strength = float(app.uniform(*st.shadow_strength))
    softness = float(app.uniform(*st.shadow_softness_px))
    # direction of the light in the image (for highlights): opposite to the shadows
    c0 = np.array([[0.6, 0.0, 0.0], [0.6 - light_xy[0], -light_xy[1], 0.0]])
    luv, _ = project(camera, c0)
    dl = luv[1] - luv[0]
    light_uv = dl / max(float(np.linalg.norm(dl)), 1e-9)
    layers, solids = scene_geometry(layout, camera)
    if st.shadows and layout.objects:
        sm = shadow_map(solids, camera, light_xy, softness)
        shade = 1.0 - np.float32(shadow_strength) * sm
        table *= cv2.merge([shade, shade, shade])
    rgb = cv2.convertScaleAbs(table)

    colours = [object_colour(o, app_seed, st.colour_jitter) for o in layout.objects]
    # one buffer of layer numbers gives the ideal depth and the object ids
    lbuf = np.zeros((h, w), np.uint16)
    for j, layer in enumerate(layers):
        obj = layout.objects[layer.index]
        draw_layer(lbuf, layer, j + 1)
        mat = material(obj, layer, colours[layer.index])
        if mat is None:
            continue
        colour, alpha, mstyle = mat
        if mstyle == "sphere":
            sphere(rgb, layer, colour, light_uv)
        elif alpha < 1.0:
            blend(rgb, layer, colour, alpha)
        else:
            draw_layer(rgb, layer, colour, cv2.LINE_AA)
        if obj.cls == BOTTLE and layer.kind == "top" and layer.part in ("body", "cap"):
            bottle_details(rgb, layer, light_uv, layer.part)

    depth_lut = np.array([0.0, *(la.depth for la in layers)], dtype=np.float32)
    id_lut = np.array([0, *(la.index % 255 + 1 for la in layers)], dtype=np.uint8)
    depth = np.take(depth_lut, lbuf)
    table_px = lbuf == 0
    depth[table_px] = table_depth_image(camera)[table_px]
    ids = np.take(id_lut, lbuf)

    # light, optics, sensor
    img: np.ndarray = rgb.astype(np.float32)
    img *= gain
    bs = float(rng.uniform(*st.blur_sigma))
    if bs > 0.05:
        k = 3 if bs < 0.8 else 2 * math.ceil(3 * bs) + 1
        img = cv2.GaussianBlur(img, (k, k), bs)
    if st.motion_blur_px[1] > 0:  # drawn only when asked, so other styles keep their streams
        img = motion_blur(img, float(rng.uniform(*st.motion_blur_px)), float(rng.uniform(0, np.pi)))
    ns = float(rng.uniform(*st.rgb_noise))
    if ns > 0:
        img = cv2.scaleAdd(normal_noise(rng, img.shape), ns, img)
    out = cv2.convertScaleAbs(cv2.max(img, 0.0))
    if st.jpeg_probability > 0 and rng.random() < st.jpeg_probability:
        q = int(rng.integers(st.jpeg_quality[0], st.jpeg_quality[1] + 1))
        bgr = cv2.cvtColor(out, cv2.COLOR_RGB2BGR)
        ok, enc = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
        if ok:
            dec = cv2.imdecode(enc, cv2.IMREAD_COLOR)
            if dec is not None:
                out = cv2.cvtColor(dec, cv2.COLOR_BGR2RGB)
    return out, simulate_depth(depth, ids, camera, rng, st)


def motion_blur(img: np.ndarray, length_px: float, angle: float) -> np.ndarray:
    """A linear motion blur of ``length_px`` pixels along ``angle`` (radians) of an image
    ``(H, W, C)`` float32."""
    if length_px < 1.0:
        return img
    k = 2 * math.ceil(length_px / 2) + 1
    kernel = np.zeros((k, k), np.float32)
    c = k // 2
    dx, dy = math.cos(angle) * length_px / 2, math.sin(angle) * length_px / 2
    cv2.line(kernel, (round(c - dx), round(c - dy)), (round(c + dx), round(c + dy)), 1.0, 1)
    kernel /= max(float(kernel.sum()), 1e-6)
    return cv2.filter2D(img, -1, kernel)
