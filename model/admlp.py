"""AD-MLP (Zhai et al., 2023): the ego-status-only baseline. It plans from the ego's own past
trajectory and status (speed, acceleration, yaw rate) and the command, never from the cameras, and
it is trained by the same ``python -m model.train --config ad_mlp`` as the planners. Open-loop
metrics reward it well on nuScenes; the collision rate is where seeing the scene should tell.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass(frozen=True)
class ADMLPConfig:
    name: str = "ad_mlp"
    hidden: int = 256
    layers: int = 3
    modes: int = 3  # one trajectory per driving command, as the planners
    waypoints: int = 6
    history: int = 4  # past positions at 0.5 s spacing
    plan_l1: float = 1.0  # its only loss's weight

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ADMLPConfig:
        return cls(**d)


class ADMLP(nn.Module):
    def __init__(self, cfg: ADMLPConfig):
        super().__init__()
        self.cfg = cfg
        dims = [cfg.history * 2 + 3 + cfg.modes] + [cfg.hidden] * cfg.layers
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.mlp = nn.Sequential(*layers, nn.Linear(cfg.hidden, cfg.modes * cfg.waypoints * 2))

    def forward(self, ego_history: Tensor, ego_status: Tensor, command: Tensor) -> dict[str, Tensor]:
        """ego_history [B, 4, 2] (t = -2.0 .. -0.5 s, ego frame), ego_status [B, 3], command int64
        [B] -> trajectory [B, 6, 2] (the commanded mode) and trajectories [B, 3, 6, 2]."""
        cfg = self.cfg
        b = ego_history.shape[0]
        x = torch.cat([ego_history.flatten(1), ego_status, F.one_hot(command.long(), cfg.modes).float()], -1)
        trajectories = self.mlp(x).reshape(b, cfg.modes, cfg.waypoints, 2).cumsum(2)  # offsets -> points
        pick = command.long().view(b, 1, 1, 1).expand(-1, 1, cfg.waypoints, 2)
        return {"trajectory": trajectories.gather(1, pick).squeeze(1), "trajectories": trajectories}


class ADMLPCriterion(nn.Module):
    """Imitation L1 on the commanded mode, the only loss AD-MLP trains with."""

    def __init__(self, cfg: ADMLPConfig):
        super().__init__()
        self.cfg = cfg

    def forward(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        mask = batch["ego_future_mask"].float().unsqueeze(-1)  # [B, 6, 1]
        l1 = ((out["trajectory"] - batch["ego_future"]).abs() * mask).sum() / (2 * mask.sum()).clamp(min=1)
        return {"plan_l1": l1}

    def total(self, losses: dict[str, Tensor]) -> Tensor:
        return self.cfg.plan_l1 * losses["plan_l1"]
