"""The MLLM, top to bottom (DESIGN §4):

    BEAM tokens (bev, agent, map, ego) --Q-formers--> scene tokens [B, 33, H]
    the question's object tag (and the question) + BEV and agent tokens --tag pointer--> [B, 1 + K, H]
    [BOS; scene tokens; PLAN; pointer; prompt + answer tokens] --causal LM (inputs_embeds)--> hidden states
    final hidden states --LM head--> next-token logits (VQA)
    penultimate hidden state at PLAN --3 Linear + ReLU--> 3 commands x 6 waypoints (LLM ego planning)

The scene encoder (a stage-1 ``Planner``) rides along, frozen in this stage, so a checkpoint
answers from camera frames alone; training reads its tokens from a cache (``model.mllm.cache``).
The PLAN token comes after every scene token, so under causal attention it sees the whole scene;
its penultimate hidden state is the MLLM's ego feature that stage 2 distils into ``p_vis``. The
tag pointer's token comes after PLAN, so the plan never depends on the question.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.config import PlannerConfig
from model.mllm.config import MLLMConfig
from model.mllm.grounding import NUM_CLASSES, STATE_SCALE
from model.mllm.lm import build_lm, lm_width
from model.mllm.pointer import TagPointer
from model.mllm.qformer import SceneAdapter
from model.planner import Planner, per_command

BEAM_KEYS = {"bev": "bev_tokens", "agent": "agent_tokens", "map": "map_tokens", "ego": "ego_tokens"}


def surrogate_head(dim: int, out: int) -> nn.Sequential:
    """The paper's task heads: 3 Linear layers with ReLU."""
    return nn.Sequential(nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, out))


class MLLM(nn.Module):
    def __init__(self, cfg: MLLMConfig, planner_cfg: PlannerConfig, pad_id: int, bos_id: int, eos_id: int):
        super().__init__()
        self.cfg, self.planner_cfg = cfg, planner_cfg
        self.bos_id = bos_id
        self.planner = Planner(planner_cfg).requires_grad_(False)  # the scene encoder, frozen here
        self.lm = build_lm(cfg.lm, pad_id, bos_id, eos_id)
        h = lm_width(self.lm)
        self.adapter = SceneAdapter(cfg, h)
        self.plan_token = nn.Parameter(torch.randn(h) * 0.02)
        self.plan_head = surrogate_head(h, cfg.modes * cfg.waypoints * 2)
        self.pointer = self.grounding = None
        if cfg.tag_pointer:
            n = cfg.bev_tokens + cfg.agent_tokens
            self.pointer = TagPointer(n, cfg.token_dim, h, cfg.qformer_layers, cfg.qformer_heads,
                                      question_queries=cfg.question_queries)  # fmt: skip
        elif cfg.question_queries:
            raise ValueError("question queries are the tag pointer's: they need tag_pointer")
        if cfg.tag_grounding:  # training only: the tagged object's class logits, then its state
            if self.pointer is None:
                raise ValueError("tag grounding reads the tag pointer's token: it needs tag_pointer")
            self.grounding = surrogate_head(h, NUM_CLASSES + len(STATE_SCALE))

    @torch.no_grad()
    def beam(self, images: Tensor, ego2img: Tensor, command: Tensor, prev_bev=None, has_prev=None) -> dict:
        """Frames -> the BEAM tokens the Q-formers read (and the planner's own outputs)."""
        self.planner.eval()
        out = self.planner(images, ego2img, command, None, prev_bev, has_prev)
        return {k: out[v] for k, v in BEAM_KEYS.items()} | {"planner": out}

    def scene_embeds(self, beam: dict[str, Tensor], keep: Tensor | None = None) -> Tensor:
        """BEAM tokens -> the LM's first positions [B, 2 + S, H]: BOS, scene tokens, PLAN.
        ``keep`` [B] (0 or 1) zeroes a sample's scene tokens: the "blind" MLLM."""
        scene = self.adapter(beam)  # [B, S, H]
        if keep is not None:
            scene = scene * keep.view(-1, 1, 1).to(scene.dtype)
        b = scene.shape[0]
        emb = self.lm.get_input_embeddings()
        bos = emb(torch.full((b, 1), self.bos_id, dtype=torch.long, device=scene.device))
        plan = self.plan_token.view(1, 1, -1).expand(b, -1, -1).to(scene.dtype)
        return torch.cat([bos, scene, plan], 1)

    def question_vector(self, prompt: Tensor, mask: Tensor | None = None) -> Tensor:
        """The question as the pointer's question queries read it: the mean of its prompt's LM input
        embeddings, prompt [B, T, H] over mask [B, T] (1 on the prompt's tokens; None: all) -> [B, H]."""
        if mask is None:
            return prompt.mean(1)
        m = mask.to(prompt.dtype).unsqueeze(-1)  # [B, T, 1]
        return (prompt * m).sum(1) / m.sum(1).clamp(min=1.0)

    def prefix(
        self, beam: dict[str, Tensor], tag: Tensor | None = None, keep: Tensor | None = None,
        question: Tensor | None = None,
    ) -> Tensor:  # fmt: skip
        """Everything before the text [B, scene_len, H]: ``scene_embeds`` and, with a tag pointer,
        its tokens for ``tag`` [B, 4] (``pointer.question_tags``; None: no question has a tag) and
        ``question`` [B, H] (``question_vector``; read only with question queries)."""
        pre = self.scene_embeds(beam, keep)
        if self.pointer is None:
            return pre
        b = pre.shape[0]
        if tag is None:
            tag = pre.new_zeros(b, 4)
        memory = torch.cat([beam["bev"], beam["agent"]], 1)
        tok = self.pointer(tag.to(pre.dtype), memory, question)  # [B, 1 + K, H]
        if keep is not None:  # blind: the pointer reads the scene too
            tok = tok * keep.view(-1, 1, 1).to(tok.dtype)
        return torch.cat([pre, tok], 1)

    def plan(self, ego_features: Tensor, command: Tensor) -> dict[str, Tensor]:
        """ego_features [B, H] -> trajectories [B, 3, 6, 2] and the commanded trajectory [B, 6, 2]."""
        return per_command(self.plan_head(ego_features), command, self.cfg.modes, self.cfg.waypoints)

    def plan_only(
        self, beam: dict[str, Tensor], command: Tensor, keep: Tensor | None = None
    ) -> dict[str, Tensor]:
        """The LLM planning head without any text: the LM reads [BOS; scene; PLAN] alone (what
        dual mode runs). Returns ego_features [B, H], trajectories [B, 3, 6, 2], trajectory [B, 6, 2]."""
        prefix = self.scene_embeds(beam, keep)
        out = self.lm(inputs_embeds=prefix, output_hidden_states=True)
        ego_features = out.hidden_states[-2][:, -1]
        return {"ego_features": ego_features} | self.plan(ego_features, command)

    def forward(
        self,
        beam: dict[str, Tensor],
        input_ids: Tensor,
        attention_mask: Tensor,
        command: Tensor,
        keep: Tensor | None = None,
        tag: Tensor | None = None,
        answer_mask: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """beam: the BEAM tokens (``beam``'s keys); input_ids / attention_mask [B, T] the text
        after the prefix (prompt then answer, right-padded); command int64 [B]; keep [B] (see
        ``scene_embeds``); tag [B, 4] the question's object tag (``prefix``); answer_mask [B, T] 1 on
        the answer's tokens (needed with question queries: the rest of the text is the question).

        Returns text_logits [B, T, V] (position t predicts input_ids[:, t]), ego_features [B, H]
        (the penultimate hidden state at PLAN), trajectories [B, 3, 6, 2], trajectory [B, 6, 2];
        with tag grounding also tag_cls_logits [B, NUM_CLASSES] and tag_state [B, 6] from the
        penultimate hidden state at the pointer's token, and grounded [B] (1 where the scene was
        seen: keep, or all).
        """
        text = self.lm.get_input_embeddings()(input_ids)  # [B, T, H]
        question = None
        if self.cfg.question_queries:
            if answer_mask is None:
                raise ValueError("question queries read the question: pass answer_mask")
            question = self.question_vector(text, attention_mask * (1 - answer_mask))  # [B, H]
        prefix = self.prefix(beam, tag, keep, question)  # [B, P, H]
        p, at_plan = prefix.shape[1], 1 + self.cfg.scene_tokens
        mask = torch.cat([attention_mask.new_ones(attention_mask.shape[0], p), attention_mask], 1)
        lm = self.lm(
            inputs_embeds=torch.cat([prefix, text], 1), attention_mask=mask, output_hidden_states=True
        )
        hidden = lm.hidden_states[-2]  # [B, P + T, H], penultimate
        ego_features = hidden[:, at_plan]  # [B, H] at PLAN
        text_logits = lm.logits[:, p - 1 : -1]  # [B, T, V]: shifted so position t predicts token t
        out = {"text_logits": text_logits, "ego_features": ego_features} | self.plan(ego_features, command)
        if self.grounding is not None:  # the tag's token comes right after PLAN
            g = self.grounding(hidden[:, at_plan + 1])  # [B, NUM_CLASSES + 6]
            grounded = prefix.new_ones(prefix.shape[0]) if keep is None else keep.to(prefix.dtype)
            out |= {
                "tag_cls_logits": g[:, :NUM_CLASSES],
                "tag_state": g[:, NUM_CLASSES:],
                "grounded": grounded,
            }
        return out
