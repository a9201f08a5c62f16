"""The MLLM as the ONNX graphs /ask runs (DESIGN §6), each a module with named tensors in and out:

    scene.onnx    frames (the planner's inputs) -> prefix [B, 2 + S, H] (BOS, scene tokens, PLAN),
                  memory [B, N, C] (the BEV and agent tokens the tag pointer reads), bev (the
                  stream state, as planner.onnx returns it)
    pointer.onnx  tag [B, 4], memory -> token [B, 1, H] (only for MLLMs with a tag pointer)
    decoder.onnx  inputs_embeds [B, T, H], past_key / past_value [L, B, heads, P, D]
                  -> logits [B, T, V], present_key / present_value [L, B, heads, P + T, D]

One decoder graph serves both the prefill (P = 0) and each decode step (T = 1), as the merged
decoders of Hugging Face's ONNX exports do, so the LM's weights are stored once. The decoder is
the ``transformers`` Llama's own modules (norms, projections, rotary embedding, MLP) called with
the KV cache as explicit tensors instead of a ``Cache`` object, which the exporter cannot trace
with a dynamic past length. The token embedding table is saved beside the graphs: the runtime
looks up the prompt's rows itself (the LM's head is tied to it).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from transformers.models.llama.modeling_llama import apply_rotary_pos_emb

from model.mllm.model import MLLM

SCENE_INPUTS = ("images", "ego2img", "command", "prev_bev", "has_prev")
SCENE_OUTPUTS = ("prefix", "memory", "bev")
POINTER_INPUTS, POINTER_OUTPUTS = ("tag", "memory"), ("token",)
DECODER_INPUTS = ("inputs_embeds", "past_key", "past_value")
DECODER_OUTPUTS = ("logits", "present_key", "present_value")


class SceneGraph(nn.Module):
    """forward(images, ego2img, command, prev_bev, has_prev) -> (prefix, memory, bev)."""

    def __init__(self, mllm: MLLM):
        super().__init__()
        self.mllm = mllm.eval()

    def forward(self, images: Tensor, ego2img: Tensor, command: Tensor, prev_bev: Tensor, has_prev: Tensor
                ) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
        beam = self.mllm.beam(images, ego2img, command, prev_bev, has_prev)
        memory = torch.cat([beam["bev"], beam["agent"]], 1)  # [B, bev_tokens + agent_tokens, C]
        return self.mllm.scene_embeds(beam), memory, beam["planner"]["bev_state"]


class PointerGraph(nn.Module):
    """forward(tag [B, 4], memory [B, N, C]) -> token [B, 1, H]: zero where a tag is absent."""

    def __init__(self, mllm: MLLM):
        super().__init__()
        self.pointer = mllm.pointer.eval()

    def forward(self, tag: Tensor, memory: Tensor) -> Tensor:
        return self.pointer(tag, memory)


def plain_lm(mllm: MLLM) -> nn.Module:
    """The LM as a plain ``LlamaForCausalLM``: LoRA adapters, where a pretrained LM has them, merged."""
    lm = mllm.lm
    return lm.merge_and_unload() if hasattr(lm, "merge_and_unload") else lm


class DecoderStep(nn.Module):
    """The causal LM over new positions, given the keys and values of the earlier ones."""

    def __init__(self, lm: nn.Module):
        super().__init__()
        self.lm = lm.eval()
        self.body = lm.model  # LlamaModel: layers, norm, rotary_emb

    def forward(self, inputs_embeds: Tensor, past_key: Tensor, past_value: Tensor
                ) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
        """inputs_embeds [B, T, H]; past_key, past_value [L, B, kv_heads, P, D] (P may be 0).
        Returns logits [B, T, V], present_key and present_value [L, B, kv_heads, P + T, D]."""
        h, keys, values = self.layers(inputs_embeds, past_key, past_value)
        logits = self.lm.lm_head(self.body.norm(h))
        return logits, torch.stack(keys), torch.stack(values)

    def layers(self, inputs_embeds: Tensor, past_key: Tensor, past_value: Tensor, upto: int | None = None
               ) -> tuple[Tensor, list[Tensor], list[Tensor]]:  # fmt: skip
        """The first ``upto`` decoder layers (all by default) over the new positions: their output
        [B, T, H] (before the final norm) and each layer's keys and values [B, kv_heads, P + T, D].
        ``upto`` = layers - 1 gives the penultimate hidden states, what the task heads read."""
        b, t, _ = inputs_embeds.shape
        p = past_key.shape[3]
        pos = torch.arange(t, device=inputs_embeds.device) + p  # absolute positions of the new tokens
        cos, sin = self.body.rotary_emb(inputs_embeds, pos.unsqueeze(0).expand(b, -1))
        # query i (at p + i) sees every key j <= p + i: all the past and the new ones up to itself
        allowed = torch.arange(p + t, device=pos.device).unsqueeze(0) <= pos.unsqueeze(1)  # [T, P + T]
        h, keys, values = inputs_embeds, [], []
        for i, layer in enumerate(self.body.layers[:upto]):
            attn = layer.self_attn
            x = layer.input_layernorm(h)
            q = attn.q_proj(x).view(b, t, -1, attn.head_dim).transpose(1, 2)  # [B, heads, T, D]
            k = attn.k_proj(x).view(b, t, -1, attn.head_dim).transpose(1, 2)  # [B, kv_heads, T, D]
            v = attn.v_proj(x).view(b, t, -1, attn.head_dim).transpose(1, 2)
            q, k = apply_rotary_pos_emb(q, k, cos, sin)
            k, v = torch.cat([past_key[i], k], 2), torch.cat([past_value[i], v], 2)  # [B, kv_heads, P + T, D]
            keys.append(k)
            values.append(v)
            groups = attn.num_key_value_groups  # grouped-query attention: each kv head serves `groups` heads
            k, v = k.repeat_interleave(groups, 1), v.repeat_interleave(groups, 1)
            out = nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=allowed, scale=attn.scaling)
            h = h + attn.o_proj(out.transpose(1, 2).reshape(b, t, -1))  # [B, T, heads * D]
            h = h + layer.mlp(layer.post_attention_layernorm(h))
        return h, keys, values


def cache_shape(lm: nn.Module, batch: int, past: int) -> tuple[int, int, int, int, int]:
    """[L, B, kv_heads, P, D] of the decoder's past_key and past_value."""
    c = lm.config
    head_dim = getattr(c, "head_dim", None) or c.hidden_size // c.num_attention_heads
    return (c.num_hidden_layers, batch, c.num_key_value_heads, past, head_dim)


def embedding_table(lm: nn.Module) -> Tensor:
    """[V, H]: the rows the runtime looks up for prompt and generated tokens."""
    return lm.get_input_embeddings().weight.detach()
