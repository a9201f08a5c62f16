"""The ground under the car, as the cameras see it: a bird's-eye map of grey levels on z = 0.

Each frame projects a grid of ground points through ``ego2img`` into the six views and keeps
their grey levels (inverse perspective mapping) and how many views saw each point. Two frames'
maps show how far the car moved (the road moves under it), which one frame cannot: the visual
odometry (``odometry.py``, a correlation) and the motion reader (``motion_reader.py``, a small
CNN) both read the motion off a pair of these maps. The map travels in a stream's state packed
into BEV cells (k x k ground cells per BEV cell as channels), so a stream carries one tensor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from model.projection import sample_in_views
from model.world.labels import RANGE_X, RANGE_Y  # the BEV range; the ground map covers the same

CHANNELS = 2  # grey level and how many views saw the point (0 = unseen)


def pack(ground: Tensor, k: int) -> Tensor:
    """ground [B, c, nx*k, ny*k] -> [B, c*k*k, nx, ny] (each BEV cell holds its k x k ground cells)."""
    b, c, gx, gy = ground.shape
    x = ground.reshape(b, c, gx // k, k, gy // k, k).permute(0, 1, 3, 5, 2, 4)  # [B, c, k, k, nx, ny]
    return x.reshape(b, c * k * k, gx // k, gy // k)


def unpack(state: Tensor, k: int) -> Tensor:
    """The inverse of ``pack``: [B, c*k*k, nx, ny] -> [B, c, nx*k, ny*k]."""
    b, ck, nx, ny = state.shape
    x = state.reshape(b, ck // (k * k), k, k, nx, ny).permute(0, 1, 4, 2, 5, 3)  # [B, c, nx, k, ny, k]
    return x.reshape(b, ck // (k * k), nx * k, ny * k)


class GroundMap(nn.Module):
    """Frames -> their packed ground map, at ``res`` metres over the BEV grid ``bev_size``."""

    def __init__(self, bev_size: tuple[int, int], res: float):
        super().__init__()
        nx, ny = bev_size
        cell = 2 * RANGE_X / nx
        k = cell / res
        if abs(k - round(k)) > 1e-6 or abs(2 * RANGE_Y / ny - cell) > 1e-6:
            raise ValueError(f"ground_res {res} m must divide the (square) BEV cell of {cell} m")
        self.k, self.res = round(k), res
        self.gx, self.gy = nx * self.k, ny * self.k
        self.state_channels = CHANNELS * self.k * self.k
        xs = (torch.arange(self.gx) + 0.5) * res - RANGE_X
        ys = (torch.arange(self.gy) + 0.5) * res - RANGE_Y
        gx, gy = torch.meshgrid(xs, ys, indexing="ij")
        self.register_buffer("xy", torch.stack([gx, gy]), persistent=False)  # [2, gx, gy], metres
        ground = torch.stack([gx, gy, torch.zeros_like(gx), torch.ones_like(gx)], -1)
        self.register_buffer("ground", ground.reshape(-1, 4), persistent=False)  # [gx*gy, 4]

    def forward(self, images: Tensor, ego2img: Tensor) -> Tensor:
        """images uint8 [B, 6, 3, H, W], ego2img [B, 6, 4, 4] -> packed ground map [B, 2*k*k, nx, ny]."""
        b, v, _, h, w = images.shape
        grey = images.float().mean(2, keepdim=True).reshape(b * v, 1, h, w) / 255.0
        sampled, seen = sample_in_views(grey, ego2img, (h, w), self.ground)  # [B, 6, 1, N], [B, 6, N]
        sampled = sampled[:, :, 0]  # [B, 6, N]
        views = seen.sum(1)
        level = (sampled * seen).sum(1) / views.clamp(min=1.0)
        ground = torch.stack([level, views], 1).reshape(b, CHANNELS, self.gx, self.gy)
        return pack(ground, self.k)


def map_cache(data: str | Path, mapper: GroundMap, split: str) -> Path:
    """Where a split's ground maps are kept: ``<data>/ground-<nx>x<ny>-<res>m/<split>.npy``."""
    nx, ny = mapper.gx // mapper.k, mapper.gy // mapper.k
    return Path(data) / f"ground-{nx}x{ny}-{mapper.res}m" / f"{split}.npy"


@torch.no_grad()
def split_maps(reader, mapper: GroundMap, cache: Path, batch: int = 32) -> np.ndarray:
    """Every frame's unpacked ground map [N, 2, gx, gy] (float16) of a ``WorldReader``'s split,
    from ``cache`` or computed there once (they have no weights before them)."""
    if cache.exists():
        maps = np.load(cache, mmap_mode="r")
        if len(maps) == len(reader) and maps.shape[2:] == (mapper.gx, mapper.gy):
            return maps
    maps = np.zeros((len(reader), CHANNELS, mapper.gx, mapper.gy), np.float16)
    for s in tqdm(range(0, len(reader), batch), unit="batch", desc=f"ground maps ({cache.stem})"):
        idx = list(range(s, min(len(reader), s + batch)))
        images = np.stack([reader[i]["images"] for i in idx]).transpose(0, 1, 4, 2, 3)  # [B, 6, 3, H, W]
        ego2img = np.stack([reader.labels(i)["ego2img"] for i in idx])
        packed = mapper(torch.from_numpy(np.ascontiguousarray(images)), torch.from_numpy(ego2img))
        maps[idx] = unpack(packed, mapper.k).numpy()
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp.npy")
    np.save(tmp, maps)
    tmp.replace(cache)
    return maps
