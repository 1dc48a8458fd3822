"""Physical parameters of the bottle contents and of the (identical) bottle.

Every content of the paper's data set (12 classes) is one frozen :class:`ContentModel`. The
numbers drive the PhISEM-style collision model in :mod:`avgcli.drivers.sim.sound`
(Cook 1997, STK ``Shakers.cpp``): grain count, per-sample decays and resonances follow
STK's conventions, i.e. decays and pole radii are given **per sample at 44.1 kHz** and are
rescaled to the synthesis rate with :func:`rescale_decay` (``d ** (44100 / fs)``), so that
the time constants (and the resonance bandwidths in Hz) do not depend on the sample rate.

Liquids carry a :class:`LiquidModel` (van den Doel 2005 bubble population, Minnaert 1933
resonance). The pill bottle that holds everything is a :class:`BottleModel` shared by all.

The values are physically motivated estimates (grain sizes and masses of the real goods, the
acoustics of hard vs soft impacts), not measurements; docs/sim.md lists them with sources.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

ContentKind = Literal["granular", "liquid", "flake", "empty"]

#: Reference rate of STK's decay constants and pole radii, Hz.
REFERENCE_RATE = 44100

#: Minnaert constant for air bubbles, ``(1 / 2 pi) sqrt(3 gamma p0 / rho)``: gamma = 1.4,
#: p0 = 101325 Pa; ``f0 = c / r`` with r in metres.
GAMMA_AIR = 1.4
ATMOSPHERE_PA = 101325.0


def rescale_decay(decay: float | np.ndarray, sample_rate: int) -> float | np.ndarray:
    """Rescale a per-sample decay (or pole radius) given at 44.1 kHz to ``sample_rate``.

    Parameters
    ----------
    decay : float or np.ndarray
        Per-sample multiplier in (0, 1) at 44.1 kHz (STK convention).
    sample_rate : int
        Target sample rate, Hz.

    Returns
    -------
    float or np.ndarray
        ``decay ** (44100 / sample_rate)``: the same time constant at the new rate.
    """
    return decay ** (REFERENCE_RATE / sample_rate)


def minnaert_frequency(
    radius_m: float | np.ndarray, density_kg_m3: float = 1000.0
) -> float | np.ndarray:
    """Minnaert resonance of an air bubble in a liquid (Minnaert 1933).

    Parameters
    ----------
    radius_m : float or np.ndarray
        Bubble radius, m.
    density_kg_m3 : float
        Density of the liquid, kg/m^3 (water 1000, ethanol 789).

    Returns
    -------
    float or np.ndarray
        ``f0 = sqrt(3 gamma p0 / rho) / (2 pi r)``, Hz (about 3.26 / r in water).
    """
    return np.sqrt(3.0 * GAMMA_AIR * ATMOSPHERE_PA / density_kg_m3) / (2.0 * np.pi * radius_m)


def bubble_damping(radius_m: float | np.ndarray) -> float | np.ndarray:
    """Damping of a bubble's oscillation (van den Doel 2005).

    Parameters
    ----------
    radius_m : float or np.ndarray
        Bubble radius, m.

    Returns
    -------
    float or np.ndarray
        ``d = 0.13 / r + 0.0072 * r ** -1.5``, 1/s (r = 1 mm gives about 358 /s); the bubble
        rings as ``exp(-d t)``.
    """
    return 0.13 / radius_m + 0.0072 * radius_m**-1.5


@dataclass(frozen=True)
class LiquidModel:
    """Bubbles and slosh of a liquid content.

    Attributes
    ----------
    density_kg_m3 : float
        Liquid density, kg/m^3 (enters the Minnaert frequency).
    radius_mm : tuple[float, float]
        Smallest and largest entrained bubble radius, mm.
    radius_exponent : float
        Power-law exponent ``p(r) ~ r ** -radius_exponent`` of the radii (many small bubbles).
    bubble_rate : float
        Bubbles per second at full slosh energy and 50 % fill.
    bubble_gain : float
        Amplitude of a 1-mm bubble at full energy (amplitude grows linearly with r).
    pitch_rise : float
        van den Doel's xi: ``f(t) = f0 (1 + xi d t)`` as the bubble nears the surface.
    slosh_hz : tuple[float, ...]
        Centre frequencies of the low slosh noise, Hz.
    slosh_radius : float
        Pole radius of the slosh resonators at 44.1 kHz (broad, low Q).
    slosh_gain : float
        Level of the slosh noise at full energy.
    slosh_decay : float
        Per-sample decay at 44.1 kHz of the liquid's kinetic energy (it keeps moving).
    """

    density_kg_m3: float
    radius_mm: tuple[float, float]
    radius_exponent: float
    bubble_rate: float
    bubble_gain: float
    pitch_rise: float
    slosh_hz: tuple[float, ...]
    slosh_radius: float
    slosh_gain: float
    slosh_decay: float


@dataclass(frozen=True)
class ContentModel:
    """Physical parameters of one bottle content (PhISEM naming where it applies).

    Attributes
    ----------
    name : str
        Content key, e.g. ``"pill"``.
    kind : {"granular", "liquid", "flake", "empty"}
        Which sound model synthesises it.
    n_grains : int
        Number of objects (PhISEM ``nObjects``) at 50 % fill; scales linearly with the fill.
    grain_mass_g : float
        Mass of one object, g (sets the impact amplitude, ~ m ** 0.4).
    hardness : float
        0 (soft, dull) .. 1 (hard, bright): sets the impact bandwidth and, per take, the Q.
    resonances_hz : tuple[float, ...]
        Centre frequencies of the content's resonances, Hz.
    radii : tuple[float, ...]
        Pole radii of those resonances at 44.1 kHz (bandwidth ~ (1 - R) * 44100 / pi Hz).
    resonance_gains : tuple[float, ...]
        Relative gains of the resonances (each resonator has unit noise gain).
    sound_decay : float
        PhISEM ``soundDecay`` at 44.1 kHz: decay of the collision sound level per sample.
    system_decay : float
        PhISEM ``systemDecay`` at 44.1 kHz: decay of the shaking energy per sample.
    collision_rate : float
        Collisions per object per second at full system energy (PhISEM: nObjects/1024 per
        sample, i.e. ~43 /s per object at 44.1 kHz); smaller for large, slow objects.
    vary_factor : float
        Relative jitter of the resonances between collision groups (STK ``varyFactor``):
        irregular shapes ring at different pitches on every impact.
    direct_mix : float
        Share of the broadband impact click that bypasses the resonators.
    bottle_coupling : float
        How strongly the impacts excite the bottle's wall modes (heavy objects more).
    gain : float
        Level trim so that the contents' loudness ranks plausibly (calibrated, see docs).
    liquid : LiquidModel or None
        Bubble and slosh parameters for ``kind == "liquid"``.
    note : str
        One-line physical reason for the values.
    """

    name: str
    kind: ContentKind
    n_grains: int
    grain_mass_g: float
    hardness: float
    resonances_hz: tuple[float, ...]
    radii: tuple[float, ...]
    resonance_gains: tuple[float, ...]
    sound_decay: float
    system_decay: float
    collision_rate: float
    vary_factor: float
    direct_mix: float
    bottle_coupling: float
    gain: float
    liquid: LiquidModel | None = None
    note: str = ""

    def __post_init__(self) -> None:
        if not len(self.resonances_hz) == len(self.radii) == len(self.resonance_gains):
            raise ValueError(f"{self.name}: resonances, radii and gains differ in length")
        if self.kind == "liquid" and self.liquid is None:
            raise ValueError(f"{self.name}: a liquid needs a LiquidModel")


@dataclass(frozen=True)
class BottleModel:
    """The identical plastic (HDPE) pill bottle held by the five-finger hand.

    Attributes
    ----------
    modes_hz : tuple[float, ...]
        Wall/bottom/cap mode frequencies, Hz.
    radii : tuple[float, ...]
        Pole radii at 44.1 kHz of the free (ungripped) bottle.
    gains : tuple[float, ...]
        Relative mode gains.
    grip_damping : float
        Extra damping of the grasp: the decay rate ``1 - R`` is multiplied by
        ``1 + grip_damping`` (fingers on the wall shorten the ringing).
    hand_rate : float
        Grip micro-slips ("creaks") per second at full angular acceleration: what an empty
        bottle sounds like.
    hand_gain : float
        Amplitude of one grip micro-slip relative to a grain impact of gain 1.
    """

    modes_hz: tuple[float, ...] = (1250.0, 2400.0, 3650.0, 5100.0, 6600.0)
    radii: tuple[float, ...] = (0.9975, 0.9965, 0.995, 0.993, 0.99)
    gains: tuple[float, ...] = (1.0, 0.8, 0.6, 0.45, 0.3)
    grip_damping: float = 1.0
    hand_rate: float = 14.0
    hand_gain: float = 0.05


#: The one bottle model all contents share.
BOTTLE = BottleModel()

#: Ethanol (medical alcohol, ~75 % v/v): lighter than water, lower surface tension, so a
#: little higher Minnaert pitch and smaller entrained bubbles.
_ALCOHOL_LIQUID = LiquidModel(
    density_kg_m3=860.0,
    radius_mm=(0.5, 8.0),
    radius_exponent=2.2,
    bubble_rate=90.0,
    bubble_gain=1.0,
    pitch_rise=0.1,
    slosh_hz=(180.0, 420.0),
    slosh_radius=0.985,
    slosh_gain=0.25,
    slosh_decay=0.99985,
)


CONTENTS: dict[str, ContentModel] = {
    model.name: model
    for model in (
        # light hollow gelatin shells: many, light, mid-hard -> thin, mid-high clicks
        ContentModel(
            name="capsule", kind="granular", n_grains=60, grain_mass_g=0.3, hardness=0.55,
            resonances_hz=(1900.0, 3300.0, 5000.0), radii=(0.965, 0.955, 0.945),
            resonance_gains=(1.0, 0.8, 0.5), sound_decay=0.955, system_decay=0.998,
            collision_rate=35.0, vary_factor=0.08, direct_mix=0.25, bottle_coupling=0.5,
            gain=1.73, note="hollow gelatin shells: light, springy, mid-high clicks",
        ),
        # liquid: bubbles (Minnaert) entrained by sloshing, plus a low slosh and wall slaps
        ContentModel(
            name="alcohol", kind="liquid", n_grains=3, grain_mass_g=15.0, hardness=0.05,
            resonances_hz=(160.0, 330.0), radii=(0.995, 0.99), resonance_gains=(1.0, 0.6),
            sound_decay=0.995, system_decay=0.9996, collision_rate=4.0, vary_factor=0.1,
            direct_mix=0.1, bottle_coupling=0.6, gain=0.5, liquid=_ALCOHOL_LIQUID,
            note="liquid: bubble population (van den Doel) + low slosh noise + slaps",
        ),
        # few large, soft, wrinkled dried jujubes -> dull low knocks, long soft contact
        ContentModel(
            name="red_dates", kind="granular", n_grains=14, grain_mass_g=4.0, hardness=0.2,
            resonances_hz=(380.0, 820.0, 1500.0), radii=(0.975, 0.965, 0.95),
            resonance_gains=(1.0, 0.7, 0.4), sound_decay=0.985, system_decay=0.9965,
            collision_rate=9.0, vary_factor=0.12, direct_mix=0.2, bottle_coupling=0.9,
            gain=1.77, note="few large soft dried fruits: dull low knocks",
        ),
        # hard compressed flat discs -> bright clacks; edge/face landings vary the pitch
        ContentModel(
            name="tablet", kind="granular", n_grains=45, grain_mass_g=0.45, hardness=0.85,
            resonances_hz=(2500.0, 3900.0, 5700.0), radii=(0.982, 0.976, 0.97),
            resonance_gains=(1.0, 0.8, 0.6), sound_decay=0.95, system_decay=0.9975,
            collision_rate=28.0, vary_factor=0.1, direct_mix=0.3, bottle_coupling=0.6,
            gain=2.21, note="hard flat discs: bright clacks, slide on their faces",
        ),
        # dried woody fruit slices -> hollow woody 'tok', mid frequencies
        ContentModel(
            name="hawthorn", kind="granular", n_grains=40, grain_mass_g=0.35, hardness=0.6,
            resonances_hz=(1100.0, 2100.0, 3600.0), radii=(0.97, 0.96, 0.95),
            resonance_gains=(1.0, 0.8, 0.5), sound_decay=0.96, system_decay=0.9975,
            collision_rate=25.0, vary_factor=0.12, direct_mix=0.25, bottle_coupling=0.6,
            gain=1.77, note="dried woody slices: mid 'tok' of light wood",
        ),
        # many small hard round coated pills -> bright dense rattle, high Q
        ContentModel(
            name="pill", kind="granular", n_grains=120, grain_mass_g=0.12, hardness=0.9,
            resonances_hz=(3300.0, 5100.0, 6800.0), radii=(0.98, 0.975, 0.97),
            resonance_gains=(0.8, 1.0, 0.7), sound_decay=0.95, system_decay=0.998,
            collision_rate=40.0, vary_factor=0.06, direct_mix=0.35, bottle_coupling=0.45,
            gain=1.7, note="many small hard round pills: bright rattle",
        ),
        # very many tiny hard seeds -> sandy hiss (broad, low-Q, like STK sandpaper/cabasa)
        ContentModel(
            name="semen_cassiae", kind="granular", n_grains=1500, grain_mass_g=0.025,
            hardness=0.8, resonances_hz=(3800.0, 5800.0), radii=(0.75, 0.65),
            resonance_gains=(1.0, 0.8), sound_decay=0.96, system_decay=0.9985,
            collision_rate=22.0, vary_factor=0.15, direct_mix=0.5, bottle_coupling=0.2,
            gain=0.35, note="very many tiny hard seeds: sandy hiss",
        ),
        # hard, heavy, irregular shell fragments -> sharp clatter, strongly varying pitch
        ContentModel(
            name="oyster", kind="granular", n_grains=28, grain_mass_g=1.2, hardness=0.95,
            resonances_hz=(1700.0, 3400.0, 5300.0), radii=(0.975, 0.97, 0.96),
            resonance_gains=(1.0, 0.9, 0.7), sound_decay=0.945, system_decay=0.997,
            collision_rate=18.0, vary_factor=0.22, direct_mix=0.4, bottle_coupling=0.8,
            gain=2.76, note="hard irregular calcite fragments: sharp, irregular clatter",
        ),
        # few large wax-shelled honey pills -> dull knocks, a little hollow ring of the shell
        ContentModel(
            name="wax_pill", kind="granular", n_grains=10, grain_mass_g=5.0, hardness=0.3,
            resonances_hz=(520.0, 1150.0, 2100.0), radii=(0.98, 0.97, 0.96),
            resonance_gains=(1.0, 0.7, 0.4), sound_decay=0.98, system_decay=0.9965,
            collision_rate=8.0, vary_factor=0.06, direct_mix=0.2, bottle_coupling=0.9,
            gain=1.99, note="few large waxy spheres: dull knocks, slight hollow ring",
        ),
        # very light, crisp chitin flakes -> quiet, broad crackling rustle
        ContentModel(
            name="cicada_slough", kind="flake", n_grains=35, grain_mass_g=0.06, hardness=0.35,
            resonances_hz=(2200.0, 4800.0), radii=(0.6, 0.5), resonance_gains=(1.0, 0.8),
            sound_decay=0.9, system_decay=0.998, collision_rate=90.0, vary_factor=0.3,
            direct_mix=0.6, bottle_coupling=0.05, gain=0.65,
            note="very light crisp flakes: very quiet crackle/rustle",
        ),
        # fine, fairly soft granules (granulated extract) -> soft fine hiss, lower than seeds
        ContentModel(
            name="particle", kind="granular", n_grains=5000, grain_mass_g=0.004, hardness=0.5,
            resonances_hz=(2800.0, 5000.0), radii=(0.7, 0.6), resonance_gains=(1.0, 0.7),
            sound_decay=0.965, system_decay=0.999, collision_rate=12.0, vary_factor=0.15,
            direct_mix=0.5, bottle_coupling=0.15, gain=0.41,
            note="fine soft granules: soft, fine hiss",
        ),
        # nothing inside: only the bottle's own modes from grip micro-slips (+ ego-noise)
        ContentModel(
            name="empty", kind="empty", n_grains=0, grain_mass_g=0.0, hardness=0.5,
            resonances_hz=(), radii=(), resonance_gains=(), sound_decay=0.95,
            system_decay=0.998, collision_rate=0.0, vary_factor=0.0, direct_mix=0.2,
            bottle_coupling=1.0, gain=1.0, note="empty: bottle modes from the grip only",
        ),
    )
}
