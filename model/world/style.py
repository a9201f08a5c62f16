"""How a sample looks: light, material colours, fog, exposure and sensor noise.

``sample_style`` draws one per scene (day, overcast or dusk, each jittered), so a model has to
learn geometry rather than memorise pixel values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Rgb = tuple[float, float, float]
TEXTURE_TILES = 16  # distinct ground texture tiles; a per-style rotation and shift give the rest
# Looks: sky top, sky horizon, sun elevation range [rad], sun colour, sun intensity range,
# ambient, fog distance range [m], exposure range.
_LOOKS = {
    "day": ((0.22, 0.42, 0.8), (0.68, 0.78, 0.9), (0.4, 1.2), (1.0, 0.97, 0.9), (0.55, 0.8),
            (0.42, 0.45, 0.5), (250, 700), (0.9, 1.1)),
    "overcast": ((0.6, 0.62, 0.66), (0.69, 0.69, 0.7), (0.5, 1.2), (1.0, 1.0, 1.0), (0.08, 0.25),
                 (0.72, 0.74, 0.78), (120, 350), (0.95, 1.15)),
    "dusk": ((0.12, 0.16, 0.38), (0.95, 0.58, 0.35), (0.04, 0.25), (1.0, 0.65, 0.38), (0.45, 0.7),
             (0.33, 0.31, 0.38), (180, 500), (1.1, 1.4)),
}  # fmt: skip


@dataclass(frozen=True)
class Style:
    """Lighting, materials and sensor of one sample. Colours are RGB in [0, 1]."""

    sky_top: Rgb
    sky_horizon: Rgb
    sun_dir: tuple[float, float, float]  # unit vector towards the sun, WORLD frame (z up)
    sun_color: Rgb
    sun_intensity: float
    ambient: Rgb  # light from the sky dome, added to every surface
    asphalt: Rgb
    sidewalk: Rgb
    curb: Rgb
    grass: Rgb  # offroad is a world-anchored mix of grass and dirt
    dirt: Rgb
    white_paint: Rgb
    yellow_paint: Rgb
    paint_wear: float  # 0 = fresh lines .. 0.5 = much of the paint worn away in patches
    texture: float  # strength of the ground's patches
    texture_seed: int  # which texture tile, 0 .. _TILES - 1
    texture_shift: tuple[float, float, float]  # (dx, dy [m], angle [rad]) of the tile on the world
    fog_distance: float  # m, fog reaches 1 - 1/e of the horizon colour at this distance
    exposure: float
    camera_gain: tuple[Rgb, ...]  # per camera, in rig order: exposure and white-balance jitter
    vignette: float  # darkening at the image corners, 0 = none
    noise_sigma: float  # sensor noise (uniform, this standard deviation), in units of full scale


def _jitter(rng: np.random.Generator, rgb: Rgb, amount: float) -> Rgb:
    c = np.asarray(rgb) * rng.uniform(1 - amount, 1 + amount) + rng.normal(0, amount / 3, 3)
    return tuple(float(v) for v in np.clip(c, 0.0, 1.0))


def sample_style(rng: np.random.Generator) -> Style:
    """Draw a plausible style: clear day (55 %), overcast (25 %) or dusk (20 %), each jittered."""
    look = ("day", "overcast", "dusk")[rng.choice(3, p=[0.55, 0.25, 0.2])]
    sky_top, sky_hor, elev, sun_c, sun_i, ambient, fog, exposure = _LOOKS[look]
    if look == "overcast":  # grey skies range from bright to leaden
        g = rng.uniform(0.8, 1.15)
        sky_top, sky_hor = tuple(g * v for v in sky_top), tuple(g * v for v in sky_hor)
    elev, sun_i, fog, exposure = (rng.uniform(*r) for r in (elev, sun_i, fog, exposure))
    azimuth = rng.uniform(-np.pi, np.pi)
    sun = (np.cos(elev) * np.cos(azimuth), np.cos(elev) * np.sin(azimuth), np.sin(elev))
    grey = rng.uniform(0.22, 0.4)  # asphalt ranges from fresh black-ish to sun-bleached grey
    return Style(
        sky_top=_jitter(rng, sky_top, 0.08),
        sky_horizon=_jitter(rng, sky_hor, 0.06),
        sun_dir=tuple(float(v) for v in sun),
        sun_color=sun_c,
        sun_intensity=float(sun_i),
        ambient=_jitter(rng, ambient, 0.05),
        asphalt=_jitter(rng, (grey, grey, grey * 1.03), 0.05),
        sidewalk=_jitter(rng, (0.62, 0.6, 0.57), 0.08),
        curb=_jitter(rng, (0.75, 0.74, 0.72), 0.06),
        grass=_jitter(rng, (0.25, 0.42, 0.16), 0.15),
        dirt=_jitter(rng, (0.45, 0.37, 0.26), 0.06),
        white_paint=_jitter(rng, (0.92, 0.92, 0.9), 0.05),
        yellow_paint=_jitter(rng, (0.9, 0.72, 0.12), 0.06),
        paint_wear=float(rng.uniform(0.0, 0.45)),
        texture=float(rng.uniform(0.5, 1.2)),
        texture_seed=int(rng.integers(TEXTURE_TILES)),
        texture_shift=(float(rng.uniform(0, 100)), float(rng.uniform(0, 100)), float(rng.uniform(0, 6.3))),
        fog_distance=float(fog),
        exposure=float(exposure),
        camera_gain=tuple(
            tuple(float(v) for v in rng.uniform(0.96, 1.04) * rng.uniform(0.97, 1.03, 3)) for _ in range(6)
        ),
        vignette=float(rng.uniform(0.0, 0.3)),
        noise_sigma=float(rng.uniform(0.005, 0.025)),
    )
