"""A camera-only planner from a "+" planner: the ego status it was trained on, read off the
cameras by the motion reader instead of given (``model.evaluate --read-status READER``).

The status planner (``--ego-status``, the paper's "+" variant) plans far closer to the expert than
the camera-only ones, which misread their own speed. ``ReadStatusPlanner`` keeps its network and
feeds it, each frame, the speed and yaw rate the motion reader reads over the last keyframe (its
arc length and yaw change / 0.5 s) and no acceleration (``accel=True``: the difference of two
readings in a row, which measured worse: the difference of two errors is a large one). A status
planner trained on the true status is brittle to the reading's errors; ``model.train
--read-status`` trains it on the readings instead (``split_readings``), withheld with the
previous frame, so it learns how far to trust them and what to do without one (a stream's first
frame). It has the camera-only planner's interface: the status it is passed is ignored, and its
stream state carries the planner's own, this frame's ground map and the speed read, so a stream
still carries one tensor.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from model.ground_map import map_cache, split_maps
from model.motion_reader import MotionReader
from model.planner import Planner
from model.world.reader import WorldReader
from model.world.scenes import KEYFRAME_S  # the reading's time base


def status_of(motion: Tensor, accel: Tensor) -> Tensor:
    """A reading motion [B, 2] (arc length m, yaw change rad over the last keyframe) and accel [B]
    -> ego status [B, 3] (speed, acceleration, yaw rate), as the labels' ``ego_status``."""
    return torch.stack([motion[:, 0] / KEYFRAME_S, accel, motion[:, 1] / KEYFRAME_S], 1)


class ReadStatusPlanner(nn.Module):
    def __init__(self, planner: Planner, reader: MotionReader, accel: bool = False, name: str | None = None):
        super().__init__()
        if not planner.cfg.use_ego_status:
            raise ValueError("the planner does not read the ego status: train it with --ego-status")
        if tuple(reader.cfg.bev_size) != tuple(planner.cfg.bev_size):
            grids = f"{tuple(reader.cfg.bev_size)} against {tuple(planner.cfg.bev_size)}"
            raise ValueError(f"the reader's BEV grid is not the planner's: {grids}")
        self.planner, self.reader, self.accel = planner, reader, accel
        # what the outside sees (the ONNX graph, the manifest, the reports): a camera-only planner
        name = name or f"{planner.cfg.name.rstrip('+')}_read"
        self.cfg = replace(planner.cfg, name=name, use_ego_status=False)

    @property
    def odometry(self) -> MotionReader:
        """What reads the motion: the exported graph returns ``ego_motion``, as an odometry planner's."""
        return self.reader

    @property
    def state_shape(self) -> tuple[int, int, int]:
        c, nx, ny = self.planner.state_shape
        return (c + self.reader.state_channels + 2, nx, ny)  # + the speed read and whether it was

    def forward(
        self,
        images: Tensor,
        ego2img: Tensor,
        command: Tensor,
        ego_status: Tensor | None = None,
        prev_bev: Tensor | None = None,
        has_prev: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """As ``Planner.forward``, with ``ego_status`` ignored; prev_bev [B, *state_shape]. Adds
        ego_motion [B, 2] (the reading: arc length m, yaw change rad) and ego_status_read [B, 3]."""
        b = images.shape[0]
        c, g = self.planner.state_shape[0], self.reader.state_channels
        if prev_bev is None:
            prev_bev, has_prev = torch.zeros(b, *self.state_shape), torch.zeros(b)
        ground = self.reader.ground(images, ego2img)  # [B, g, nx, ny]
        motion = self.reader(ground, prev_bev[:, c : c + g], has_prev)  # [B, 2]
        speed = motion[:, 0] / KEYFRAME_S
        prev_speed, prev_read = prev_bev[:, c + g, 0, 0], prev_bev[:, c + g + 1, 0, 0]
        both = has_prev.float() * prev_read  # two readings in a row
        accel = (speed - prev_speed) / KEYFRAME_S * both if self.accel else torch.zeros_like(speed)
        status = status_of(motion, accel)  # [B, 3]
        out = self.planner(images, ego2img, command, status, prev_bev[:, :c], has_prev)
        planes = torch.stack([speed, has_prev.float()], 1)[:, :, None, None]  # [B, 2, 1, 1]
        planes = planes.expand(-1, -1, *ground.shape[-2:])
        state = torch.cat([out["bev_state"], ground, planes], 1)  # [B, c + g + 2, nx, ny]
        return out | {"bev_state": state, "ego_motion": motion, "ego_status_read": status}


@torch.no_grad()
def split_readings(reader: MotionReader, data: str | Path, split: str, batch: int = 128) -> np.ndarray:
    """The status the reader reads for every frame of a split [N, 3] (speed, 0, yaw rate; zero for
    a scene's first frame), as ``ReadStatusPlanner(accel=False)`` feeds it: what ``model.train
    --read-status`` trains a status planner on, so that it learns the reading's errors."""
    frames = WorldReader(data, split)
    maps = split_maps(frames, reader.ground, map_cache(data, reader.ground, split))
    out = np.zeros((len(frames), 3), np.float32)
    cur = np.flatnonzero(frames.prev_index >= 0)
    for s in range(0, len(cur), batch):
        i = cur[s : s + batch]
        this, prev = (torch.from_numpy(maps[j].astype(np.float32)) for j in (i, frames.prev_index[i]))
        motion = reader.read(this, prev)  # [b, 2]
        out[i] = status_of(motion, torch.zeros(len(i))).numpy()
    return out
