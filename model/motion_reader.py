"""The motion reader: how far the ego moved since the previous keyframe, read off two frames'
ground maps by a small CNN (``python -m model.train_motion`` trains it).

The vision planners' largest error is their own speed, which one frame does not show; the visual
odometry's correlation (``odometry.py``) reads it well on most frames but is fooled on one in
ten, where the road's edges run along the motion and look alike wherever the car is. This reader
learns from the ego's own track what in the two maps gives the motion away. It takes both maps
(grey level and views, each) and their difference, narrows them to a 1/8 grid by strided
convolutions, pools the mean and the max over the grid and regresses the motion: arc length
along the chord (m, signed: reversing is negative) and yaw change (rad), as ``motion_target``
defines them. ``model/read_status.py`` hands its reading to a planner trained on the ego status.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from model.ground_map import GroundMap, unpack

ARCH = "motion_reader"  # its checkpoints' tag
YAW_SCALE = 10.0  # the network regresses yaw * 10, so that both outputs are a few units large


@dataclass(frozen=True)
class MotionReaderConfig:
    bev_size: tuple[int, int] = (20, 10)  # the planner's BEV grid: the map packs into its cells
    ground_res: float = 0.5  # m per ground cell, as the odometry's
    width: int = 32  # channels of the first stage; doubled at each of the two later ones

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MotionReaderConfig:
        return cls(**(d | {"bev_size": tuple(d["bev_size"])}))


def conv_bn(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU())


class MotionReader(nn.Module):
    def __init__(self, cfg: MotionReaderConfig):
        super().__init__()
        self.cfg = cfg
        self.ground = GroundMap(cfg.bev_size, cfg.ground_res)
        w = cfg.width
        self.features = nn.Sequential(
            conv_bn(5, w, 1), conv_bn(w, w, 2),  # 1/2
            conv_bn(w, 2 * w, 2), conv_bn(2 * w, 2 * w, 1),  # 1/4
            conv_bn(2 * w, 4 * w, 2), conv_bn(4 * w, 4 * w, 1),  # 1/8
        )  # fmt: skip
        self.head = nn.Sequential(nn.Linear(8 * w, 128), nn.ReLU(), nn.Linear(128, 2))

    @property
    def state_channels(self) -> int:
        return self.ground.state_channels

    def read(self, maps: Tensor, prev_maps: Tensor) -> Tensor:
        """Unpacked ground maps maps, prev_maps [B, 2, gx, gy] (grey level 0..1, views 0..6) ->
        motion [B, 2] (arc length m, yaw change rad) from the previous frame to this one."""
        level, views = maps[:, :1], maps[:, 1:] / 6.0
        x = torch.cat([level, views, prev_maps[:, :1], prev_maps[:, 1:] / 6.0, level - prev_maps[:, :1]], 1)
        x = self.features(x)  # [B, 5, gx, gy] -> [B, 4w, gx/8, gy/8]
        out = self.head(torch.cat([x.mean((2, 3)), x.amax((2, 3))], 1))  # [B, 8w] -> [B, 2]
        return out / out.new_tensor([1.0, YAW_SCALE])

    def forward(self, ground: Tensor, prev_ground: Tensor, has_prev: Tensor) -> Tensor:
        """Packed ground maps ground, prev_ground [B, 2*k*k, nx, ny] (``GroundMap``), has_prev [B]
        -> motion [B, 2], zero where there is no previous frame."""
        k = self.ground.k
        motion = self.read(unpack(ground, k), unpack(prev_ground, k))
        return motion * has_prev.float().view(-1, 1)


def reader_checkpoint(reader: MotionReader, step: int, args: dict | None = None) -> dict:
    """A reader's slim checkpoint (config, weights, step, and the run's arguments with its training
    split, as model.train records them); training adds its optimiser's state."""
    state = {"arch": ARCH, "config": reader.cfg.to_dict(), "model": reader.state_dict(), "step": step}
    return state | ({"args": args} if args is not None else {})


def reader_from_state(state: dict, source: str | Path = "the checkpoint") -> MotionReader:
    """The reader a checkpoint holds, in eval mode; a clear error for a checkpoint of anything else."""
    if state.get("arch") != ARCH:
        raise ValueError(f"{source} is not a motion reader checkpoint (arch {state.get('arch')!r})")
    reader = MotionReader(MotionReaderConfig.from_dict(state["config"]))
    reader.load_state_dict(state["model"])
    return reader.eval()


def load_reader(path: str | Path) -> MotionReader:
    return reader_from_state(torch.load(path, map_location="cpu", weights_only=False), path)
