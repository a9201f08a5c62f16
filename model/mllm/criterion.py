"""The MLLM's losses, unweighted (DETR's habit); ``MLLMLossWeights`` weighs them."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from model.mllm.config import MLLMConfig
from model.mllm.grounding import IGNORE


class MLLMCriterion(nn.Module):
    def __init__(self, cfg: MLLMConfig):
        super().__init__()
        self.weights = cfg.weights

    def forward(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """lm_ce: next-token cross-entropy on the answer tokens only (``answer_mask``; the prompt
        carries no loss); llm_plan_l1: the LLM planning head's commanded mode against the expert."""
        logits = out["text_logits"]  # [B, T, V]
        target = batch["input_ids"].masked_fill(~batch["answer_mask"].bool(), -100)  # [B, T]
        lm_ce = F.cross_entropy(logits.flatten(0, 1), target.flatten(), ignore_index=-100)
        mask = batch["ego_future_mask"].float().unsqueeze(-1)  # [B, 6, 1]
        err = (out["trajectory"] - batch["ego_future"]).abs() * mask
        losses = {"lm_ce": lm_ce, "llm_plan_l1": err.sum() / (2 * mask.sum()).clamp(min=1)}
        if "tag_cls_logits" in out:
            losses |= self.grounding(out, batch)
        return losses

    @staticmethod
    def grounding(out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """tag_cls_ce: the tagged object's class; tag_state_l1: its scaled state (``grounding.py``).
        Only questions with a tag whose pointer token saw the scene count (a blind sample's token
        is zero, and a question without a tag has nothing to ground)."""
        seen = out["grounded"] > 0  # [B]
        target = batch["tag_cls"].masked_fill(~seen, IGNORE)  # [B]
        ce = F.cross_entropy(out["tag_cls_logits"], target, ignore_index=IGNORE, reduction="sum")
        n = (target != IGNORE).sum().clamp(min=1)
        mask = batch["tag_state_mask"] * seen.unsqueeze(-1).float()  # [B, 6]
        l1 = ((out["tag_state"] - batch["tag_state"]).abs() * mask).sum() / mask.sum().clamp(min=1)
        return {"tag_cls_ce": ce / n, "tag_state_l1": l1}

    def total(self, losses: dict[str, Tensor]) -> Tensor:
        return sum(getattr(self.weights, k) * v for k, v in losses.items())
