"""World samples as torch batches: model inputs, loss targets, and the previous frame.

``WorldDataset`` wraps ``model.world.reader.WorldReader``: images become uint8 [6, 3, H, W]
(channels first, as the ONNX graph takes them), label arrays become tensors, and each sample
carries the index of its previous keyframe so training can run the encoder on it for temporal
fusion. ``collate`` stacks the fixed-size arrays and keeps the padded agent and map rows with
their masks; the criterion drops the padding.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from model.world.reader import WorldReader

INPUT_KEYS = ("images", "ego2img", "command", "ego_status", "ego_history")
TARGET_KEYS = (
    "ego_future", "ego_future_mask", "agent_boxes", "agent_cls", "agent_vel", "agent_future",
    "agent_future_mask", "agent_mask", "map_points", "map_cls", "map_mask",
)  # fmt: skip


class WorldDataset(Dataset):
    """One keyframe a sample; ``with_prev`` adds the previous keyframe's images (zeros and
    has_prev = 0 for the first frame of a scene)."""

    def __init__(self, root: str, split: str, with_prev: bool = True, with_images: bool = True):
        self.reader = WorldReader(root, split)
        self.with_prev = with_prev and with_images
        self.with_images = with_images  # AD-MLP never looks: skip reading 6 views a sample

    def __len__(self) -> int:
        return len(self.reader)

    def _arrays(self, i: int) -> dict[str, np.ndarray]:
        s = self.reader[i] if self.with_images else self.reader.labels(i)
        if self.with_images:
            s["images"] = np.ascontiguousarray(s["images"].transpose(0, 3, 1, 2))  # [6, 3, H, W]
        return s

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        s = self._arrays(i)
        keys = INPUT_KEYS if self.with_images else INPUT_KEYS[1:]
        out = {k: torch.as_tensor(np.asarray(s[k])) for k in keys + TARGET_KEYS}
        out["index"] = torch.tensor(i)
        if self.with_prev:
            j = int(s["prev_index"])
            out["has_prev"] = torch.tensor(float(j >= 0))
            out["prev_images"] = (
                torch.as_tensor(self._arrays(j)["images"]) if j >= 0 else torch.zeros_like(out["images"])
            )
        return out


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack every field along a new batch axis (all fields are fixed-size)."""
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
