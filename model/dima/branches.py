"""A stage-2 model seen as a planner whose plan is one branch's (paper Table 1's DiMA rows): the
vision planner alone, the MLLM's planning head, or dual mode. It streams and is scored exactly as
a stage-1 planner is (``model.evaluate``): the perception heads and the stream state are always
the shared scene encoder's."""

from __future__ import annotations

from dataclasses import replace
from enum import Enum
from typing import TYPE_CHECKING

from torch import Tensor, nn

if TYPE_CHECKING:  # the MLLM's dependencies load only where a DiMA model is built
    from model.dima.model import DiMA


class Branch(Enum):
    VISION = "vision"
    MLLM = "mllm"
    DUAL = "dual"


LABELS = {Branch.VISION: "", Branch.MLLM: " (MLLM branch)", Branch.DUAL: " (dual)"}


class BranchPlanner(nn.Module):
    def __init__(self, model: DiMA, branch: Branch):
        super().__init__()
        if model.cfg.privileged and branch is not Branch.VISION:
            raise ValueError("its MLLM read true labels in training (a privileged teacher); only "
                             "its vision branch is a camera planner: --branch vision")  # fmt: skip
        self.model, self.branch = model.eval(), branch
        self.cfg = replace(model.planner.cfg, name=model.cfg.name + LABELS[branch])

    @property
    def state_shape(self) -> tuple[int, int, int]:
        return self.model.planner.state_shape

    def forward(
        self,
        images: Tensor,
        ego2img: Tensor,
        command: Tensor,
        ego_status: Tensor | None = None,
        prev_bev: Tensor | None = None,
        has_prev: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """The planner's outputs, with ``trajectory`` [B, 6, 2] the branch's plan."""
        m = self.model
        out = m.planner(images, ego2img, command, ego_status, prev_bev, has_prev)
        if self.branch is Branch.VISION:
            return out
        llm = m.mllm.plan_only(m.beam(out), command)  # the LM over [BOS; scene; PLAN], no text
        if self.branch is Branch.MLLM:
            return out | {"trajectory": llm["trajectory"]}
        return out | {"trajectory": m.dual(out["p_vis"], llm["ego_features"], command)["trajectory"]}
