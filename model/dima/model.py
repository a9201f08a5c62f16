"""DiMA, top to bottom (paper §3, DESIGN §4):

    frames --scene encoder + planning transformer (the vision planner)--> BEAM tokens, p_vis, plan
    BEAM tokens --the MLLM (Q-formers, causal LM)--> penultimate hidden states
        at PLAN: the LLM's ego features --> the LLM planning head; taught to p_vis (projected)
        at the BEV positions --> masked-BEV reconstruction, future BEV (t+1, t+2)
        at the agent positions, after an agent is added or removed --> the edited scene's plan
    dual: max(p_vis, LLM ego features) --> both planning heads
    a study: a privileged teacher also reads true labels at PLAN in training (model.dima.privileged)

One scene encoder serves both branches and trains with every loss; the vision planner alone
plans afterwards (``planner``, a stage-1 ``Planner`` in every respect), so it ships as one.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.dima.config import DiMAConfig
from model.dima.heads import ADD_FEATURES, BevDecoder
from model.dima.privileged import PrivilegedInput
from model.mllm.lm import lm_width
from model.mllm.model import BEAM_KEYS, MLLM, surrogate_head
from model.planner import per_command


class DiMA(nn.Module):
    def __init__(self, cfg: DiMAConfig, mllm: MLLM):
        super().__init__()
        if mllm.cfg.question_queries:  # ``read`` passes no question vector: they would read none
            raise ValueError("DiMA reads the MLLM's prefix without the question: no question queries")
        self.cfg, self.mllm = cfg, mllm
        self.planner = mllm.planner.requires_grad_(True)  # the MLLM's tokenizer, trained from here on
        p, m = self.planner.cfg, mllm.cfg
        h = lm_width(mllm.lm)
        self.to_vis = nn.Linear(h, p.dim)  # LLM ego features -> p_vis's width: dual's vision-head pooling
        self.to_llm = nn.Linear(p.dim, h)  # p_vis -> the LM's width: dual's pooling for the LLM head
        self.distill_proj = nn.Linear(p.dim, h)  # p_vis -> the LM's width, where the LLM teaches it
        self.mask_token = nn.Parameter(torch.zeros(p.dim))
        self.recon_head = BevDecoder(m.bev_tokens, h, p.dim, m.qformer_heads)
        self.future_head = BevDecoder(m.bev_tokens, h, p.dim, m.qformer_heads, outputs=2)
        self.add_agent = nn.Linear(ADD_FEATURES, p.dim)  # an added agent's token (paper: a linear layer)
        self.empty_agent = nn.Parameter(torch.zeros(p.dim))  # what a removed agent's slot holds
        self.edit_head = surrogate_head(h, m.modes * m.waypoints * 2)
        if cfg.privileged:  # from zero: the MLLM it starts from reads as it did
            self.privileged = PrivilegedInput(h, cfg.privileged_teacher, cfg.privileged_agents)

    def positions(self, kind: str) -> slice:
        """Where the Q-former of ``kind`` (bev, agent) puts its tokens in the LM's sequence: after BOS,
        in ``model.mllm.qformer.KINDS`` order (bev, agent, map, ego)."""
        m = self.mllm.cfg
        start = {"bev": 1, "agent": 1 + m.bev_queries}[kind]
        return slice(start, start + {"bev": m.bev_queries, "agent": m.agent_queries}[kind])

    @staticmethod
    def beam(planner_out: dict[str, Tensor]) -> dict[str, Tensor]:
        """The planner's outputs -> the BEAM tokens the Q-formers read (with their gradients)."""
        return {k: planner_out[v] for k, v in BEAM_KEYS.items()}

    def read(
        self,
        beam: dict[str, Tensor],
        input_ids: Tensor | None = None,
        attention_mask: Tensor | None = None,
        tag: Tensor | None = None,
        keep: Tensor | None = None,
        labels: dict[str, Tensor] | None = None,
    ) -> dict[str, Tensor]:
        """One LM pass over [prefix; text]: beam as ``beam``; input_ids, attention_mask [B, T] the
        text (None: the scene alone); tag [B, 4]; keep [B] (``MLLM.scene_embeds``); labels, the
        batch's true labels, which a privileged teacher reads at PLAN and any other ignores.

        Returns hidden [B, P + T, H] (penultimate layer), ego_features [B, H] (hidden at PLAN) and,
        with text, text_logits [B, T, V] (position t predicts input_ids[:, t]).
        """
        mllm = self.mllm
        embeds = mllm.prefix(beam, tag, keep)  # [B, P, H]
        p, plan_at = embeds.shape[1], 1 + mllm.cfg.scene_tokens
        if labels is not None and self.cfg.privileged:
            at_plan = torch.zeros_like(embeds)
            at_plan[:, plan_at] = self.privileged(labels)
            embeds = embeds + at_plan
        mask = None
        if input_ids is not None:
            embeds = torch.cat([embeds, mllm.lm.get_input_embeddings()(input_ids)], 1)
            mask = torch.cat([attention_mask.new_ones(attention_mask.shape[0], p), attention_mask], 1)
        out = mllm.lm(inputs_embeds=embeds, attention_mask=mask, output_hidden_states=True)
        hidden = out.hidden_states[-2]
        res = {"hidden": hidden, "ego_features": hidden[:, plan_at]}
        if input_ids is not None:
            res["text_logits"] = out.logits[:, p - 1 : -1]
        return res

    def edit_plan(self, hidden: Tensor, command: Tensor) -> dict[str, Tensor]:
        """The scene-editing head: hidden [B, L, H] of the edited scene -> its plan (trajectory [B, 6, 2])."""
        m = self.mllm.cfg
        pooled = hidden[:, self.positions("agent")].mean(1)  # [B, H]
        return per_command(self.edit_head(pooled), command, m.modes, m.waypoints)

    def dual(self, p_vis: Tensor, ego_features: Tensor, command: Tensor) -> dict[str, Tensor]:
        """Dual mode (§3.5): p_vis [B, C] and the LLM ego features [B, H] max-pooled elementwise (each
        in the other's width) and fed to both planning heads. Returns trajectory (the vision head's)
        and mllm_trajectory, [B, 6, 2] each."""
        vis = self.planner.head.plan_from(torch.maximum(p_vis, self.to_vis(ego_features)), command)
        llm = self.mllm.plan(torch.maximum(ego_features, self.to_llm(p_vis)), command)
        return {"trajectory": vis["trajectory"], "mllm_trajectory": llm["trajectory"]}
