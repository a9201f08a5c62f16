"""The MLLM's losses, unweighted (DETR's habit); ``MLLMLossWeights`` weighs them."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from model.mllm.config import MLLMConfig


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
        return {"lm_ce": lm_ce, "llm_plan_l1": err.sum() / (2 * mask.sum()).clamp(min=1)}

    def total(self, losses: dict[str, Tensor]) -> Tensor:
        return sum(getattr(self.weights, k) * v for k, v in losses.items())
