"""Visual odometry from the ground: how far the ego moved since the previous keyframe, from the
cameras alone.

A single frame does not show how fast the ego drives; two frames do, because the road moves
under the car. Each frame projects a grid of ground points (z = 0) through ``ego2img`` into the
views and keeps their grey levels (inverse perspective mapping), a ground map at
``ground_res`` metres. The previous frame's map is warped by every candidate motion (arc length
``s`` along the chord, yaw change ``theta``: a car does not slide sideways) and compared with
this frame's map by normalised cross-correlation; a softmax over the candidates gives the
expected motion. No weights but the softmax temperature: the estimate needs no training to be
right, only the planner needs training to use it.

The ground map (``ground_map.py``) travels in the stream state beside the BEV, so a stream still
carries one ``prev_bev`` tensor. A learned reader of the same two maps: ``motion_reader.py``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.config import PlannerConfig
from model.ground_map import CHANNELS, GroundMap, unpack
from model.world.labels import RANGE_X, RANGE_Y  # the BEV range; the ground map covers the same

MATCH_X, MATCH_Y = 16.0, 8.0  # m, the part of this frame's map that is matched: near, well resolved
ARC = (-0.5, 7.75, 0.25)  # m per keyframe (0.5 s): reversing slowly up to 15.5 m/s
YAW = (-0.3, 0.301, 0.05)  # rad per keyframe


class GroundOdometry(nn.Module):
    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        self.mapper = GroundMap(cfg.bev_size, cfg.ground_res)  # no weights: old checkpoints load
        self.k, self.gx, self.gy = self.mapper.k, self.mapper.gx, self.mapper.gy
        self.state_channels = self.mapper.state_channels
        res = cfg.ground_res
        gx, gy = self.mapper.xy
        # the matched crop, as index ranges of the map (static slices: they export as such)
        self.crop = (
            slice(int((RANGE_X - MATCH_X) / res), int((RANGE_X + MATCH_X) / res)),
            slice(int((RANGE_Y - MATCH_Y) / res), int((RANGE_Y + MATCH_Y) / res)),
        )
        qx, qy = gx[self.crop], gy[self.crop]
        s, th = torch.meshgrid(torch.arange(*ARC), torch.arange(*YAW), indexing="ij")
        self.arcs, self.yaws = s.shape
        self.cue_size = 2 + self.arcs + self.yaws  # what the planner reads: motion, then profile
        s, th = s.reshape(-1, 1), th.reshape(-1, 1)  # [K, 1]
        # where this frame's crop point q lay in the previous frame: p = R(theta) q + s (cos, sin)(theta/2)
        px = th.cos() * qx.reshape(1, -1) - th.sin() * qy.reshape(1, -1) + s * (th / 2).cos()
        py = th.sin() * qx.reshape(1, -1) + th.cos() * qy.reshape(1, -1) + s * (th / 2).sin()
        # grid_sample coordinates into the [gx, gy] map: the last axis (y) first
        grid = torch.stack([py / RANGE_Y, px / RANGE_X], -1)  # [K, n, 2]
        self.register_buffer("warp", grid, persistent=False)
        self.register_buffer("candidates", torch.cat([s, th], 1), persistent=False)  # [K, 2]
        self.log_temperature = nn.Parameter(torch.tensor(math.log(300.0)))  # measured best

    def ground_map(self, images: Tensor, ego2img: Tensor) -> Tensor:
        """images uint8 [B, 6, 3, H, W], ego2img [B, 6, 4, 4] -> packed ground map [B, 2*k*k, nx, ny]."""
        return self.mapper(images, ego2img)

    def correlation(self, state: Tensor, prev_state: Tensor) -> Tensor:
        """state, prev_state: packed ground maps [B, 2*k*k, nx, ny] -> ncc [B, K]: this frame's crop
        against the previous map warped by each candidate motion (``candidates``, arc-major)."""
        b = state.shape[0]
        cur = unpack(state, self.k)[:, :, self.crop[0], self.crop[1]].reshape(b, CHANNELS, -1)  # [B, 2, n]
        warp = self.warp.unsqueeze(0).expand(b, -1, -1, -1)  # [B, K, n, 2]
        prev = F.grid_sample(unpack(prev_state, self.k), warp, align_corners=False)  # [B, 2, K, n]
        a, b_ = cur[:, 0:1], prev[:, 0]  # [B, 1, n], [B, K, n]
        m = (cur[:, 1:2] > 0).float() * (prev[:, 1] > 0.99).float()  # seen now and (all around) before
        n = m.sum(-1).clamp(min=1.0)  # [B, K]
        a = a - (a * m).sum(-1, keepdim=True) / n.unsqueeze(-1)
        b_ = b_ - (b_ * m).sum(-1, keepdim=True) / n.unsqueeze(-1)
        cov = (a * b_ * m).sum(-1)
        return cov / ((a * a * m).sum(-1) * (b_ * b_ * m).sum(-1)).clamp(min=1e-8).sqrt()

    def forward(self, state: Tensor, prev_state: Tensor, has_prev: Tensor) -> dict[str, Tensor]:
        """state, prev_state: packed ground maps [B, 2*k*k, nx, ny]; has_prev [B].

        Returns motion [B, 2] (arc length m, yaw change rad; zero without a previous frame),
        profile [B, S + T]: the best correlation at each candidate arc length (S of them), then at
        each yaw change (T), zero without a previous frame, and ncc [B, K] (``correlation``). The
        profile is for the planner: where the road looks alike along the lane (solid lines), or
        traffic keeps pace with the ego, the best match can lie, and a second peak says so."""
        b = state.shape[0]
        ncc = self.correlation(state, prev_state)  # [B, K]
        p = torch.softmax(ncc * self.log_temperature.exp(), -1)
        keep = has_prev.float().view(b, 1)
        motion = (p @ self.candidates) * keep  # [B, 2]
        grid = ncc.reshape(b, self.arcs, self.yaws)
        profile = torch.cat([grid.max(2).values, grid.max(1).values], 1) * keep  # [B, S + T]
        return {"motion": motion, "profile": profile, "ncc": ncc}


def motion_target(ego_history: Tensor) -> Tensor:
    """The motion the odometry should find, from the ego's own track: ego_history [B, T, 2] (its
    last row is where the ego was one keyframe ago, in the current frame) -> [B, 2] (arc length,
    yaw change). On an arc of yaw change theta the chord back to that point lies at -theta/2."""
    back = -ego_history[:, -1]  # [B, 2], the chord from there to here
    fwd = back[:, 0]
    theta = -2 * torch.atan(back[:, 1] / torch.where(fwd.abs() < 1e-3, fwd.new_tensor(1e-3), fwd))
    theta = torch.where(back.norm(dim=-1) < 0.05, torch.zeros_like(theta), theta)  # standing: no yaw
    half = (theta / 2).abs().clamp(min=1e-4)
    arc = back.norm(dim=-1) * half / torch.sin(half) * torch.sign(fwd)
    return torch.stack([arc, theta], -1)
