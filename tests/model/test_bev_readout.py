"""The agent token's look-up of the BEV at its own centre: the right cell, a no-op at first, and
the centre's gradient left to the box head."""

from dataclasses import replace

import torch

from model.bev_readout import BevReadout
from model.config import TINY
from model.planner import Planner
from model.world.camera import CameraRig


def test_a_query_reads_the_cell_it_stands_in():
    readout = BevReadout(4)
    with torch.no_grad():
        readout.proj.weight.copy_(torch.eye(4))
    bev = torch.zeros(1, 4, 20, 10)
    bev[0, :, 12, 7] = torch.tensor([1.0, 2.0, 3.0, 4.0])  # x in [6, 9] m, y in [6, 9] m
    centres = torch.tensor([[[7.5, 7.5], [-22.5, -10.5]]], requires_grad=True)
    got = readout(torch.zeros(1, 2, 4), centres, bev)
    torch.testing.assert_close(got[0, 0], torch.tensor([1.0, 2.0, 3.0, 4.0]))
    torch.testing.assert_close(got[0, 1], torch.zeros(4))
    got.sum().backward()
    assert centres.grad is None  # detached: where to look is the box head's to learn


def test_it_starts_as_a_no_op_on_a_trained_planner():
    torch.manual_seed(0)
    plain = Planner(TINY).eval()
    reading = Planner(replace(TINY, agent_reads_bev=True)).eval()
    loaded = reading.load_state_dict(plain.state_dict(), strict=False)
    assert set(loaded.missing_keys) == {"encoder.readout.proj.weight", "encoder.readout.proj.bias"}
    images = torch.randint(0, 256, (2, 6, 3, 96, 160), dtype=torch.uint8)
    ego2img = torch.from_numpy(CameraRig.build(96, 160).ego2img).expand(2, -1, -1, -1).float()
    with torch.no_grad():
        a, b = plain(images, ego2img, torch.tensor([0, 2])), reading(images, ego2img, torch.tensor([0, 2]))
    for key in ("trajectory", "agent_logits", "agent_tokens"):
        torch.testing.assert_close(a[key], b[key])
