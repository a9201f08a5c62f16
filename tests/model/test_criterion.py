"""Losses: zero for a perfect prediction, growing with the error, on real world labels."""

import pytest
import torch

from model.config import TINY
from model.criterion import Criterion, rasterize
from model.data import WorldDataset, collate
from model.odometry import motion_target

BIG = 30.0  # logit magnitude of a confident prediction


@pytest.fixture(scope="module")
def batch(make_world):
    ds = WorldDataset(str(make_world("val", 20, seed=5)), "val", with_prev=False)
    batch = collate([ds[i] for i in range(0, 20, 3)])
    return batch | {"prev_used": torch.ones(len(batch["index"]))}  # as if each had its previous frame


def perfect(batch, cfg=TINY) -> dict[str, torch.Tensor]:
    """The output a perfect planner would give: labels copied into the first query slots."""
    b = batch["ego_future"].shape[0]
    qa, qm, nx, ny = cfg.agent_queries, cfg.map_queries, *cfg.bev_size
    out = {
        "trajectory": batch["ego_future"].clone(),
        "ego_motion": motion_target(batch["ego_history"]),
        "agent_logits": torch.full((b, qa, 6), -BIG),
        "agent_boxes": torch.zeros(b, qa, 8),
        "agent_vel": torch.zeros(b, qa, 2),
        "agent_future": torch.zeros(b, qa, 6, 2),
        "map_logits": torch.full((b, qm, 3), -BIG),
        "map_points": torch.full((b, qm, cfg.map_points, 2), 100.0),
    }
    out["agent_boxes"][..., :2] = 500.0  # unused queries far away
    for i in range(b):
        m = batch["agent_mask"][i]
        k = int(m.sum())
        assert k <= qa
        box = batch["agent_boxes"][i][m]
        out["agent_logits"][i, torch.arange(k), batch["agent_cls"][i][m]] = BIG
        out["agent_boxes"][i, :k] = torch.cat(
            [box[:, :3], box[:, 3:6].log(), torch.stack([box[:, 6].sin(), box[:, 6].cos()], -1)], -1
        )
        out["agent_future"][i, :k] = batch["agent_future"][i][m]
        out["agent_vel"][i, :k] = batch["agent_vel"][i][m]
        mm = batch["map_mask"][i]
        km = min(int(mm.sum()), qm)
        out["map_logits"][i, torch.arange(km), batch["map_cls"][i][mm][:km]] = BIG
        out["map_points"][i, :km] = batch["map_points"][i][mm][:km]
    a = rasterize(batch["agent_boxes"][..., :2], batch["agent_cls"], batch["agent_mask"], (b, 6, nx, ny))
    pts = batch["map_points"]
    cls = batch["map_cls"][:, :, None].expand(-1, -1, pts.shape[2]).flatten(1)
    msk = batch["map_mask"][:, :, None].expand(-1, -1, pts.shape[2]).flatten(1)
    mp = rasterize(pts.flatten(1, 2), cls, msk, (b, 3, nx, ny))
    out["bev_agent_logits"] = (a * 2 - 1) * BIG
    out["bev_map_logits"] = (mp * 2 - 1) * BIG
    return out


def test_perfect_prediction_costs_nothing(batch):
    from dataclasses import replace

    from model.world.labels import MAX_AGENTS, MAX_MAP

    cfg = replace(TINY, agent_queries=MAX_AGENTS, map_queries=MAX_MAP)  # room for every label
    crit = Criterion(cfg)
    out = perfect(batch, cfg)
    losses = crit(out, batch)
    assert set(losses) == set(TINY.weights.__dataclass_fields__)
    for name, value in losses.items():
        assert float(value) < 1e-4, (name, float(value))


def test_losses_grow_with_the_error(batch):
    crit = Criterion(TINY)
    base = perfect(batch)
    prev = {}
    for shift in (0.5, 1.0, 2.0):
        out = dict(base)
        out["trajectory"] = base["trajectory"] + shift
        out["agent_boxes"] = base["agent_boxes"].clone()
        out["agent_boxes"][..., 2:] += shift  # z, sizes, yaw: centres (the matching) untouched
        out["agent_future"] = base["agent_future"] + shift
        out["agent_vel"] = base["agent_vel"] + shift
        out["map_points"] = base["map_points"] + shift * 0.2
        out["ego_motion"] = base["ego_motion"] + shift
        losses = crit(out, batch)
        for name in ("plan_l1", "agent_box", "agent_vel", "agent_motion", "map_points", "ego_motion"):
            assert float(losses[name]) > prev.get(name, 0.0), name
            prev[name] = float(losses[name])
    assert prev["plan_l1"] == pytest.approx(2.0, rel=1e-5)


def test_collision_constraint_acts_near_agents(batch):
    crit = Criterion(TINY)
    out = perfect(batch)
    # drive every waypoint onto the nearest agent's future position: the constraint must bite
    valid = batch["agent_mask"]
    i = int(torch.nonzero(valid.any(1))[0])
    a = int(torch.nonzero(valid[i])[0])
    out["trajectory"] = out["trajectory"].clone()
    out["trajectory"][i] = batch["agent_future"][i, a]
    assert float(crit.plan_losses(out, batch)["plan_collision"]) > 0.0


def test_backward_through_the_planner(batch):
    from dataclasses import replace

    from model.planner import Planner

    cfg = replace(TINY, image_size=(32, 48), odometry=True)  # odometry too: DDP needs its weights used
    torch.manual_seed(0)
    model = Planner(cfg)
    crit = Criterion(cfg)
    out = model(batch["images"], batch["ego2img"], batch["command"])
    losses = crit(out, batch | {"prev_used": torch.zeros(len(batch["index"]))})  # no previous frame
    assert "ego_motion" in losses and all(torch.isfinite(v) for v in losses.values())
    crit.total(losses).backward()
    # every parameter is trained (DDP refuses a model with unused ones)
    unused = [name for name, p in model.named_parameters() if p.grad is None]
    assert not unused, unused
    grads = [p.grad for p in model.encoder.backbone.parameters()]
    assert all(torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)
