"""One stage-2 training step: which passes run for which of ``DiMATasks``, and their losses.

The vision planner runs as in stage 1 (the previous keyframe lifted without gradient, withheld
at random); then, if the MLLM trains, the LM reads the planner's own BEAM tokens in up to three
passes: the QA pair (VQA, LLM planning, distillation, future BEV, dual), the scene with BEV tokens
masked (reconstruction) and the edited scene with the edit's QA (scene editing).
"""

from __future__ import annotations

import torch
from torch import Tensor

from model.dima.criterion import DiMACriterion, answer_ce, distill_kl, plan_l1, token_mse
from model.dima.heads import add_features, edit_agents, mask_bev
from model.dima.model import DiMA
from model.families import planner_forward


def dima_step(model: DiMA, crit: DiMACriterion, batch: dict, gen: torch.Generator) -> dict[str, Tensor]:
    """The unweighted losses of one batch (``crit.total`` weighs them)."""
    cfg, tasks = model.cfg, model.cfg.tasks
    out, prev_used = planner_forward(model.planner, batch, model.planner.cfg, gen)  # as stage 1 runs it
    b = batch["images"].shape[0]
    losses = crit.planner(out, batch | {"prev_used": prev_used})
    if not tasks.mllm:
        return losses
    beam, command = model.beam(out), batch["command"]
    keep = (torch.rand(b, generator=gen) >= model.mllm.cfg.scene_drop).float().to(command.device)
    qa = model.read(beam, batch["input_ids"], batch["attention_mask"], batch["tag"], keep, batch)
    llm_plan = model.mllm.plan(qa["ego_features"], command)
    losses |= crit.mllm({"text_logits": qa["text_logits"], "trajectory": llm_plan["trajectory"]}, batch)
    if tasks.distill:  # only where the LLM saw the scene: a blind sample's features hold no scene
        student = model.distill_proj(out["p_vis"])  # [B, H]: the student carries the projection
        losses["distill"] = distill_kl(student, qa["ego_features"], cfg.distill_tau, keep)
    if tasks.future:
        pred = model.future_head(qa["hidden"][:, model.positions("bev")])  # [B, N, 2C]
        pred = pred.unflatten(-1, (2, -1)).transpose(1, 2)  # [B, 2, N, C]
        losses["future"] = token_mse(pred, batch["future_bev"], batch["future_mask"] * keep[:, None])
    if tasks.recon:
        masked, _ = mask_bev(beam["bev"], cfg.mask_ratio, model.mask_token, gen)
        rec = model.read(beam | {"bev": masked})
        pred = model.recon_head(rec["hidden"][:, model.positions("bev")])  # [B, N, C]
        losses["recon"] = token_mse(pred, beam["bev"].detach())
    if tasks.edit:
        losses |= edit_losses(model, out, beam, batch)
    if tasks.dual:
        dual = model.dual(out["p_vis"], qa["ego_features"], command)
        mask = batch["ego_future_mask"]
        vis = plan_l1(dual["trajectory"], batch["ego_future"], mask, keep)
        losses["dual_plan"] = 0.5 * (vis + plan_l1(dual["mllm_trajectory"], batch["ego_future"], mask, keep))
    return losses


def edit_losses(model: DiMA, out: dict, beam: dict, batch: dict) -> dict[str, Tensor]:
    """Scene editing: one agent token added or removed, the LM reads the edited scene with the
    edit's QA; the editing head plans in it (edit_plan) and the language head answers (edit_ce)."""
    classes = out["agent_logits"].shape[-1]
    added = model.add_agent(add_features(batch["edit_box"], batch["edit_cls"], classes))
    agents = edit_agents(beam["agent"], out["agent_logits"].detach(), out["agent_boxes"][..., :2].detach(),
                         batch["edit_kind"], added, batch["edit_box"][:, :2], model.empty_agent,
                         batch["has_edit"])  # fmt: skip
    ed = model.read(beam | {"agent": agents}, batch["edit_ids"], batch["edit_attention_mask"])
    plan = model.edit_plan(ed["hidden"], batch["command"])["trajectory"]
    return {
        "edit_plan": plan_l1(plan, batch["edit_future"], batch["ego_future_mask"], batch["has_edit"]),
        "edit_ce": answer_ce(ed["text_logits"], batch["edit_ids"], batch["edit_answer_mask"]),
    }
