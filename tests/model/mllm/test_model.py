from dataclasses import replace

import pytest
import torch

from model.config import TINY
from model.mllm.config import LMConfig, MLLMConfig
from model.mllm.criterion import MLLMCriterion
from model.mllm.data import encode_pair, make_collate
from model.mllm.generate import Sampling, generate, greedy_batch
from model.mllm.model import MLLM
from model.mllm.pointer import question_tag
from model.mllm.qformer import KINDS
from model.mllm.tokenizer import train_tokenizer

PLANNER = replace(TINY, image_size=(32, 48))


def small(vocab: int) -> MLLMConfig:
    return MLLMConfig(lm=LMConfig(hidden=64, layers=2, heads=2, ffn=128, vocab_size=vocab), scene_drop=0.0)


def beam(b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    sizes = {"bev": 200, "agent": 24, "map": 16, "ego": 1}
    return {k: torch.randn(b, n, 128, generator=g) for k, n in sizes.items()}


@pytest.fixture(scope="module")
def tok():
    texts = [f"Is object {i} a car? Yes, it is a car about {i} m away." for i in range(50)]
    return train_tokenizer(texts, vocab_size=300)


def sample(tok, scene: dict, q: str, a: str, i: int = 0) -> dict:
    ids, mask = encode_pair(tok, q, a, 96)
    return {
        "beam": scene,
        "input_ids": torch.tensor(ids),
        "answer_mask": torch.tensor(mask),
        "command": torch.tensor(2),
        "ego_future": torch.zeros(6, 2),
        "ego_future_mask": torch.ones(6, dtype=torch.bool),
        "tag": torch.tensor(question_tag(q)),
        "index": torch.tensor(i),
    }


def make(tok) -> MLLM:
    torch.manual_seed(0)
    return MLLM(small(len(tok)), PLANNER, tok.pad_token_id, tok.bos_token_id, tok.eos_token_id)


def test_scene_tokens_have_fixed_length_and_each_kind_matters(tok):
    m = make(tok).eval()
    cfg = m.cfg
    x = beam(2)
    pre = m.scene_embeds(x)
    assert pre.shape == (2, 2 + cfg.scene_tokens, 64)
    assert cfg.scene_tokens == cfg.bev_queries + cfg.agent_queries + cfg.map_queries + cfg.ego_queries
    assert m.prefix(x).shape == (2, cfg.scene_len, 64) and cfg.scene_len == 3 + cfg.scene_tokens
    for k in KINDS:
        y = dict(x)
        y[k] = x[k] + 1.0
        assert not torch.allclose(m.scene_embeds(y), pre), k
    blind = m.scene_embeds(x, keep=torch.zeros(2))
    assert torch.equal(blind[:, 1:-1], torch.zeros_like(blind[:, 1:-1]))


def test_loss_is_on_answer_tokens_only(tok):
    m = make(tok)
    one = {k: v[0] for k, v in beam(1).items()}
    batch = make_collate(tok.pad_token_id)([sample(tok, one, "Is object 3 a car?", "Yes, it is a car.")])
    _, mask = encode_pair(tok, "Is object 3 a car?", "Yes, it is a car.", 96)
    out = m(batch["beam"], batch["input_ids"], batch["attention_mask"], batch["command"])
    crit = MLLMCriterion(m.cfg)
    base = crit(out, batch)["lm_ce"]
    n_prompt = mask.index(1)
    poked = dict(out)
    poked["text_logits"] = out["text_logits"].clone()
    poked["text_logits"][:, :n_prompt] += torch.randn_like(poked["text_logits"][:, :n_prompt]) * 5
    assert torch.allclose(crit(poked, batch)["lm_ce"], base)
    poked["text_logits"][:, n_prompt:] += torch.randn_like(poked["text_logits"][:, n_prompt:]) * 5
    assert not torch.allclose(crit(poked, batch)["lm_ce"], base)


def test_overfits_16_pairs_and_kv_cache_matches_full_recompute(tok):
    torch.manual_seed(0)
    m = make(tok)
    qas = [(f"Is object {i} a car?", f"Yes, it is a car about {i} m away.") for i in range(16)]
    scenes = beam(16, seed=1)
    samples = [sample(tok, {k: v[i] for k, v in scenes.items()}, q, a, i) for i, (q, a) in enumerate(qas)]
    batch = make_collate(tok.pad_token_id)(samples)
    crit = MLLMCriterion(m.cfg)
    opt = torch.optim.AdamW([p for p in m.parameters() if p.requires_grad], lr=3e-3)
    m.train()
    for _ in range(300):  # until the answers are learnt: lm_ce falls under 0.01 by about step 140
        out = m(batch["beam"], batch["input_ids"], batch["attention_mask"], batch["command"])
        losses = crit(out, batch)
        opt.zero_grad()
        crit.total(losses).backward()
        opt.step()
        if losses["lm_ce"].item() < 0.01:
            break
    m.eval()
    for i, (q, a) in enumerate(qas):
        one = {k: v[i : i + 1] for k, v in scenes.items()}
        cached = generate(m, one, q, tok, Sampling(max_new_tokens=24))
        assert cached["text"] == a and cached["finish_reason"] == "stop"
        if i < 4:
            full = generate(m, one, q, tok, Sampling(max_new_tokens=24), use_cache=False)
            assert full["tokens"] == cached["tokens"]
    # the batched evaluation decoder gives generate's greedy tokens
    prompts = [tok.encode(f"Question: {q}\nAnswer:", add_special_tokens=False) for q, _ in qas[:10]]
    same = [i for i in range(10) if len(prompts[i]) == len(prompts[0])]
    got = greedy_batch(m, {k: v[same] for k, v in scenes.items()}, torch.tensor([prompts[i] for i in same]),
                       tok.eos_token_id, 24)  # fmt: skip
    assert [tok.decode(g).strip() for g in got] == [qas[i][1] for i in same]


def test_sampling_is_seeded_and_respects_top_k(tok):
    m = make(tok).eval()
    one = beam(1)
    s = Sampling(max_new_tokens=12, temperature=1.0, top_p=0.9, top_k=20, seed=7)
    a, b = generate(m, one, "Is object 1 a car?", tok, s), generate(m, one, "Is object 1 a car?", tok, s)
    assert a["tokens"] == b["tokens"]
    c = generate(m, one, "Is object 1 a car?", tok, replace(s, seed=8))
    assert c["tokens"] != a["tokens"]
    greedy = generate(m, one, "Is object 1 a car?", tok, Sampling(max_new_tokens=12))
    top1 = generate(m, one, "Is object 1 a car?", tok, replace(s, top_k=1))
    assert top1["tokens"] == greedy["tokens"]  # top-k 1 is greedy whatever the temperature


def test_plan_head_shapes_and_command(tok):
    m = make(tok).eval()
    out = m.plan_only(beam(3), torch.tensor([0, 1, 2]))
    assert out["trajectories"].shape == (3, 3, 6, 2) and out["ego_features"].shape == (3, 64)
    for b in range(3):
        assert torch.equal(out["trajectory"][b], out["trajectories"][b, b])
