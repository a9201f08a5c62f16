"""The agent refinement: a no-op on a trained planner at first, attention drawn towards the query's
last centre, and every stage's heads supervised and weighed as the final one's."""

from dataclasses import replace

import pytest
import torch

from model.agent_refine import AgentRefiner
from model.config import TINY
from model.criterion import Criterion, weight_key
from model.data import WorldDataset, collate
from model.decoder import DecoderLayer
from model.planner import Planner
from model.world.camera import CameraRig

REFINED = replace(TINY, agent_refine=2)


def inputs(b: int = 2):
    images = torch.randint(0, 256, (b, 6, 3, 96, 160), dtype=torch.uint8)
    ego2img = torch.from_numpy(CameraRig.build(96, 160).ego2img).expand(b, -1, -1, -1).float()
    return images, ego2img, torch.tensor([0, 2][:b])


def refined_copy(plain: Planner) -> Planner:
    model = Planner(REFINED)
    loaded = model.load_state_dict(plain.state_dict(), strict=False)
    assert loaded.missing_keys and all(k.startswith("encoder.refine.") for k in loaded.missing_keys)
    model.encoder.refine.copy_from(model.encoder.agents.layers[-1])
    return model


def test_it_starts_as_a_no_op_on_a_trained_planner():
    torch.manual_seed(0)
    plain = Planner(TINY).eval()
    model = refined_copy(plain).eval()
    x = inputs()
    with torch.no_grad():
        a, b = plain(*x), model(*x)
    for key in ("trajectory", "agent_logits", "agent_boxes", "agent_tokens"):
        torch.testing.assert_close(a[key], b[key])
    assert "aux_agents" not in b  # evaluation and export see the final stage alone


def test_the_bias_is_zero_at_the_centre_and_falls_with_distance():
    refiner = AgentRefiner(1, (20, 10), DecoderLayer(8, 2))
    cell = refiner.cells[12 * 10 + 7]  # x in [6, 9] m, y in [6, 9] m: the cell's centre (7.5, 7.5)
    torch.testing.assert_close(cell, torch.tensor([7.5, 7.5]))
    bias = refiner.bias(cell.view(1, 1, 2), 0)  # [B*H, Q, M]
    assert bias.shape == (2, 1, 200)
    assert bias[:, 0, 12 * 10 + 7].abs().max() == 0 and (bias <= 0).all()
    near, far = bias[:, 0, 13 * 10 + 7], bias[:, 0, 19 * 10 + 7]  # 3 m and 21 m further in x
    assert (far < near).all()
    assert near[0] < near[1]  # the narrower head falls faster


def test_a_narrow_head_reads_the_cell_its_query_stands_on():
    torch.manual_seed(0)
    layer = DecoderLayer(8, 1)
    refiner = AgentRefiner(1, (20, 10), layer)
    with torch.no_grad():
        refiner.log_sigma.fill_(0.0)  # sigma 1 m: a 3 m cell away weighs e^-4.5 of its own
    bev = torch.randn(1, 200, 8)
    centre = refiner.cells[57].view(1, 1, 2)
    attn = torch.softmax(refiner.bias(centre, 0)[0, 0], -1)  # the bias alone, as for equal logits
    assert attn[57] > 0.9 and int(attn.argmax()) == 57
    assert torch.isfinite(
        layer(torch.zeros(1, 1, 8), torch.zeros(1, 1, 8), bev, bev, refiner.bias(centre, 0))
    ).all()


@pytest.fixture(scope="module")
def batch(make_world):
    ds = WorldDataset(str(make_world("val", 20, seed=5)), "val", with_prev=False)
    return collate([ds[i] for i in range(0, 20, 5)]) | {"prev_used": torch.zeros(4)}


def test_every_stage_is_supervised_and_weighed_as_the_final_one(batch):
    cfg = replace(REFINED, image_size=(32, 48))
    torch.manual_seed(0)
    model, crit = Planner(cfg).train(), Criterion(cfg)
    out = model(batch["images"], batch["ego2img"], batch["command"])
    assert len(out["aux_agents"]) == 2  # the decoder's output and the first refinement's
    losses = crit(out, batch)
    aux = {k for k in losses if k.startswith("aux")}
    assert aux == {
        f"aux{i}.{k}" for i in (0, 1) for k in ("agent_cls", "agent_box", "agent_vel", "agent_motion")
    }
    assert weight_key("aux1.agent_box") == "agent_box" and weight_key("agent_box") == "agent_box"
    plain = sum(getattr(cfg.weights, k) * v for k, v in losses.items() if k not in aux)
    extra = sum(getattr(cfg.weights, k.split(".")[1]) * v for k, v in losses.items() if k in aux)
    torch.testing.assert_close(crit.total(losses), plain + extra)
    crit.total(losses).backward()
    assert model.encoder.refine.gates.grad.abs().sum() > 0  # the gates open from zero


def test_the_written_out_biased_attention_is_multihead_attentions():
    torch.manual_seed(0)
    layer = DecoderLayer(16, 4).eval()
    q, k, v, bias = torch.randn(2, 5, 16), torch.randn(2, 7, 16), torch.randn(2, 7, 16), torch.randn(8, 5, 7)
    want = layer.cross_attn(q, k, v, attn_mask=bias, need_weights=False)[0]
    torch.testing.assert_close(layer.biased_cross(q, k, v, bias), want)
