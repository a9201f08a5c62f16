"""Question queries: tag-pointer queries steered by the question itself (model/mllm/pointer.py)."""

from dataclasses import replace

import pytest
import torch

from model.mllm.data import encode_pair
from model.mllm.generate import Sampling, generate, greedy_batch
from model.mllm.model import MLLM
from model.mllm.pointer import question_tags
from model.mllm.prompt import prompt_text
from tests.model.mllm.test_model import PLANNER, beam, small, tok  # noqa: F401 (tok: a fixture)

K = 3


def make_asking(tok, k: int = K) -> MLLM:  # noqa: F811
    torch.manual_seed(0)
    cfg = replace(small(len(tok)), question_queries=k)
    return MLLM(cfg, PLANNER, tok.pad_token_id, tok.bos_token_id, tok.eos_token_id).eval()


def question(m: MLLM, tok, q: str) -> torch.Tensor:  # noqa: F811
    ids = torch.tensor([tok.encode(prompt_text(q), add_special_tokens=False)])
    return m.question_vector(m.lm.get_input_embeddings()(ids))


def test_the_question_steers_its_tokens_and_nothing_before_them(tok):  # noqa: F811
    m = make_asking(tok)
    x = {k: v[:1] for k, v in beam(2).items()}
    tag = question_tags(["Is object 3 a car?"])
    with torch.no_grad():
        a = m.prefix(x, tag, question=question(m, tok, "Is object 3 a car?"))
        b = m.prefix(x, tag, question=question(m, tok, "Is object 41 a car?"))
        blind = m.prefix(x, tag, keep=torch.zeros(1), question=question(m, tok, "Is object 3 a car?"))
    n = m.cfg.scene_len
    assert a.shape == (1, n, 64) and n == 2 + m.cfg.scene_tokens + 1 + K
    at = 2 + m.cfg.scene_tokens  # BOS, scene, PLAN: the question never reaches the plan's positions
    assert torch.equal(a[:, :at], b[:, :at])
    assert torch.equal(a[:, at], torch.zeros_like(a[:, at]))  # no tag: the tag's token stays zero
    assert not torch.allclose(a[:, at + 1 :], b[:, at + 1 :])  # the question's tokens follow it
    assert torch.equal(blind[:, at:], torch.zeros_like(blind[:, at:]))  # blind: they see no scene


def test_training_reads_the_question_and_never_the_answer(tok):  # noqa: F811
    m = make_asking(tok)
    x = beam(2)
    q = "Is object 3 a car?"
    pairs = [encode_pair(tok, q, a, 96) for a in ("Yes, it is a car.", "No.")]
    t = max(len(i) for i, _ in pairs)
    ids = torch.full((2, t), tok.pad_token_id)
    attn, ans = torch.zeros(2, t, dtype=torch.long), torch.zeros(2, t, dtype=torch.long)
    for j, (i, a) in enumerate(pairs):
        ids[j, : len(i)], attn[j, : len(i)], ans[j, : len(a)] = torch.tensor(i), 1, torch.tensor(a)
    x = {k: v[:1].expand(2, -1, -1) for k, v in x.items()}  # one scene, two answers
    with torch.no_grad():
        out = m(x, ids, attn, torch.tensor([0, 0]), tag=question_tags([q] * 2), answer_mask=ans)
        prompt = int((ans[0] == 0).sum())
        # the same question, so the same prefix and the same logits up to the answer's first token
        # (text_logits[:, t] predicts token t)
        logits = out["text_logits"][:, : prompt + 1]
        assert torch.allclose(logits[0], logits[1], atol=1e-5)
        # and what training sees is what answering sees: the prompt alone, pooled the same way
        one = {k: v[:1] for k, v in x.items()}
        pre = m.prefix(one, question_tags([q]), question=question(m, tok, q))
        text = m.lm.get_input_embeddings()(ids[:1, :prompt])
        ref = m.lm(inputs_embeds=torch.cat([pre, text], 1)).logits[0, -1]
    assert torch.allclose(out["text_logits"][0, prompt], ref, atol=1e-4)
    with pytest.raises(ValueError, match="answer_mask"):
        m(x, ids, attn, torch.tensor([0, 0]), tag=question_tags([q] * 2))


def test_answers_agree_with_and_without_cache_and_batched(tok):  # noqa: F811
    m = make_asking(tok)
    x = {k: v[:1] for k, v in beam(1, seed=3).items()}
    q = "Is object 7 a car?"
    s = Sampling(max_new_tokens=6, ignore_eos=True)
    cached = generate(m, x, q, tok, s)
    assert cached["tokens"] == generate(m, x, q, tok, s, use_cache=False)["tokens"]
    ids = torch.tensor([tok.encode(prompt_text(q), add_special_tokens=False)])
    assert cached["prompt_tokens"] == m.cfg.scene_len + ids.shape[1]
    batched = greedy_batch(m, x, ids, eos_id=-1, max_new_tokens=6, tags=question_tags([q]))
    assert batched[0] == cached["tokens"]


def test_question_queries_need_the_pointer(tok):  # noqa: F811
    cfg = replace(small(len(tok)), question_queries=2, tag_pointer=False)
    with pytest.raises(ValueError, match="tag_pointer"):
        MLLM(cfg, PLANNER, tok.pad_token_id, tok.bos_token_id, tok.eos_token_id)
