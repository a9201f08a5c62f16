"""Agent queries seeded at the dense heatmap's peaks: which cells they take, where their centres
may go, what the gradient reaches, and that a learned-query checkpoint starts a seeded planner."""

from dataclasses import replace

import torch

from model.config import TINY
from model.heatmap_queries import HeatmapQueries, unseeded
from model.planner import Planner, upgrade_state_dict
from model.world.camera import CameraRig


def _queries(num: int = 3) -> HeatmapQueries:
    torch.manual_seed(0)
    return HeatmapQueries(num, dim=8, classes=6, bev_size=(20, 10))


def test_seeds_are_the_hottest_class_cells():
    q = _queries()
    heat = torch.full((1, 6, 20, 10), -5.0)
    heat[0, 3, 12, 7] = 4.0  # a pedestrian, the hottest
    heat[0, 0, 2, 1] = 3.0  # a car
    heat[0, 5, 12, 7] = 2.0  # a barrier in the pedestrian's cell: a cell may seed two classes
    tokens, pos = torch.randn(1, 200, 8), torch.randn(1, 200, 8)
    content, at, ref = q(heat, tokens, pos)
    cells, classes = [12 * 10 + 7, 2 * 10 + 1, 12 * 10 + 7], [3, 0, 5]
    torch.testing.assert_close(content[0], tokens[0, cells] + q.class_embed.weight[classes])
    torch.testing.assert_close(at[0], pos[0, cells])
    # cell (i, j) is centred at (-30 + 3 (i + 0.5), -15 + 3 (j + 0.5)) m
    torch.testing.assert_close(ref[0], torch.tensor([[7.5, 7.5], [-22.5, -10.5], [7.5, 7.5]]))


def test_a_centre_stays_near_its_seed():
    q = _queries()
    ref = torch.zeros(1, 3, 2)
    far = q.place(ref, torch.full((1, 3, 2), 50.0))
    assert (far <= q.reach).all() and (far > 0.99 * q.reach).all()  # two cells: 6 m along x, 6 m along y
    torch.testing.assert_close(q.reach, torch.tensor([6.0, 6.0]))
    torch.testing.assert_close(q.place(ref, torch.zeros(1, 3, 2)), ref)


def test_the_gradient_reaches_the_tokens_not_the_choice():
    q = _queries()
    heat = torch.randn(2, 6, 20, 10, requires_grad=True)
    tokens = torch.randn(2, 200, 8, requires_grad=True)
    content, _, _ = q(heat, tokens, torch.randn(2, 200, 8))
    content.sum().backward()
    assert heat.grad is None
    assert (tokens.grad.abs().sum(-1) > 0).sum() >= 2  # the seeded cells, and only those
    assert (tokens.grad.abs().sum(-1) > 0).sum() <= 2 * 3


def test_the_shipped_tiny_starts_a_seeded_planner():
    state = torch.load("artifacts/tiny/checkpoint.pt", map_location="cpu", weights_only=False)["model"]
    planner = Planner(replace(TINY, heatmap_queries=True))
    loaded = planner.load_state_dict(unseeded(upgrade_state_dict(state)), strict=False)
    assert not loaded.unexpected_keys and set(loaded.missing_keys) == {"encoder.seeds.class_embed.weight"}
    images = torch.randint(0, 256, (2, 6, 3, 96, 160), dtype=torch.uint8)
    ego2img = torch.from_numpy(CameraRig.build(96, 160).ego2img).expand(2, -1, -1, -1).float()
    with torch.no_grad():
        out = planner.eval()(images, ego2img, torch.tensor([2, 0]))
    assert out["agent_tokens"].shape == (2, 24, 128) and torch.isfinite(out["trajectory"]).all()
    # each query's centre lies within reach of some cell centre
    centres = planner.encoder.seeds.centres
    gap = (out["agent_boxes"][..., None, :2] - centres).abs() <= planner.encoder.seeds.reach + 1e-4
    assert gap.all(-1).any(-1).all()
