"""The tag pointer: parsing a question's object tag, and its one token in the LM's input."""

import pytest
import torch

from model.mllm.checkpoint import load_mllm, save_mllm
from model.mllm.generate import Sampling, generate
from model.mllm.pointer import question_tag, question_tags
from model.world.camera import CAMERAS
from tests.model.mllm.test_model import PLANNER, beam, make, small, tok  # noqa: F401 (tok: a fixture)


def test_question_tag_reads_the_first_tag_of_the_rig():
    q = "Is <c3,CAM_BACK,800.0,450.0> moving? And <c1,CAM_FRONT,10.0,20.0>?"
    assert question_tag(q) == [float(CAMERAS.index("CAM_BACK")), 0.5, 0.5, 1.0]
    assert question_tag("How many cars are within 20 m?") == [0.0, 0.0, 0.0, 0.0]
    assert question_tag("What is <c2,CAM_ROOF,1.0,2.0>?") == [0.0, 0.0, 0.0, 0.0]  # no such camera
    assert question_tags(["a", q]).shape == (2, 4)


def test_pointer_token_follows_the_tag_and_nothing_else(tok):  # noqa: F811
    m = make(tok).eval()
    x = beam(2)
    here = question_tags(["What is <c1,CAM_FRONT,800.0,450.0>?"] * 2)
    there = question_tags(["What is <c1,CAM_BACK_LEFT,100.0,700.0>?"] * 2)
    with torch.no_grad():
        a, b = m.prefix(x, here), m.prefix(x, there)
        none, blind = m.prefix(x, None), m.prefix(x, here, keep=torch.zeros(2))
        moved = m.prefix({**x, "agent": x["agent"] + 1.0}, here)
    assert torch.equal(a[:, :-1], b[:, :-1])  # the scene and PLAN do not depend on the question
    assert not torch.allclose(a[:, -1], b[:, -1])  # the pointer's token does
    assert not torch.allclose(a[:, -1], moved[:, -1])  # and reads the agent tokens
    assert torch.equal(none[:, -1], torch.zeros_like(none[:, -1]))  # no tag: a zero token
    assert torch.equal(blind[:, -1], torch.zeros_like(blind[:, -1]))  # blind: it sees no scene either


def test_plans_do_not_depend_on_the_question(tok):  # noqa: F811
    m = make(tok).eval()
    x = beam(2)
    ids = torch.tensor([tok.encode("Is object 3 a car?", add_special_tokens=False)] * 2)
    mask = torch.ones_like(ids)
    cmd = torch.tensor([0, 2])
    with torch.no_grad():
        a = m(x, ids, mask, cmd, tag=question_tags(["<c1,CAM_FRONT,800.0,450.0>"] * 2))
        b = m(x, ids, mask, cmd, tag=question_tags(["<c1,CAM_BACK,100.0,100.0>"] * 2))
        only = m.plan_only(x, cmd)
    assert torch.allclose(a["trajectory"], b["trajectory"])
    assert torch.allclose(a["trajectory"], only["trajectory"], atol=1e-5)
    assert not torch.allclose(a["text_logits"], b["text_logits"])


def test_checkpoints_without_a_pointer_still_load_and_answer(tok, tmp_path):  # noqa: F811
    from dataclasses import replace

    from model.mllm.model import MLLM

    torch.manual_seed(0)
    cfg = replace(small(len(tok)), tag_pointer=False)
    m = MLLM(cfg, PLANNER, tok.pad_token_id, tok.bos_token_id, tok.eos_token_id).eval()
    path = tmp_path / "old.pt"
    save_mllm(path, m, tok)
    state = torch.load(path, weights_only=False)
    del state["config"]["tag_pointer"]  # as written before the pointer existed
    torch.save(state, path)
    back, _, _ = load_mllm(path)
    assert back.pointer is None and back.cfg.scene_len == 2 + cfg.scene_tokens
    s = Sampling(max_new_tokens=5)
    q = "What is <c1,CAM_FRONT,800.0,450.0>?"
    assert generate(back, beam(1), q, tok, s)["tokens"] == generate(m, beam(1), q, tok, s)["tokens"]


@pytest.mark.parametrize("tag_pointer", [True, False])
def test_warm_start_keeps_every_weight_and_adds_the_pointer(tok, tmp_path, tag_pointer):  # noqa: F811
    from dataclasses import replace

    from model.mllm.model import MLLM
    from model.train_mllm import warm_start

    torch.manual_seed(0)
    m = MLLM(replace(small(len(tok)), tag_pointer=False), PLANNER, tok.pad_token_id, tok.bos_token_id,
             tok.eos_token_id)  # fmt: skip
    save_mllm(tmp_path / "old.pt", m, tok)
    warm, _ = warm_start(str(tmp_path / "old.pt"), {"tag_pointer": tag_pointer})
    assert (warm.pointer is not None) == tag_pointer
    old = m.state_dict()
    for k, v in warm.state_dict().items():
        if not k.startswith("pointer."):
            assert torch.equal(v, old[k]), k
