"""Class vocabularies of DESIGN §3, shared by every part of the project."""

from __future__ import annotations

COMMANDS: tuple[str, ...] = ("right", "left", "straight")  # index order as in VAD
RIGHT, LEFT, STRAIGHT = range(3)

MAP_CLASSES: tuple[str, ...] = ("divider", "ped_crossing", "boundary")
DIVIDER, PED_CROSSING, BOUNDARY = range(3)

AGENT_CLASSES: tuple[str, ...] = ("car", "truck", "bus", "pedestrian", "cyclist", "barrier")
CAR, TRUCK, BUS, PEDESTRIAN, CYCLIST, BARRIER = range(6)

# (length, width, height) ranges in metres, per agent class: (low, high) for each.
AGENT_SIZES: dict[int, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    CAR: ((3.9, 4.9), (1.7, 2.0), (1.4, 1.8)),
    TRUCK: ((6.0, 9.0), (2.3, 2.6), (2.8, 3.6)),
    BUS: ((10.0, 12.5), (2.5, 2.6), (3.0, 3.4)),
    PEDESTRIAN: ((0.5, 0.8), (0.5, 0.7), (1.55, 1.9)),
    CYCLIST: ((1.6, 1.9), (0.6, 0.8), (1.6, 1.8)),
    BARRIER: ((1.6, 2.4), (0.4, 0.6), (0.9, 1.1)),
}

SCENARIOS: tuple[str, ...] = (
    "cruise",
    "follow",
    "lead_braking",
    "pedestrian_crossing",
    "turning",
    "overtake",
    "resume_from_stop",
    "three_point_turn",
)
# Tags that mark evaluation splits (DESIGN §3); a sample carries any number of them.
TAGS: tuple[str, ...] = ("turning", "three_point_turn", "resume_from_stop", "overtake")
ZERO_SHOT: tuple[str, ...] = ("three_point_turn",)  # tags whose scenario training never holds

EGO_LENGTH, EGO_WIDTH = 4.084, 1.85  # m, the nuScenes ego box used by the collision metric
EGO_REAR_OVERHANG = 0.9  # m, rear axle (ego origin) to the rear bumper
EGO_WHEELBASE = 2.6  # m
EGO_HEIGHT = 1.6  # m
