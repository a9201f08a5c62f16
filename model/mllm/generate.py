"""Answering with the MLLM: prefill ``[BOS; scene; PLAN; prompt]`` once, then one token a step
from the KV cache (greedy, or sampled with temperature, top-k and top-p from a seeded generator).
``use_cache=False`` recomputes the whole sequence each step: slower, and the reference the cached
path is tested against."""

from __future__ import annotations

import time

import torch
from torch import Tensor

from model.mllm.pointer import question_tags
from model.mllm.prompt import prompt_text
from model.mllm.sampling import Sampling


def next_token(logits: Tensor, s: Sampling, gen: torch.Generator | None) -> int:
    """logits [V] -> the next token id."""
    if s.temperature <= 0:
        return int(logits.argmax())
    logits = logits.float() / s.temperature
    if s.top_k > 0:
        kth = torch.topk(logits, min(s.top_k, logits.numel())).values[-1]
        logits = logits.masked_fill(logits < kth, float("-inf"))
    probs = torch.softmax(logits, -1)
    if s.top_p < 1.0:
        sorted_p, order = probs.sort(descending=True)
        cut = sorted_p.cumsum(0) - sorted_p >= s.top_p  # keep the smallest head whose mass reaches top_p
        sorted_p = sorted_p.masked_fill(cut, 0.0)
        probs = torch.zeros_like(probs).scatter(0, order, sorted_p)
    return int(torch.multinomial(probs / probs.sum(), 1, generator=gen))


@torch.no_grad()
def generate(
    mllm, beam: dict[str, Tensor], question: str, tokenizer, s: Sampling = Sampling(), use_cache: bool = True,
    keep: Tensor | None = None,
) -> dict:  # fmt: skip
    """Answer ``question`` about one scene (``beam`` tensors with batch 1).

    Returns text, token ids, finish_reason (``stop``: EOS or a stop string; ``length``),
    prompt_tokens, completion_tokens, ttft_s (prefill and first token) and total_s.
    """
    mllm.eval()
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(s.seed) if s.seed is not None else None
    prompt = torch.tensor([tokenizer.encode(prompt_text(question), add_special_tokens=False)])
    emb = mllm.lm.get_input_embeddings()
    text = emb(prompt)  # [1, T, H]
    pre = mllm.prefix(beam, question_tags([question]), keep, mllm.question_vector(text))
    seq = torch.cat([pre, text], 1)  # [1, P + T, H]
    out = mllm.lm(inputs_embeds=seq, use_cache=use_cache)
    cache = out.cache if use_cache else None
    tokens: list[int] = []
    finish, ttft = "length", None
    for _ in range(s.max_new_tokens):
        tok = next_token(out.logits[0, -1], s, gen)
        ttft = ttft if ttft is not None else time.perf_counter() - t0
        if tok == tokenizer.eos_token_id and not s.ignore_eos:
            finish = "stop"
            break
        tokens.append(tok)
        text = tokenizer.decode(tokens)
        if any(x in text for x in s.stop):
            finish = "stop"
            break
        step = emb(torch.tensor([[tok]]))
        if use_cache:
            out = mllm.lm(inputs_embeds=step, cache=cache, use_cache=True)
            cache = out.cache
        else:
            seq = torch.cat([seq, step], 1)
            out = mllm.lm(inputs_embeds=seq, use_cache=False)
    text = tokenizer.decode(tokens).strip()
    for x in s.stop:  # a stop string ends the answer and is not part of it
        if x in text:
            text = text[: text.index(x)]
    return {
        "text": text,
        "tokens": tokens,
        "finish_reason": finish,
        "prompt_tokens": int(prompt.shape[1]) + mllm.cfg.scene_len,
        "completion_tokens": len(tokens),
        "ttft_s": ttft if ttft is not None else time.perf_counter() - t0,
        "total_s": time.perf_counter() - t0,
    }


@torch.no_grad()
def greedy_batch(
    mllm,
    beam: dict[str, Tensor],
    prompts: Tensor,
    eos_id: int,
    max_new_tokens: int,
    keep: Tensor | None = None,
    tags: Tensor | None = None,
) -> list[list[int]]:
    """Greedy answers for B scenes at once; ``prompts`` [B, T] are token ids of one length (the
    caller groups questions by length), so no padding and exactly ``generate``'s greedy tokens;
    ``tags`` [B, 4] the questions' object tags (``pointer.question_tags``)."""
    mllm.eval()
    emb = mllm.lm.get_input_embeddings()
    text = emb(prompts)  # [B, T, H]
    pre = mllm.prefix(beam, tags, keep, mllm.question_vector(text))
    out = mllm.lm(inputs_embeds=torch.cat([pre, text], 1), use_cache=True)
    b = prompts.shape[0]
    tokens = torch.zeros((b, 0), dtype=torch.long)
    done = torch.zeros(b, dtype=torch.bool)
    for _ in range(max_new_tokens):
        nxt = out.logits[:, -1].argmax(-1)  # [B]
        tokens = torch.cat([tokens, nxt[:, None]], 1)
        done |= nxt == eos_id
        if done.all():
            break
        out = mllm.lm(inputs_embeds=emb(nxt[:, None]), cache=out.cache, use_cache=True)
    answers = []
    for row in tokens.tolist():
        answers.append(row[: row.index(eos_id)] if eos_id in row else row)
    return answers
