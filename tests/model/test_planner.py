"""The vision planner's forward pass: shapes, dtypes, the command's choice, config round trip."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from model.config import BASE, CONFIGS, TINY, PlannerConfig
from model.lift import BevLifter
from model.planner import Planner
from model.projection import to_views
from model.world.camera import CameraRig


def _inputs(cfg: PlannerConfig, b: int = 2):
    h, w = cfg.image_size
    images = torch.randint(0, 256, (b, 6, 3, h, w), dtype=torch.uint8)
    ego2img = torch.from_numpy(np.stack([CameraRig.build(h, w).ego2img] * b))
    return images, ego2img, torch.tensor([0, 2] * (b // 2))


@pytest.mark.parametrize(
    "cfg", [TINY, BASE, replace(TINY, odometry=True), replace(BASE, odometry=True)],
    ids=["tiny", "base", "tiny-odometry", "base-odometry"],
)  # fmt: skip
def test_forward_shapes(cfg):
    torch.manual_seed(0)
    model = Planner(cfg).eval()
    images, ego2img, command = _inputs(cfg)
    with torch.no_grad():
        out = model(images, ego2img, command)
        again = model(images, ego2img, command, prev_bev=out["bev_state"], has_prev=torch.ones(2))
    nx, ny = cfg.bev_size
    d = cfg.dim
    # the state is the BEV, then the odometry's ground map: 2 channels at 0.5 m, packed per cell
    cells = round(2 * 30.0 / nx / cfg.ground_res) ** 2 if cfg.odometry else 0
    assert model.state_shape == (d + 2 * cells, nx, ny)
    expect = {
        "trajectory": (2, 6, 2), "trajectories": (2, 3, 6, 2), "p_vis": (2, d), "bev": (2, d, nx, ny),
        "bev_state": (2, *model.state_shape), **({"ego_motion": (2, 2)} if cfg.odometry else {}),
        "bev_tokens": (2, nx * ny, d), "ego_tokens": (2, 1, d), "agent_tokens": (2, cfg.agent_queries, d),
        "map_tokens": (2, cfg.map_queries, d), "agent_logits": (2, cfg.agent_queries, 6),
        "agent_boxes": (2, cfg.agent_queries, 8), "agent_future": (2, cfg.agent_queries, 6, 2),
        "map_logits": (2, cfg.map_queries, 3), "map_points": (2, cfg.map_queries, cfg.map_points, 2),
        "bev_agent_logits": (2, 6, nx, ny), "bev_map_logits": (2, 3, nx, ny),
    }  # fmt: skip
    for key, shape in expect.items():
        assert tuple(out[key].shape) == shape, key
        assert out[key].dtype == torch.float32 and torch.isfinite(out[key]).all(), key
    # the command picks its mode; the previous BEV changes the result
    torch.testing.assert_close(out["trajectory"][0], out["trajectories"][0, 0])
    torch.testing.assert_close(out["trajectory"][1], out["trajectories"][1, 2])
    assert not torch.allclose(out["bev"], again["bev"])
    torch.testing.assert_close(out["bev_state"], again["bev_state"])  # a frame's own BEV: no recursion


def test_config_round_trip_and_sizes():
    for cfg in CONFIGS.values():
        assert PlannerConfig.from_dict(cfg.to_dict()) == cfg
    tiny = sum(p.numel() for p in Planner(TINY).parameters())
    base = sum(p.numel() for p in Planner(BASE).parameters())
    assert base > 2 * tiny


def test_ego_status_variant_listens_to_the_status():
    from dataclasses import replace

    torch.manual_seed(0)
    cfg = replace(TINY, use_ego_status=True, name="tiny+")
    model = Planner(cfg).eval()
    images, ego2img, command = _inputs(cfg)
    with torch.no_grad():
        slow = model(images, ego2img, command, torch.zeros(2, 3))["trajectory"]
        fast = model(images, ego2img, command, torch.tensor([[12.0, 0.0, 0.0]] * 2))["trajectory"]
    assert not torch.allclose(slow, fast)
    assert sum(p.numel() for p in model.parameters()) > sum(p.numel() for p in Planner(TINY).parameters())


def test_a_subdivided_lift_starts_as_the_mean_of_its_finer_pillars():
    """s x s pillars a cell, folded by a patch embedding that starts as their mean: at init the
    token is the 3 x 3 average of a 3x finer lift's, so a small object anywhere in the cell counts."""
    torch.manual_seed(0)
    coarse = BevLifter(replace(TINY, lift_subdiv=3))
    fine = BevLifter(replace(TINY, bev_size=(60, 30)))
    feats = torch.randn(6, TINY.dim, 12, 20)
    ego2img = torch.from_numpy(CameraRig.build(96, 160).ego2img)[None].float()
    with torch.no_grad():
        got = coarse(feats, ego2img, (96, 160)) - coarse.pos
        want = torch.nn.functional.avg_pool2d(fine(feats, ego2img, (96, 160)) - fine.pos, 3)
    assert got.shape == (1, TINY.dim, 20, 10)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)


def test_a_mix_of_heights_starts_as_their_mean_and_can_weigh_them():
    """Where a cell's heights are seen by the same views, the mix at init is the plain lift; a
    weight moved onto one height changes the token."""
    torch.manual_seed(0)
    plain, mixed = BevLifter(TINY), BevLifter(replace(TINY, lift_mix_heights=True))
    mixed.pos.data.copy_(plain.pos.data)
    feats = torch.randn(6, TINY.dim, 12, 20)
    ego2img = torch.from_numpy(CameraRig.build(96, 160).ego2img)[None].float()
    _, valid = to_views(ego2img, plain.points, (96, 160))  # [1, 6, cells * heights]
    valid = valid.reshape(6, 20, 10, 3)
    alike = (valid == valid[..., :1]).all(-1).all(0)  # [20, 10]
    assert alike.float().mean() > 0.5
    with torch.no_grad():
        a, b = plain(feats, ego2img, (96, 160)), mixed(feats, ego2img, (96, 160))
        torch.testing.assert_close(a[0][:, alike], b[0][:, alike], atol=1e-5, rtol=1e-4)
        mixed.mix.weight[:, 2::3] = 0.0  # forget the highest point
        assert not torch.allclose(mixed(feats, ego2img, (96, 160))[0][:, alike], a[0][:, alike])
