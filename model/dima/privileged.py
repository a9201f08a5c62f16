"""What a privileged teacher reads in training: a study, not the paper's recipe.

Learning-by-Cheating's privileged teacher inside DiMA's distillation: in training the LLM reads,
at PLAN, labels the vision planner never gets, so its ego features (the distillation's teacher)
know more than the cameras give the student. Two kinds, each a flag of ``DiMAConfig``:

    status: the true ego status (speed, acceleration, yaw rate), which the cameras barely show
    agents: the true agents (box, velocity, class), which the cameras do show, and the encoder
            reads poorly; each agent through a small MLP, max-pooled over the agents (DeepSets)

Each ends in a linear layer that starts at zero, so the MLLM it starts from reads as it did.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.dima.heads import ADD_FEATURES, add_features
from model.world.classes import AGENT_CLASSES

STATUS = 3  # ego status: speed, acceleration, yaw rate (model.world.labels)
AGENT_FEATURES = ADD_FEATURES + 2  # add_features' description and the velocity (vx, vy)


def zero_linear(d_in: int, d_out: int) -> nn.Linear:
    layer = nn.Linear(d_in, d_out)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def agent_features(boxes: Tensor, cls: Tensor, vel: Tensor) -> Tensor:
    """boxes [B, A, 7] (x, y, z, l, w, h, yaw), cls int64 [B, A], vel [B, A, 2] (m/s, ego frame)
    -> [B, A, AGENT_FEATURES]."""
    b, a, _ = boxes.shape
    desc = add_features(boxes.flatten(0, 1), cls.flatten(), len(AGENT_CLASSES))  # [B*A, ADD_FEATURES]
    return torch.cat([desc.unflatten(0, (b, a)), vel / 10.0], -1)


class AgentSummary(nn.Module):
    """The true agents -> one vector of the LM's width (one learned vector for every frame with none)."""

    def __init__(self, width: int):
        super().__init__()
        self.each = nn.Sequential(nn.Linear(AGENT_FEATURES, width), nn.ReLU(), nn.Linear(width, width))
        self.out = zero_linear(width, width)

    def forward(self, boxes: Tensor, cls: Tensor, vel: Tensor, mask: Tensor) -> Tensor:
        """boxes, cls, vel as ``agent_features``; mask bool [B, A] -> [B, H]."""
        x = self.each(agent_features(boxes, cls, vel))  # [B, A, H]
        x = x.masked_fill(~mask[..., None], float("-inf")).amax(1)  # [B, H]
        return self.out(torch.where(mask.any(1, keepdim=True), x, torch.zeros_like(x)))


class PrivilegedInput(nn.Module):
    """The labels a privileged teacher reads -> what is added to the LM's input at PLAN, [B, H]."""

    def __init__(self, width: int, status: bool, agents: bool):
        super().__init__()
        self.status = zero_linear(STATUS, width) if status else None
        self.agents = AgentSummary(width) if agents else None

    def forward(self, batch: dict[str, Tensor]) -> Tensor:
        """batch: a stage-2 batch (``ego_status`` [B, 3]; ``agent_boxes``, ``agent_cls``,
        ``agent_vel``, ``agent_mask``) -> [B, H]."""
        parts = []
        if self.status is not None:
            parts.append(self.status(batch["ego_status"]))
        if self.agents is not None:
            keys = ("agent_boxes", "agent_cls", "agent_vel", "agent_mask")
            parts.append(self.agents(*(batch[k] for k in keys)))
        return torch.stack(parts).sum(0)
