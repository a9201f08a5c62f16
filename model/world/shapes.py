"""Class-distinct agent shapes built from boxes ("parts") that the renderer ray-casts.

A part is a box aligned with its agent's axes. ``agent_parts`` returns rows
``(x, y, z_bottom, l, w, h, r, g, b)`` in the agent's own frame: x forward, y left, z up, origin
at the centre of the agent's bounding box on the ground; (x, y) is the part's centre, z_bottom
its lowest point, (l, w, h) its extent along x, y, z and (r, g, b) its colour in [0, 1]. Every
part lies inside the agent's length x width x height box, so the labels (the bounding boxes)
agree with the pixels. Silhouettes differ by class on purpose: a detector has to learn shape,
not just the size of a blob.
"""

from __future__ import annotations

import numpy as np

from model.world.classes import BARRIER, BUS, CAR, CYCLIST, PEDESTRIAN, TRUCK

# Realistic paint: most cars are white, grey, black or silver, a few are coloured.
_CAR_PAINT = np.array(
    [
        [0.92, 0.92, 0.90], [0.85, 0.86, 0.87], [0.55, 0.56, 0.58], [0.30, 0.31, 0.33],
        [0.08, 0.08, 0.09], [0.62, 0.08, 0.08], [0.10, 0.20, 0.45], [0.18, 0.35, 0.22],
        [0.75, 0.72, 0.62], [0.85, 0.55, 0.12], [0.35, 0.55, 0.75], [0.45, 0.10, 0.20],
    ]
)  # fmt: skip
_TRUCK_CAB = np.array([[0.85, 0.85, 0.83], [0.70, 0.10, 0.08], [0.10, 0.25, 0.55], [0.90, 0.75, 0.10]])
_TRUCK_BOX = np.array([[0.90, 0.90, 0.88], [0.62, 0.63, 0.65], [0.45, 0.30, 0.18], [0.15, 0.35, 0.25]])
_BUS_PAINT = np.array([[0.95, 0.78, 0.10], [0.80, 0.12, 0.10], [0.15, 0.45, 0.70], [0.92, 0.92, 0.90]])
_CLOTHES = np.array(
    [
        [0.10, 0.10, 0.12], [0.20, 0.25, 0.45], [0.55, 0.10, 0.10], [0.80, 0.80, 0.78],
        [0.35, 0.30, 0.25], [0.15, 0.40, 0.20], [0.85, 0.60, 0.15], [0.45, 0.45, 0.48],
    ]
)  # fmt: skip
_SKIN = np.array([[0.95, 0.80, 0.68], [0.80, 0.60, 0.45], [0.55, 0.38, 0.26], [0.35, 0.24, 0.16]])
_BIKE = np.array([[0.80, 0.10, 0.10], [0.10, 0.30, 0.70], [0.15, 0.15, 0.15], [0.85, 0.85, 0.85]])
_GLASS = (0.10, 0.13, 0.17)
_TYRE = (0.05, 0.05, 0.05)
_HEAD_LIGHT = (0.95, 0.93, 0.80)
_TAIL_LIGHT = (0.75, 0.05, 0.05)
_ORANGE, _WHITE, _CONCRETE = (0.95, 0.40, 0.05), (0.95, 0.95, 0.93), (0.60, 0.60, 0.58)


def _pick(rng: np.random.Generator, palette: np.ndarray) -> tuple[float, float, float]:
    """A palette colour with a little per-agent jitter, so two cars are rarely identical."""
    c = palette[rng.integers(len(palette))] * rng.uniform(0.9, 1.1)
    return tuple(np.clip(c, 0.0, 1.0))


def _wheels(length: float, width: float, radius: float, inset: float) -> list[tuple]:
    """Four tyres at the corners, flush with the sides; ``inset`` is their centre's gap to the ends."""
    tw = min(0.25, 0.15 * width)
    rows = []
    for x in (length / 2 - inset, -length / 2 + inset):
        for side in (1.0, -1.0):
            rows.append((x, side * (width - tw) / 2, 0.0, 2 * radius, tw, 2 * radius, *_TYRE))
    return rows


def _car(length, width, height, rng) -> list[tuple]:
    paint = _pick(rng, _CAR_PAINT)
    clearance, body_h = 0.18, 0.52 * height
    cab_l, cab_w = 0.52 * length, 0.86 * width
    cab_x = -0.06 * length  # cabins sit a little behind the middle: long bonnet, short boot
    roof = 0.06
    end = 0.03  # lamps protrude this far beyond the body, still inside the bounding box
    rows = [
        (0.0, 0.0, clearance, length - 2 * end, 0.96 * width, body_h - clearance, *paint),
        (cab_x, 0.0, body_h, cab_l, cab_w, height - body_h - roof, *_GLASS),
        (cab_x, 0.0, height - roof, 0.92 * cab_l, 0.95 * cab_w, roof, *paint),
    ]
    rows += _wheels(length - 2 * end, width, 0.32, 0.2 * length)
    lamp_z, lamp_h, lamp_w = body_h - 0.22, 0.12, 0.22 * width
    for side in (1.0, -1.0):
        y = side * (0.96 * width / 2 - lamp_w / 2 - 0.02)
        rows.append((length / 2 - end, y, lamp_z, 2 * end, lamp_w, lamp_h, *_HEAD_LIGHT))
        rows.append((-length / 2 + end, y, lamp_z, 2 * end, lamp_w, lamp_h, *_TAIL_LIGHT))
    return rows


def _truck(length, width, height, rng) -> list[tuple]:
    cab, cargo = _pick(rng, _TRUCK_CAB), _pick(rng, _TRUCK_BOX)
    cab_l = min(2.2, 0.3 * length)
    cab_h, gap = 0.72 * height, 0.2
    cargo_l = length - cab_l - gap
    chassis = 0.45
    rows = [
        (length / 2 - cab_l / 2, 0.0, chassis, cab_l, 0.96 * width, cab_h - chassis, *cab),
        # The windscreen: a thin dark slab on the cab's front face, upper part.
        (length / 2 - 0.02, 0.0, 0.55 * cab_h, 0.04, 0.85 * width, 0.38 * cab_h, *_GLASS),
        (-length / 2 + cargo_l / 2, 0.0, chassis + 0.35, cargo_l, width, height - chassis - 0.35, *cargo),
        (0.0, 0.0, chassis, length - 0.1, 0.6 * width, 0.35, 0.12, 0.12, 0.12),  # chassis rail
    ]
    rows += _wheels(length, width, 0.48, 0.12 * length)
    return rows


def _bus(length, width, height, rng) -> list[tuple]:
    paint = _pick(rng, _BUS_PAINT)
    clearance = 0.3
    rows = [
        (0.0, 0.0, clearance, length - 0.04, width - 0.04, height - clearance, *paint),
        # The window band is 2 cm proud of the body on every side, so it reads as a dark stripe
        # around the bus; it stops short of the rear so the back panel shows the paint.
        (0.1, 0.0, 0.48 * height, length - 0.2, width, 0.34 * height, *_GLASS),
    ]
    rows += _wheels(length - 0.04, width, 0.5, 0.2 * length)
    return rows


def _pedestrian(length, width, height, rng) -> list[tuple]:
    top, legs, skin = _pick(rng, _CLOTHES), _pick(rng, _CLOTHES), _pick(rng, _SKIN)
    leg_h, torso_h, head_h = 0.47 * height, 0.36 * height, 0.13 * height
    neck = height - leg_h - torso_h - head_h
    tw, tl = 0.8 * width, 0.5 * length
    rows = [
        (0.0, 0.2 * tw, 0.0, 0.45 * tl, 0.35 * tw, leg_h, *legs),
        (0.0, -0.2 * tw, 0.0, 0.45 * tl, 0.35 * tw, leg_h, *legs),
        (0.0, 0.0, leg_h, tl, tw, torso_h, *top),
        (0.0, 0.0, leg_h + torso_h + neck, 0.55 * tl, 0.3 * tw, head_h, *skin),
    ]
    # Arms swing: one forward, one back, a cheap cue for the walking direction.
    swing = rng.uniform(0.0, 0.15) * length
    for side, dx in ((1.0, swing), (-1.0, -swing)):
        rows.append(
            (dx, side * (width / 2 - 0.05), leg_h + 0.1 * torso_h, 0.3 * tl, 0.1, 0.8 * torso_h, *top)
        )
    return rows


def _cyclist(length, width, height, rng) -> list[tuple]:
    bike, top, skin = _pick(rng, _BIKE), _pick(rng, _CLOTHES), _pick(rng, _SKIN)
    wheel = min(0.68, 0.4 * length)
    seat_z, head_h = 0.52 * height, 0.13 * height
    torso_h = height - head_h - 0.03 - seat_z  # 3 cm of neck
    rows = [
        (length / 2 - wheel / 2, 0.0, 0.0, wheel, 0.06, wheel, *_TYRE),
        (-length / 2 + wheel / 2, 0.0, 0.0, wheel, 0.06, wheel, *_TYRE),
        (0.0, 0.0, 0.5 * wheel, length - 0.8 * wheel, 0.07, 0.12, *bike),  # top tube
        (length / 2 - 0.55 * wheel, 0.0, 0.5 * wheel, 0.06, 0.07, 0.55 * wheel, *bike),  # fork, stem
        (length / 2 - 0.6 * wheel, 0.0, 1.02 * wheel, 0.08, 0.85 * width, 0.05, *_TYRE),  # handlebar
        (-0.05 * length, 0.0, 0.35 * wheel, 0.22, 0.5 * width, seat_z - 0.35 * wheel, *top),  # legs
        # The rider leans forward over the bars.
        (0.02 * length, 0.0, seat_z, 0.28, 0.75 * width, torso_h, *top),
        (0.1 * length, 0.0, seat_z + torso_h + 0.03, 0.2, 0.3 * width, head_h, *skin),
    ]
    return rows


def _barrier(length, width, height, rng) -> list[tuple]:
    stripes = int(rng.integers(4, 8))
    base_h = 0.35 * height
    rows = [(0.0, 0.0, 0.0, length, width, base_h, *_CONCRETE)]
    sl = length / stripes
    for k in range(stripes):
        colour = _ORANGE if k % 2 == 0 else _WHITE
        x = -length / 2 + (k + 0.5) * sl
        rows.append((x, 0.0, base_h, sl, 0.9 * width, height - base_h, *colour))
    return rows


_BUILDERS = {
    CAR: _car,
    TRUCK: _truck,
    BUS: _bus,
    PEDESTRIAN: _pedestrian,
    CYCLIST: _cyclist,
    BARRIER: _barrier,
}


def agent_parts(cls: int, length: float, width: float, height: float, rng: np.random.Generator) -> np.ndarray:
    """Parts of one agent of class ``cls`` (see ``classes.AGENT_CLASSES``), float64 [P, 9].

    Rows are (x, y, z_bottom, l, w, h, r, g, b) in the agent frame; the result is a function of
    the arguments and the rng's state only.
    """
    if cls not in _BUILDERS:
        raise ValueError(f"unknown agent class {cls}")
    parts = np.asarray(_BUILDERS[cls](float(length), float(width), float(height), rng), dtype=np.float64)
    # Clip every part into the bounding box: cheap insurance against odd size combinations.
    lo = np.maximum(parts[:, :2] - parts[:, 3:5] / 2, -np.array([length, width]) / 2)
    hi = np.minimum(parts[:, :2] + parts[:, 3:5] / 2, np.array([length, width]) / 2)
    z0 = np.clip(parts[:, 2], 0.0, height)
    z1 = np.clip(parts[:, 2] + parts[:, 5], 0.0, height)
    parts[:, :2], parts[:, 3:5] = (lo + hi) / 2, np.maximum(hi - lo, 0.0)
    parts[:, 2], parts[:, 5] = z0, z1 - z0
    parts[:, 6:9] = np.clip(parts[:, 6:9], 0.0, 1.0)
    return parts


def transform_parts(parts: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """Place an agent's parts [P, 9] at (x, y) with heading ``yaw``: float64 [P, 10].

    Rows become (cx, cy, z_bottom, l, w, h, yaw, r, g, b): part centres in the outer frame (the
    one ``x``, ``y``, ``yaw`` are expressed in), every part sharing the agent's yaw.
    """
    parts = np.asarray(parts, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((len(parts), 10))
    out[:, 0] = x + c * parts[:, 0] - s * parts[:, 1]
    out[:, 1] = y + s * parts[:, 0] + c * parts[:, 1]
    out[:, 2:6] = parts[:, 2:6]
    out[:, 6] = yaw
    out[:, 7:10] = parts[:, 6:9]
    return out


def part_corners(parts: np.ndarray, grow: np.ndarray | float = 0.0, flat: bool = False) -> np.ndarray:
    """Corners of placed parts [P, 10] (as from ``transform_parts``): [P, 8, 3], bottom four
    then top four, or only the four ground-level corners [P, 4, 3] if ``flat``; ``grow`` [P]
    or scalar widens the footprint on every side."""
    c, s = np.cos(parts[:, 6])[:, None], np.sin(parts[:, 6])[:, None]
    hx, hy = (parts[:, 3] / 2 + grow)[:, None], (parts[:, 4] / 2 + grow)[:, None]
    lx, ly = hx * np.array([1, 1, -1, -1]), hy * np.array([1, -1, -1, 1])
    x, y = parts[:, :1] + c * lx - s * ly, parts[:, 1:2] + s * lx + c * ly
    if flat:
        return np.stack([x, y, np.zeros_like(x)], axis=-1)
    z0 = np.broadcast_to(parts[:, 2:3], x.shape)
    z1 = z0 + parts[:, 5:6]
    return np.concatenate([np.stack([x, y, z0], -1), np.stack([x, y, z1], -1)], axis=1)
