"""Tag grounding: which agent a tag names, its targets from the labels, the two losses, and the
head trained by the CLI without touching the LM's answers path at inference."""

from dataclasses import replace

import numpy as np
import torch

from model.mllm.checkpoint import load_mllm
from model.mllm.criterion import MLLMCriterion
from model.mllm.grounding import IGNORE, NUM_CLASSES, STATE_SCALE, tag_targets
from model.mllm.model import MLLM
from model.mllm.pointer import question_tags
from model.mllm.prompt import question_row
from model.train_mllm import main
from model.world.classes import PEDESTRIAN
from tests.model.mllm.test_model import PLANNER, beam, small, tok  # noqa: F401 (tok: a fixture)

from .conftest import SMALL_LM


def labels(rows: int = 3) -> dict:
    boxes = np.zeros((rows, 7), np.float32)
    boxes[1, :2] = (10.0, -5.0)
    vel = np.zeros((rows, 2), np.float32)
    vel[1] = (2.0, 0.0)
    fut = np.zeros((rows, 6, 2), np.float32)
    fut[1, -1] = (16.0, -5.0)
    fmask = np.ones((rows, 6), bool)
    classes, present = np.array([0, PEDESTRIAN, 0]), np.array([True, True, False])
    return {"agent_boxes": boxes, "agent_vel": vel, "agent_future": fut, "agent_future_mask": fmask,
            "agent_cls": classes, "agent_mask": present}  # fmt: skip


def test_question_row_is_the_tag_question_tag_reads():
    assert question_row("Is <c3,CAM_BACK,800.0,450.0> moving? And <c1,CAM_FRONT,1.0,2.0>?") == 2
    assert (
        question_row("What is <c2,CAM_ROOF,1.0,2.0> or <c5,CAM_FRONT,3.0,4.0>?") == 4
    )  # no such camera first
    assert question_row("How many cars are within 20 m?") == -1


def test_targets_come_from_the_tagged_row():
    cls, state, mask = tag_targets(labels(), 1)
    assert cls == PEDESTRIAN
    np.testing.assert_allclose(state * STATE_SCALE, [10.0, -5.0, 2.0, 0.0, 6.0, 0.0], atol=1e-5)
    assert mask.tolist() == [1, 1, 1, 1, 1, 1]
    unknown = labels()
    unknown["agent_future_mask"][1, -1] = False
    assert tag_targets(unknown, 1)[2].tolist() == [1, 1, 1, 1, 0, 0]  # the displacement is unknown
    for row in (-1, 2, 9):  # no tag, a padded row, past the labels
        cls, state, mask = tag_targets(labels(), row)
        assert cls == IGNORE and not mask.any()


def _out_and_batch(error: float, grounded=(1.0, 1.0, 1.0)):
    target_cls = torch.tensor([PEDESTRIAN, 0, IGNORE])
    state = torch.full((3, 6), 0.2)
    logits = torch.full((3, NUM_CLASSES), -10.0)
    logits[0, PEDESTRIAN] = logits[1, 0] = 10.0
    if error:
        logits[0] = logits[0].flip(0)  # the first one named wrongly
    out = {"tag_cls_logits": logits, "tag_state": state + error, "grounded": torch.tensor(grounded)}
    batch = {"tag_cls": target_cls, "tag_state": state, "tag_state_mask": torch.ones(3, 6)}
    batch["tag_state_mask"][2] = 0  # the untagged question
    return out, batch


def test_losses_vanish_for_a_perfect_prediction_and_grow_with_the_error():
    perfect = MLLMCriterion.grounding(*_out_and_batch(0.0))
    assert perfect["tag_cls_ce"] < 1e-6 and perfect["tag_state_l1"] == 0
    small_err, large_err = (MLLMCriterion.grounding(*_out_and_batch(e)) for e in (0.1, 0.5))
    assert 0 < small_err["tag_state_l1"] < large_err["tag_state_l1"]
    assert large_err["tag_cls_ce"] > 1.0
    # a blind sample (its pointer token is zero) counts for nothing, whatever it predicts
    blind = MLLMCriterion.grounding(*_out_and_batch(0.5, grounded=(0.0, 0.0, 1.0)))
    assert blind["tag_cls_ce"] == 0 and blind["tag_state_l1"] == 0


def test_the_head_reads_the_lm_at_the_pointer_and_the_question_does_not_reach_it(tok):  # noqa: F811
    torch.manual_seed(0)
    m = MLLM(replace(small(len(tok)), tag_grounding=True), PLANNER, tok.pad_token_id, tok.bos_token_id,
             tok.eos_token_id)  # fmt: skip
    ids = torch.tensor([tok.encode("Is object 3 a car?", add_special_tokens=False)] * 2)
    tags = question_tags(["<c1,CAM_FRONT,800.0,450.0>", "<c1,CAM_BACK,100.0,100.0>"])
    x, cmd = beam(2), torch.tensor([0, 2])
    out = m(x, ids, torch.ones_like(ids), cmd, tag=tags)
    assert out["tag_cls_logits"].shape == (2, NUM_CLASSES) and out["tag_state"].shape == (2, 6)
    assert not torch.allclose(out["tag_state"][0], out["tag_state"][1])  # it follows the tag
    other = torch.tensor([tok.encode("Is object 9 far?", add_special_tokens=False)] * 2)
    with torch.no_grad():  # causal: the text after the pointer does not reach its position
        again = m(x, other, torch.ones_like(other), cmd, tag=tags)
    torch.testing.assert_close(again["tag_state"], out["tag_state"].detach())
    batch = {"tag_cls": torch.tensor([0, PEDESTRIAN]), "tag_state": torch.zeros(2, 6),
             "tag_state_mask": torch.ones(2, 6)}  # fmt: skip
    losses = MLLMCriterion.grounding(out, batch)
    (losses["tag_cls_ce"] + losses["tag_state_l1"]).backward()
    for part in (m.pointer, m.lm, m.adapter):  # the target reaches the LM and what feeds it
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters()), part
    assert all(p.grad is None or not p.grad.any() for p in m.plan_head.parameters())


def test_cli_trains_the_head_and_the_checkpoint_rebuilds_it(mllm_world, encoder_ckpt, tmp_path):
    out = tmp_path / "grounded"
    args = ["--init-from", str(encoder_ckpt), "--data", str(mllm_world), "--out", str(out), "--batch-size",
            "4", "--workers", "0", "--steps", "3", "--tag-grounding", *SMALL_LM]  # fmt: skip
    assert main(args) == 0
    model, _, state = load_mllm(out / "checkpoint.pt")
    assert model.cfg.tag_grounding and model.grounding is not None
    assert any(k.startswith("grounding.") for k in state["model"])
    logged = (out / "metrics.jsonl").read_text()
    assert "tag_cls_ce" in logged and "tag_state_l1" in logged
