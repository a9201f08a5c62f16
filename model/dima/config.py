"""Typed configuration of stage 2: which of the MLLM's tasks train (the ablation's rows), their
loss weights, and the sizes of the surrogate tasks. A DiMA checkpoint stores it beside the
planner's and the MLLM's own configs, so it rebuilds alone."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass(frozen=True)
class DiMATasks:
    """The paper's Table 4 rows, cumulatively: all False is the stage-1 control (ID1)."""

    mllm: bool = True  # VQA + all scene tokens + LLM planning (ID2-4)
    distill: bool = True  # KL(P_llm || P_vis) (ID5)
    recon: bool = True  # masked BEV token reconstruction (ID6)
    future: bool = True  # future BEV prediction, t+1 and t+2 (ID7)
    edit: bool = True  # scene editing: add or remove an agent, plan and QA on the edit (ID8)
    dual: bool = True  # both planning heads also learn to read the max-pooled features (§3.5)

    @classmethod
    def control(cls) -> DiMATasks:
        return cls(mllm=False, distill=False, recon=False, future=False, edit=False, dual=False)


@dataclass(frozen=True)
class DiMALossWeights:
    """Stage 2's own losses; the planner's and the MLLM's keep the weights of their configs."""

    distill: float = 1.0
    recon: float = 1.0
    future: float = 1.0
    edit_plan: float = 0.5  # the editing head's ego plan in the edited scene (L1)
    edit_ce: float = 0.5  # the language head on the edit's QA
    dual_plan: float = 0.5  # both heads' plans from the pooled features (L1)


@dataclass(frozen=True)
class DiMAConfig:
    name: str = "dima_tiny"
    mask_ratio: float = 0.3  # share of BEV tokens masked before the Q-former (reconstruction)
    distill_tau: float = 1.0  # softmax temperature of the distilled feature distributions
    # studies, not the paper's recipe (model.dima.privileged): in training the LLM reads at PLAN the
    # true ego status (the speed the cameras barely show) or the true agents (which they do show);
    # the vision planner still plans alone
    privileged_teacher: bool = False
    privileged_agents: bool = False
    tasks: DiMATasks = field(default_factory=DiMATasks)
    weights: DiMALossWeights = field(default_factory=DiMALossWeights)

    @property
    def privileged(self) -> bool:
        return self.privileged_teacher or self.privileged_agents

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DiMAConfig:
        d = dict(d)
        d["tasks"] = DiMATasks(**d.get("tasks", {}))
        d["weights"] = DiMALossWeights(**d.get("weights", {}))
        return cls(**d)
