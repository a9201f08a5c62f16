"""The model families, each described in one place (DESIGN §4): the name its checkpoints carry,
its config class, its network and criterion, whether it looks at the cameras, and the step that
turns a training batch into its losses. ``model.checkpoint`` and ``model.train`` read these
instead of asking what a config is; a new family is one more entry.

The MLLM (``model/mllm``) is its own entry too: it is built over a scene encoder and a tokenizer,
so ``model.mllm.checkpoint`` builds and loads it and ``model.train_mllm`` trains it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from model.admlp import ADMLP, ADMLPConfig, ADMLPCriterion
from model.config import PlannerConfig
from model.criterion import Criterion
from model.planner import Planner


def planner_forward(
    model, batch: dict, cfg: PlannerConfig, gen: torch.Generator
) -> tuple[dict, torch.Tensor]:
    """The planner on a training batch: (its outputs, prev_used [B], which samples fused their
    previous BEV). That BEV is lifted from the previous keyframe (no gradient), and withheld at
    random so a stream's first frame plans too."""
    b = batch["images"].shape[0]
    prev_bev, has_prev = None, None
    if cfg.temporal:
        keep = (torch.rand(b, generator=gen) >= cfg.prev_bev_drop).float().to(batch["has_prev"].device)
        core = model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model
        with torch.no_grad():
            prev_bev = core.lift_bev(batch["prev_images"], batch["ego2img"])
        has_prev = keep * batch["has_prev"]
    prev_used = has_prev if has_prev is not None else torch.zeros(b, device=batch["images"].device)
    status = batch["ego_status"]
    if "read_status" in batch:  # read off the previous frame (model.read_status): gone when it is
        status = batch["read_status"] * prev_used.view(-1, 1)
    out = model(batch["images"], batch["ego2img"], batch["command"], status, prev_bev, has_prev)
    return out, prev_used


def planner_step(
    model, crit, batch: dict, cfg: PlannerConfig, gen: torch.Generator
) -> dict[str, torch.Tensor]:
    out, prev_used = planner_forward(model, batch, cfg, gen)
    return crit(out, batch | {"prev_used": prev_used})


def ad_mlp_step(model, crit, batch: dict, cfg: ADMLPConfig, gen: torch.Generator) -> dict[str, torch.Tensor]:
    return crit(model(batch["ego_history"], batch["ego_status"], batch["command"]), batch)


@dataclass(frozen=True)
class Family:
    arch: str  # what a checkpoint's "arch" says
    config: type
    network: Callable[..., nn.Module]
    criterion: Callable[..., nn.Module]
    with_images: bool  # training reads the six views
    step: Callable[..., dict] | None  # (model, criterion, batch, config, generator) -> losses
    trainer: str  # the command that trains it


PLANNER = Family("planner", PlannerConfig, Planner, Criterion, True, planner_step, "model.train")
AD_MLP = Family("ad_mlp", ADMLPConfig, ADMLP, ADMLPCriterion, False, ad_mlp_step, "model.train")


def _mllm() -> Family:
    # imported on use: the MLLM's dependencies (transformers) are not needed to plan
    from model.mllm.checkpoint import build_mllm
    from model.mllm.config import MLLMConfig
    from model.mllm.criterion import MLLMCriterion

    return Family("mllm", MLLMConfig, build_mllm, MLLMCriterion, False, None, "model.train_mllm")


FAMILIES: tuple[Family, ...] = (PLANNER, AD_MLP)


def family(arch: str) -> Family:
    """The family a checkpoint's ``arch`` names (checkpoints before the field are planners)."""
    if arch == "mllm":
        return _mllm()
    for f in FAMILIES:
        if f.arch == arch:
            return f
    raise ValueError(f"unknown model family {arch!r}")


def family_of(cfg) -> Family:
    for f in FAMILIES:
        if isinstance(cfg, f.config):
            return f
    raise TypeError(f"no model family has the config {type(cfg).__name__}")
