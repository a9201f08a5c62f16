"""Ego labels of a nuScenes sample from its scene's keyframe poses: history, future, status, command.

The keyframes are nuScenes' samples, 2 Hz as the world's: waypoint t of a sample is the ego
position ``t`` samples later, in the sample's own ego frame (DESIGN §3).
"""

from __future__ import annotations

import numpy as np

from model.nuscenes.frames import EgoFrame, wrap
from model.world.classes import LEFT, RIGHT, STRAIGHT
from model.world.scenes import FUTURE, HISTORY

COMMAND_OFFSET = 2.0  # m, VAD's rule: the last future waypoint this far to a side is a turn


def vad_command(future: np.ndarray, mask: np.ndarray) -> int:
    """VAD's driving command from the future [FUTURE, 2] (x forward, y left) and its mask [FUTURE]:
    the lateral offset of the last valid waypoint, ``right`` at <= -2 m, ``left`` at >= 2 m."""
    valid = np.flatnonzero(mask)
    if not len(valid):
        return STRAIGHT
    y = float(future[valid[-1], 1])
    return RIGHT if y <= -COMMAND_OFFSET else LEFT if y >= COMMAND_OFFSET else STRAIGHT


def ego_labels(frames: list[EgoFrame], times_us: np.ndarray, k: int) -> dict[str, np.ndarray]:
    """Labels of sample k of a scene whose samples have the ego frames ``frames`` and timestamps
    ``times_us`` [S]. Returns ego_history [HISTORY, 2] (oldest first; before the scene's first
    sample it repeats that sample's position), ego_future [FUTURE, 2] with ego_future_mask
    [FUTURE] (False past the scene's end), ego_status [3] and command.

    Ego status (signed speed, acceleration, yaw rate) comes from the current and past samples only,
    by backward differences, so no future leaks into an input; a scene's first sample, having no
    past, takes its speed from the next sample and reports zero acceleration.
    """
    ref = frames[k]
    hist = np.stack([frames[max(k - j, 0)].xy for j in range(HISTORY, 0, -1)])
    fut_idx = [k + j for j in range(1, FUTURE + 1)]
    mask = np.array([j < len(frames) for j in fut_idx])
    fut = np.zeros((FUTURE, 2))
    if mask.any():
        fut[mask] = ref.points_2d(np.stack([frames[j].xy for j in fut_idx if j < len(frames)]))
    status = ego_status(frames, times_us, k)
    return {
        "ego_history": ref.points_2d(hist).astype(np.float32),
        "ego_future": fut.astype(np.float32),
        "ego_future_mask": mask,
        "ego_status": status,
        "command": np.int64(vad_command(fut, mask)),
    }


def _speed(frames: list[EgoFrame], times_us: np.ndarray, a: int, b: int, heading: float) -> float:
    """Signed speed from sample a to b, along ``heading`` (negative when reversing)."""
    d = frames[b].xy - frames[a].xy
    dt = (times_us[b] - times_us[a]) * 1e-6
    return float(d @ np.array([np.cos(heading), np.sin(heading)]) / dt)


def ego_status(frames: list[EgoFrame], times_us: np.ndarray, k: int) -> np.ndarray:
    """[speed m/s, acceleration m/s^2, yaw rate rad/s] at sample k, float32 [3]."""
    if len(frames) < 2:
        return np.zeros(3, np.float32)
    heading = frames[k].yaw
    if k == 0:
        dt = (times_us[1] - times_us[0]) * 1e-6
        v = _speed(frames, times_us, 0, 1, heading)
        return np.array([v, 0.0, wrap(frames[1].yaw - frames[0].yaw) / dt], np.float32)
    dt = (times_us[k] - times_us[k - 1]) * 1e-6
    v = _speed(frames, times_us, k - 1, k, heading)
    accel = 0.0
    if k >= 2:
        v_prev = _speed(frames, times_us, k - 2, k - 1, frames[k - 1].yaw)
        accel = (v - v_prev) / ((times_us[k] - times_us[k - 2]) * 0.5e-6)
    return np.array([v, accel, wrap(frames[k].yaw - frames[k - 1].yaw) / dt], np.float32)


def can_bus_status(can, scene_name: str, times_us: np.ndarray) -> np.ndarray | None:
    """Ego status [S, 3] of a scene's samples from the CAN bus expansion's ``pose`` messages (VAD's
    source): forward speed, forward acceleration and yaw rate of the last message at or before each
    sample, so no future leaks in. None where the scene has no CAN bus data (the devkit blacklists
    a few scenes by raising a bare Exception), and the caller falls back to ``ego_status``."""
    try:
        msgs = can.get_messages(scene_name, "pose", print_warnings=False)
    except Exception:  # the devkit's blacklist, a missing file or a malformed name
        return None
    if not msgs:
        return None
    utime = np.array([m["utime"] for m in msgs], dtype=np.int64)
    idx = (np.searchsorted(utime, times_us, side="right") - 1).clip(min=0)
    return np.array([[msgs[i]["vel"][0], msgs[i]["accel"][0], msgs[i]["rotation_rate"][2]] for i in idx],
                    dtype=np.float32)  # fmt: skip
