"""Stage 2's losses (DETR's habit): every loss unweighted, in one dict; ``DiMACriterion.total``
weighs them with the planner's, the MLLM's and stage 2's own weight dataclasses."""

from __future__ import annotations

from dataclasses import asdict

import torch.nn.functional as F
from torch import Tensor, nn

from model.criterion import Criterion, weight_key
from model.dima.config import DiMAConfig
from model.mllm.config import MLLMConfig
from model.mllm.criterion import MLLMCriterion


def distill_kl(student: Tensor, teacher: Tensor, tau: float = 1.0, weight: Tensor | None = None) -> Tensor:
    """KL(P_teacher || P_student), each P a softmax over the channels of features [B, C] at
    temperature ``tau`` (times tau^2, so the gradient scale does not depend on it); mean over
    the batch, weighted by ``weight`` [B] if given. Zero for identical features.

    Each sample's features are standardised over their channels first, so that ``tau`` sets the
    softmax's sharpness whatever the width's scale (an LM's hidden states and ``p_vis`` differ
    in scale by training, not by meaning). The teacher is detached: it teaches and is not pulled
    toward the student (the pilot let both move, and the term collapsed to 0.01 without moving
    the planner)."""
    log_s = F.log_softmax(F.layer_norm(student, student.shape[-1:]) / tau, -1)
    log_t = F.log_softmax(F.layer_norm(teacher.detach(), teacher.shape[-1:]) / tau, -1)
    kl = (log_t.exp() * (log_t - log_s)).sum(-1) * tau**2  # [B]
    return weighted_mean(kl, weight)


def weighted_mean(values: Tensor, weight: Tensor | None) -> Tensor:
    """Mean of per-sample values [B]; with ``weight`` [B], over the weighted samples (0 if none)."""
    if weight is None:
        return values.mean()
    return (values * weight).sum() / weight.sum().clamp(min=1e-6)


def token_mse(pred: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
    """Squared error of tokens pred, target [B, ..., N, C], mean over channels and tokens, then
    over samples weighted by ``weight`` [B, ...]. About zero for a perfect prediction."""
    per = (pred - target).pow(2).mean((-1, -2))  # [B, ...]
    if weight is None:
        return per.mean()
    return (per * weight).sum() / weight.sum().clamp(min=1e-6)


def plan_l1(trajectory: Tensor, target: Tensor, mask: Tensor, weight: Tensor | None = None) -> Tensor:
    """L1 of trajectory [B, 6, 2] against target [B, 6, 2] on the valid waypoints mask [B, 6],
    per sample, then weighted over samples by ``weight`` [B]."""
    m = mask.float().unsqueeze(-1)
    per = ((trajectory - target).abs() * m).sum((1, 2)) / (2 * m.sum((1, 2))).clamp(min=1)  # [B]
    return weighted_mean(per, weight)


def answer_ce(logits: Tensor, input_ids: Tensor, answer_mask: Tensor) -> Tensor:
    """Next-token cross-entropy on the answer tokens: logits [B, T, V], ids and mask [B, T]."""
    target = input_ids.masked_fill(~answer_mask.bool(), -100)
    if not answer_mask.any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits.flatten(0, 1), target.flatten(), ignore_index=-100)


class DiMACriterion(nn.Module):
    def __init__(self, cfg: DiMAConfig, planner: Criterion, mllm_cfg: MLLMConfig):
        super().__init__()
        self.cfg, self.planner, self.mllm = cfg, planner, MLLMCriterion(mllm_cfg)
        # one weight per loss name: the three dataclasses share none
        self.weights = asdict(planner.weights) | asdict(mllm_cfg.weights) | asdict(cfg.weights)

    def total(self, losses: dict[str, Tensor]) -> Tensor:
        return sum(self.weights[weight_key(k)] * v for k, v in losses.items())
