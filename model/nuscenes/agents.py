"""Agent labels of a nuScenes sample: its annotations in the sample's ego frame (DESIGN §3).

Boxes are (x, y, z, length, width, height, yaw) of the box centre; nuScenes' ``size`` is
(width, length, height). Velocities are the devkit's (``box_velocity``: the centre's motion
between the neighbouring annotations); futures follow the instance's ``next`` chain, one
annotation a sample, and stop where the instance is not annotated in the next sample.
"""

from __future__ import annotations

import numpy as np

from model.nuscenes.frames import EgoFrame, wrap, yaw_of
from model.world.classes import BARRIER, BUS, CAR, CYCLIST, PEDESTRIAN, TRUCK
from model.world.labels import MAX_AGENTS, in_range
from model.world.scenes import FUTURE

# nuScenes' 23 categories onto the world's six; the rest (cones, debris, animals, racks) are dropped
CLASS_PREFIXES: tuple[tuple[str, int], ...] = (
    ("vehicle.car", CAR),
    ("vehicle.emergency.police", CAR),
    ("vehicle.truck", TRUCK),
    ("vehicle.trailer", TRUCK),
    ("vehicle.construction", TRUCK),
    ("vehicle.emergency.ambulance", TRUCK),
    ("vehicle.bus", BUS),
    ("human.pedestrian", PEDESTRIAN),
    ("vehicle.bicycle", CYCLIST),
    ("vehicle.motorcycle", CYCLIST),
    ("movable_object.barrier", BARRIER),
)


def world_class(category: str) -> int | None:
    """The world's class of a nuScenes category name, or None for one the world has no class for."""
    for prefix, cls in CLASS_PREFIXES:
        if category == prefix or category.startswith(prefix + "."):
            return cls
    return None


def agent_labels(nusc, sample: dict, ref: EgoFrame, scene_samples: list[str]) -> dict[str, np.ndarray]:
    """Agents of ``sample`` in its ego frame ``ref``, nearest first, at most MAX_AGENTS, inside the
    perception range. ``scene_samples`` are the scene's sample tokens in order (for the futures).

    VAD's validity rule holds: an annotation with no lidar or radar point is not a label.
    Returns agent_boxes [A, 7], agent_cls [A], agent_vel [A, 2], agent_future [A, FUTURE, 2],
    agent_future_mask [A, FUTURE], agent_mask [A], with A = MAX_AGENTS.
    """
    position = {tok: i for i, tok in enumerate(scene_samples)}
    here = position[sample["token"]]
    rows = []
    for ann_token in sample["anns"]:
        ann = nusc.get("sample_annotation", ann_token)
        cls = world_class(ann["category_name"])
        if cls is None or ann["num_lidar_pts"] + ann["num_radar_pts"] == 0:
            continue
        centre = ref.points(np.array(ann["translation"]))[0]
        if not in_range(centre[:2]):
            continue
        rows.append((float(np.hypot(*centre[:2])), ann, cls, centre))
    rows.sort(key=lambda r: r[0])
    out = {
        "agent_boxes": np.zeros((MAX_AGENTS, 7), np.float32),
        "agent_cls": np.zeros(MAX_AGENTS, np.int64),
        "agent_vel": np.zeros((MAX_AGENTS, 2), np.float32),
        "agent_future": np.zeros((MAX_AGENTS, FUTURE, 2), np.float32),
        "agent_future_mask": np.zeros((MAX_AGENTS, FUTURE), bool),
        "agent_mask": np.zeros(MAX_AGENTS, bool),
    }
    for row, (_, ann, cls, centre) in enumerate(rows[:MAX_AGENTS]):
        width, length, height = ann["size"]
        yaw = wrap(yaw_of(ann["rotation"]) - ref.yaw)
        out["agent_boxes"][row] = (*centre, length, width, height, yaw)
        out["agent_cls"][row] = cls
        vel = np.nan_to_num(nusc.box_velocity(ann["token"]))  # nan where the instance has one annotation
        out["agent_vel"][row] = ref.vectors(vel)[0, :2]
        out["agent_mask"][row] = True
        nxt = ann
        for t in range(FUTURE):
            if not nxt["next"]:
                break
            nxt = nusc.get("sample_annotation", nxt["next"])
            if position.get(nxt["sample_token"]) != here + t + 1:
                break  # a gap in the instance's track: the future stops at it
            out["agent_future"][row, t] = ref.points(np.array(nxt["translation"]))[0, :2]
            out["agent_future_mask"][row, t] = True
    return out
