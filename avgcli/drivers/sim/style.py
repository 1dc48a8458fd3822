"""How a simulated scene looks: the render style's knobs and the colour names.

:class:`RenderStyle` holds every realism knob of :func:`avgcli.drivers.sim.render.render`
(ranges ``(low, high)`` drawn uniformly per scene); :func:`colour_rgb` maps the manifest's
colour words to RGB.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

TABLES = ("wood", "cloth", "laminate")
#: Tables that only the shifted test style draws (never seen in training).
SHIFT_TABLES = ("tile", "slate")
#: Extra tables of the randomised training style (never drawn by default or shifted scenes).
RANDOM_TABLES = ("painted", "cork")


@dataclass(frozen=True)
class RenderStyle:
    """Rendering knobs. Ranges ``(low, high)`` are drawn uniformly per scene.

    Attributes:
        tables: table kinds to draw from (``"wood"``, ``"cloth"``, ``"laminate"``).
        texture: strength of the table texture (0 = flat colour).
        table_colour: fixed table RGB (0-255) instead of a random one per kind.
        brightness: global gain.
        colour_temperature: up to this relative red/blue shift (warm or cool light).
        gradient: up to this relative brightness change across the image.
        spotlight: up to this extra relative brightness at a soft spot.
        shadows: cast and contact shadows on the table.
        shadow_strength: darkening in the umbra (0-1).
        shadow_softness_px: Gaussian sigma of the penumbra, pixels.
        light_elevation_deg: elevation of the (directional) light; low = long shadows.
        colour_jitter: per-object relative colour variation of landmarks and clutter.
        blur_sigma: optical blur, pixels (0 = none).
        rgb_noise: Gaussian noise sigma, 8-bit levels.
        jpeg_probability: chance of JPEG artefacts per image.
        jpeg_quality: JPEG quality range when applied.
        depth_noise: ``(a, b)`` of ``sigma = a + b (z - 0.4)^2`` metres (Kinect v1).
        depth_quantum: depth step, metres (0 = continuous).
        depth_edge_threshold: a depth jump this large (metres, 3x3) is an edge.
        depth_edge_holes: chance that an edge pixel has no reading.
        depth_speckle: chance that any pixel has no reading.
        consistent_scene: draw the table and light from ``layout.seed`` when it is set.
        motion_blur_px: length of a linear motion blur in a random direction, pixels (0 =
            none; the camera or the table shaking during the exposure).
        camera_tilt_deg: the capturing camera's rotation away from its calibrated pose, degrees
            (applied by the simulator driver; boxes follow the real, shifted camera).
        camera_shift_m: the capturing camera's offset from its calibrated position, metres.
        distractors: how many bottle look-alikes stand near the bottles.
        distractor_kind: which look-alike: ``"can"`` (drinks cans, the shifted test style's)
            or ``"jar"`` (squat lidded jars, the randomised training style's).
        min_bottle_visible: the least visible fraction a bottle may keep (neighbours and
            look-alikes may hide the rest); None keeps the sampler's default, 0.85.
    """

    tables: tuple[str, ...] = TABLES
    texture: float = 1.0
    table_colour: tuple[float, float, float] | None = None
    brightness: tuple[float, float] = (0.8, 1.12)
    colour_temperature: float = 0.07
    gradient: float = 0.2
    spotlight: float = 0.22
    shadows: bool = True
    shadow_strength: tuple[float, float] = (0.22, 0.45)
    shadow_softness_px: tuple[float, float] = (1.8, 4.0)
    light_elevation_deg: tuple[float, float] = (52.0, 80.0)
    colour_jitter: float = 0.06
    blur_sigma: tuple[float, float] = (0.0, 0.65)
    rgb_noise: tuple[float, float] = (1.0, 4.0)
    jpeg_probability: float = 0.25
    jpeg_quality: tuple[int, int] = (70, 95)
    depth_noise: tuple[float, float] = (0.0012, 0.0019)
    depth_quantum: float = 0.001
    depth_edge_threshold: float = 0.008
    depth_edge_holes: float = 0.45
    depth_speckle: float = 0.002
    consistent_scene: bool = True
    motion_blur_px: tuple[float, float] = (0.0, 0.0)
    camera_tilt_deg: tuple[float, float] = (0.0, 0.0)
    camera_shift_m: tuple[float, float] = (0.0, 0.0)
    distractors: tuple[int, int] = (0, 0)
    distractor_kind: str = "can"
    min_bottle_visible: float | None = None

    @classmethod
    def clean(cls) -> RenderStyle:
        """No texture, neutral light, no shadows, no noise: exact colours and depths."""
        return cls(
            tables=("laminate",), texture=0.0, table_colour=(200.0, 200.0, 196.0),
            brightness=(1.0, 1.0), colour_temperature=0.0, gradient=0.0, spotlight=0.0,
            shadows=False, colour_jitter=0.0, blur_sigma=(0.0, 0.0), rgb_noise=(0.0, 0.0),
            jpeg_probability=0.0, depth_noise=(0.0, 0.0), depth_quantum=0.0,
            depth_edge_holes=0.0, depth_speckle=0.0,
        )

    @classmethod
    def shift(cls) -> RenderStyle:
        """Test scenes beyond anything the default style trains on (docs/sim.md, "Vision under
        a domain shift"): tile and slate tables, harsher and more colourful light, stronger
        blur plus motion blur, heavier sensor noise and JPEG, a camera 1-3 degrees and
        0.5-2 cm off its calibrated pose, and 1-3 drinks cans standing close to the bottles."""
        return cls(
            tables=SHIFT_TABLES,
            brightness=(0.55, 1.4),
            colour_temperature=0.16,
            gradient=0.45,
            spotlight=0.5,
            shadow_strength=(0.3, 0.6),
            light_elevation_deg=(30.0, 85.0),
            blur_sigma=(0.4, 1.1),
            motion_blur_px=(2.0, 6.0),
            rgb_noise=(3.0, 7.0),
            jpeg_probability=0.6,
            jpeg_quality=(45, 80),
            camera_tilt_deg=(1.0, 3.0),
            camera_shift_m=(0.005, 0.02),
            distractors=(1, 3),
            distractor_kind="can",
            min_bottle_visible=0.6,
        )

    @classmethod
    def randomised(cls) -> RenderStyle:
        """Training scenes with the looks varied more widely than the default (domain
        randomisation), but never as far as :meth:`shift` and with none of its new things
        (no tile or slate table, no drinks cans): the three default tables plus painted and
        cork ones, 0-2 lidded jars beside the bottles (look-alikes that are not bottles, and
        not the shift's cans), bottles at least 75 % visible. Light ×0.65–1.3, stronger colour
        casts and gradients, blur to 0.9 px, motion blur to 3 px, noise to 5 levels, JPEG in
        40 % of the images, the camera up to 1.5° and 1 cm off its calibrated pose."""
        return cls(
            tables=TABLES + RANDOM_TABLES,
            brightness=(0.65, 1.3),
            colour_temperature=0.12,
            gradient=0.35,
            spotlight=0.38,
            shadow_strength=(0.2, 0.55),
            light_elevation_deg=(40.0, 85.0),
            blur_sigma=(0.0, 0.9),
            motion_blur_px=(0.0, 3.0),
            rgb_noise=(1.0, 5.0),
            jpeg_probability=0.4,
            jpeg_quality=(55, 95),
            camera_tilt_deg=(0.0, 1.5),
            camera_shift_m=(0.0, 0.01),
            distractors=(0, 2),
            distractor_kind="jar",
            min_bottle_visible=0.75,
        )

    def with_(self, **changes: object) -> RenderStyle:
        """A copy with some knobs changed."""
        return replace(self, **changes)  # type: ignore[arg-type]


# --- colours -------------------------------------------------------------------------------
_NAMED: dict[str, tuple[int, int, int]] = {
    # bowl colours: saturated, unmistakable
    "red": (205, 32, 32),
    "green": (38, 160, 62),
    "blue": (34, 80, 205),
    "yellow": (242, 206, 30),
    "purple": (128, 55, 170),
    "orange": (246, 122, 22),
    # others
    "white": (236, 236, 232),
    "black": (38, 38, 42),
    "grey": (128, 130, 134),
    "silver": (182, 186, 192),
    "brown": (184, 138, 88),
    "beige": (212, 190, 148),
    "clear": (222, 224, 214),
    "navy": (30, 42, 100),
    "darkgreen": (30, 92, 50),
    "teal": (24, 128, 130),
    "maroon": (120, 28, 40),
    "pink": (236, 130, 170),
}


def colour_rgb(name: str | None, default: tuple[int, int, int] = (150, 150, 150)) -> np.ndarray:
    """RGB (0-255, float64 ``(3,)``) of a colour name; unknown names via matplotlib."""
    if name is None:
        return np.array(default, dtype=np.float64)
    key = name.lower().replace(" ", "")
    if key in _NAMED:
        return np.array(_NAMED[key], dtype=np.float64)
    try:
        from matplotlib.colors import to_rgb

        return np.array(to_rgb(key), dtype=np.float64) * 255.0
    except (ValueError, ImportError):
        return np.array(default, dtype=np.float64)


