"""Stage 2's losses and token edits on hand-made tensors: each loss about zero for a perfect
prediction and growing with the error, the KL zero for identical features, masking and editing
changing only what they say, and dual's max-pool as computed by hand."""

from dataclasses import replace

import pytest
import torch

from model.config import TINY
from model.dima.config import DiMAConfig
from model.dima.criterion import answer_ce, distill_kl, plan_l1, token_mse
from model.dima.heads import edit_agents, mask_bev
from model.dima.model import DiMA
from model.mllm.checkpoint import build_mllm
from model.mllm.config import LMConfig, MLLMConfig


def test_distill_kl_is_zero_for_identical_features_and_grows_with_the_gap():
    torch.manual_seed(0)
    f = torch.randn(4, 16)
    assert distill_kl(f, f.clone()).item() == pytest.approx(0.0, abs=1e-6)
    gaps = [distill_kl(f + s * torch.randn(4, 16, generator=torch.Generator().manual_seed(1)), f).item()
            for s in (0.1, 0.5, 2.0)]  # fmt: skip
    assert 0 < gaps[0] < gaps[1] < gaps[2]
    # a shift of every channel by the same amount leaves a softmax, hence the KL, unchanged
    assert distill_kl(f + 3.0, f).item() == pytest.approx(0.0, abs=1e-5)
    # weighted: a sample of weight 0 does not count
    far = f.clone()
    far[0] += 5 * torch.randn(16)
    assert distill_kl(far, f, weight=torch.tensor([0.0, 1, 1, 1])).item() == pytest.approx(0.0, abs=1e-6)


def test_distill_kl_teaches_the_student_only_whatever_the_features_scale():
    torch.manual_seed(0)
    student = torch.randn(4, 16, requires_grad=True)
    teacher = torch.randn(4, 16, requires_grad=True)
    distill_kl(student, teacher).backward()
    assert teacher.grad is None and student.grad.abs().sum() > 0
    # the temperature sets the softmax's sharpness, not the width's magnitude: a student 10x the
    # teacher's scale matches it, one of another pattern does not
    f = torch.randn(4, 16)
    assert distill_kl(10 * f, f).item() == pytest.approx(0.0, abs=1e-5)
    assert distill_kl(10 * torch.randn(4, 16), f).item() > 0.1


def test_token_mse_and_plan_l1_are_zero_when_perfect_and_grow_with_the_error():
    target = torch.randn(2, 2, 10, 8)
    assert token_mse(target, target).item() == 0.0
    assert token_mse(target + 0.1, target).item() < token_mse(target + 1.0, target).item()
    assert token_mse(target + 1.0, target).item() == pytest.approx(1.0)
    # the future mask [B, 2]: a missing t+2 carries no loss however wrong
    wrong = target.clone()
    wrong[:, 1] += 100
    assert token_mse(wrong, target, torch.tensor([[1.0, 0.0], [1.0, 0.0]])).item() == pytest.approx(0.0)
    gt, mask = torch.randn(3, 6, 2), torch.ones(3, 6, dtype=torch.bool)
    assert plan_l1(gt, gt, mask).item() == 0.0
    assert plan_l1(gt + 0.5, gt, mask).item() == pytest.approx(0.5)
    mask[:, 3:] = False
    shifted = gt.clone()
    shifted[:, 3:] += 10  # only masked waypoints are wrong
    assert plan_l1(shifted, gt, mask).item() == 0.0


def test_answer_ce_reads_the_answer_tokens_only():
    ids = torch.tensor([[1, 2, 3, 4]])
    answer = torch.tensor([[0, 0, 1, 1]])
    good = torch.full((1, 4, 5), -20.0)
    good[0, torch.arange(4), ids[0]] = 20.0
    assert answer_ce(good, ids, answer).item() == pytest.approx(0.0, abs=1e-6)
    bad_prompt = good.clone()
    bad_prompt[0, :2] = 0.0  # wrong where the prompt is: no loss there
    assert answer_ce(bad_prompt, ids, answer).item() == pytest.approx(0.0, abs=1e-6)
    assert answer_ce(good, ids, torch.zeros_like(answer)).item() == 0.0  # no edit: no loss


def test_mask_bev_replaces_exactly_the_share_it_says():
    bev, token = torch.randn(3, 200, 8), torch.full((8,), 7.0)
    masked, which = mask_bev(bev, 0.3, token, torch.Generator().manual_seed(0))
    assert which.sum(1).tolist() == [60, 60, 60]
    assert torch.equal(masked[~which], bev[~which])
    assert (masked[which] == 7.0).all()
    other, _ = mask_bev(bev, 0.3, token, torch.Generator().manual_seed(1))
    assert not torch.equal(other, masked)  # drawn anew per seed


def test_edit_agents_changes_one_slot_of_the_active_samples_only():
    b, a, c = 3, 5, 4
    tokens = torch.randn(b, a, c)
    logits = torch.full((b, a, 2), 3.0)
    logits[:, 2] = -5.0  # slot 2 is the emptiest
    centres = torch.arange(a, dtype=torch.float32).view(1, a, 1).expand(b, a, 2) * 10  # slot k at (10k, 10k)
    kind = torch.tensor([0, 1, 1])  # add, remove, remove
    added = torch.full((b, c), 9.0)
    removed_xy = torch.tensor([[0.0, 0.0], [31.0, 29.0], [0.0, 0.0]])  # nearest slot 3 for sample 1
    empty = torch.full((c,), -1.0)
    out = edit_agents(tokens, logits, centres, kind, added, removed_xy, empty, torch.tensor([1.0, 1.0, 0.0]))
    changed = (out != tokens).any(-1)  # [B, A]
    assert changed.nonzero().tolist() == [[0, 2], [1, 3]]
    assert (out[0, 2] == 9.0).all() and (out[1, 3] == -1.0).all()


def test_dual_max_pools_both_branches_as_by_hand():
    torch.manual_seed(0)
    lm = LMConfig(hidden=32, layers=1, heads=2, ffn=64, vocab_size=50)
    cfg = replace(MLLMConfig(), lm=lm)
    planner_cfg = replace(TINY, image_size=(32, 48))

    class Tok:  # the three ids build_mllm needs
        pad_token_id, bos_token_id, eos_token_id = 0, 1, 2

    model = DiMA(DiMAConfig(), build_mllm(cfg, planner_cfg, Tok())).eval()
    p_vis, ego, command = torch.randn(2, planner_cfg.dim), torch.randn(2, 32), torch.tensor([0, 2])
    out = model.dual(p_vis, ego, command)
    vis_pooled = torch.stack([torch.max(p_vis[i], model.to_vis(ego)[i]) for i in range(2)])
    llm_pooled = torch.stack([torch.max(ego[i], model.to_llm(p_vis)[i]) for i in range(2)])
    assert torch.allclose(out["trajectory"], model.planner.head.plan_from(vis_pooled, command)["trajectory"])
    assert torch.allclose(out["mllm_trajectory"], model.mllm.plan(llm_pooled, command)["trajectory"])
    assert (vis_pooled >= p_vis).all() and (vis_pooled >= model.to_vis(ego)).all()
