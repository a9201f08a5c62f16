"""Losses of the vision planner (VAD's recipe), returned unweighted; ``LossWeights`` weighs them.

Planning: imitation L1 on the commanded mode, and three constraints that only push the plan
where it is *worse* than the expert's (so the expert's own plan costs nothing): closer to an
agent than the expert came (ego-agent collision), closer to a kerb (ego-boundary), more askew
to the lanes (ego-lane direction). Perception: focal classification and L1 regression of the
Hungarian-matched agent and map queries, agent motion, and dense BEV heatmaps.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.config import LossWeights, PlannerConfig
from model.matcher import AgentMatcher, MapMatcher
from model.odometry import motion_target
from model.planner import RANGE_X, RANGE_Y

SAFE_DIST = 3.0  # m, waypoint-to-agent-centre distance below which the collision constraint acts
KERB_DIST = 1.0  # m, waypoint-to-kerb distance below which the boundary constraint acts
LANE_DIST = 2.0  # m, a waypoint this close to a divider takes its direction
PED_CROSSING, BOUNDARY, DIVIDER = 1, 2, 0


AUX = "aux"  # an auxiliary stage's losses are keyed aux<i>.<loss> and weighed as <loss> (DETR)


def weight_key(loss: str) -> str:
    """The ``LossWeights`` field that weighs ``loss``: an auxiliary stage's loss weighs as its own."""
    return loss.split(".", 1)[1] if loss.startswith(AUX) and "." in loss else loss


def sigmoid_focal(logits: Tensor, target: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Mean focal loss (RetinaNet) over all elements; logits and target of the same shape."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    a_t = alpha * target + (1 - alpha) * (1 - target)
    return (a_t * (1 - p_t) ** gamma * ce).mean()


def _nearest(points: Tensor, refs: Tensor, ref_mask: Tensor) -> tuple[Tensor, Tensor]:
    """Distance from points [B, T, 2] to the nearest valid ref [B, R, 2] -> ([B, T], index [B, T])."""
    d = torch.cdist(points, refs)  # [B, T, R]
    d = d.masked_fill(~ref_mask[:, None, :], 1e6)
    return d.min(-1)


def _headings(traj: Tensor) -> Tensor:
    """Unit direction of each step of trajectories [B, T, 2] from the origin -> [B, T, 2]."""
    steps = torch.diff(F.pad(traj, (0, 0, 1, 0)), dim=1)
    return steps / steps.norm(dim=-1, keepdim=True).clamp(min=1e-3)


class Criterion(nn.Module):
    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        self.cfg = cfg
        self.weights: LossWeights = cfg.weights
        self.agent_matcher = AgentMatcher(cost_class=2.0, cost_center=1.0, scale=10.0)
        self.map_matcher = MapMatcher(cost_class=2.0, cost_points=1.0, scale=5.0)

    # -- planning ----------------------------------------------------------------------------------
    def plan_losses(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        pred, gt = out["trajectory"], batch["ego_future"]  # [B, 6, 2]
        mask = batch["ego_future_mask"].float().unsqueeze(-1)  # [B, 6, 1]
        losses = {"plan_l1": ((pred - gt).abs() * mask).sum() / (2 * mask.sum()).clamp(min=1)}

        # ego-agent: no closer to an agent at time t than the expert came (up to SAFE_DIST)
        agents = batch["agent_future"]  # [B, A, 6, 2]
        valid = (batch["agent_future_mask"] & batch["agent_mask"][..., None]).float()  # [B, A, 6]
        d_pred = (pred[:, None] - agents).norm(dim=-1)  # [B, A, 6]
        d_gt = (gt[:, None] - agents).norm(dim=-1)
        hinge = F.relu(torch.minimum(d_gt, d_gt.new_tensor(SAFE_DIST)) - d_pred) * valid
        losses["plan_collision"] = hinge.sum() / valid.sum().clamp(min=1)

        # ego-boundary and ego-lane direction against the labelled map
        pts = batch["map_points"].flatten(1, 2)  # [B, M*P, 2]
        cls = batch["map_cls"][:, :, None].expand(-1, -1, batch["map_points"].shape[2]).flatten(1)
        present = batch["map_mask"][:, :, None].expand(-1, -1, batch["map_points"].shape[2]).flatten(1)
        kerb = present & (cls == BOUNDARY)
        kp, _ = _nearest(pred, pts, kerb)
        kg, _ = _nearest(gt, pts, kerb)
        losses["plan_boundary"] = (
            F.relu(torch.minimum(kg, kg.new_tensor(KERB_DIST)) - kp) * mask[..., 0]
        ).mean()

        lane = present & (cls == DIVIDER)
        tangents = torch.diff(
            batch["map_points"],
            dim=2,
            append=batch["map_points"][:, :, -1:] * 2 - batch["map_points"][:, :, -2:-1],
        ).flatten(1, 2)  # [B, M*P, 2]
        tangents = tangents / tangents.norm(dim=-1, keepdim=True).clamp(min=1e-3)

        def askew(traj: Tensor) -> tuple[Tensor, Tensor]:
            dist, idx = _nearest(traj, pts, lane)
            t = tangents.gather(1, idx[..., None].expand(-1, -1, 2))
            cos = (_headings(traj) * t).sum(-1).abs()  # lanes have no direction in the labels
            return 1 - cos, (dist < LANE_DIST).float()

        a_pred, near = askew(pred)
        a_gt, _ = askew(gt)
        losses["plan_direction"] = (F.relu(a_pred - a_gt) * near * mask[..., 0]).mean()
        return losses

    # -- perception ------------------------------------------------------------------------------
    def agent_losses(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        b = out["agent_logits"].shape[0]
        targets = []
        for i in range(b):
            m = batch["agent_mask"][i]
            targets.append({"labels": batch["agent_cls"][i][m], "centers": batch["agent_boxes"][i][m][:, :2]})
        matches = self.agent_matcher(out["agent_logits"], out["agent_boxes"][..., :2], targets)
        cls_target = torch.zeros_like(out["agent_logits"])
        box_l1 = vel_l1 = motion_l1 = out["agent_logits"].new_zeros(())
        n = 0
        for i, (qi, ti) in enumerate(matches):
            m = batch["agent_mask"][i]
            cls_target[i, qi, targets[i]["labels"][ti]] = 1.0
            gt_box = batch["agent_boxes"][i][m][ti]  # [k, 7]
            yaw = gt_box[:, 6]
            target = torch.cat(
                [gt_box[:, :3], gt_box[:, 3:6].clamp(min=0.1).log(), torch.stack([yaw.sin(), yaw.cos()], -1)],
                -1,
            )
            box_l1 = box_l1 + (out["agent_boxes"][i, qi] - target).abs().sum()
            vel_l1 = vel_l1 + (out["agent_vel"][i, qi] - batch["agent_vel"][i][m][ti]).abs().sum()
            fmask = batch["agent_future_mask"][i][m][ti].float()[..., None]  # [k, 6, 1]
            motion_l1 = (
                motion_l1
                + ((out["agent_future"][i, qi] - batch["agent_future"][i][m][ti]).abs() * fmask).sum()
            )
            n += len(qi)
        n = max(n, 1)
        return {
            "agent_cls": sigmoid_focal(out["agent_logits"], cls_target) * out["agent_logits"].shape[1],
            "agent_box": box_l1 / (8 * n),
            "agent_vel": vel_l1 / (2 * n),
            "agent_motion": motion_l1 / (12 * n),
        }

    def map_losses(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        b = out["map_logits"].shape[0]
        targets = []
        for i in range(b):
            m = batch["map_mask"][i]
            pts, cls = batch["map_points"][i][m], batch["map_cls"][i][m]
            closed = (cls == PED_CROSSING) & ((pts[:, 0] - pts[:, -1]).norm(dim=-1) < 0.5)
            targets.append({"labels": cls, "points": pts, "closed": closed})
        matches = self.map_matcher(out["map_logits"], out["map_points"], targets)
        cls_target = torch.zeros_like(out["map_logits"])
        pts_l1, n = out["map_logits"].new_zeros(()), 0
        for i, (qi, ti, ordered) in enumerate(matches):
            cls_target[i, qi, targets[i]["labels"][ti]] = 1.0
            pts_l1 = pts_l1 + (out["map_points"][i, qi] - ordered.to(out["map_points"])).abs().sum()
            n += len(qi)
        n = max(n, 1)
        per_query = out["map_logits"].shape[1]
        return {
            "map_cls": sigmoid_focal(out["map_logits"], cls_target) * per_query,
            "map_points": pts_l1 / (2 * self.cfg.map_points * n),
        }

    def bev_losses(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        agent_t = rasterize(
            batch["agent_boxes"][..., :2],
            batch["agent_cls"],
            batch["agent_mask"],
            out["bev_agent_logits"].shape,
        )
        pts = batch["map_points"]
        m_cls = batch["map_cls"][:, :, None].expand(-1, -1, pts.shape[2])
        m_mask = batch["map_mask"][:, :, None].expand(-1, -1, pts.shape[2])
        map_t = rasterize(pts.flatten(1, 2), m_cls.flatten(1), m_mask.flatten(1), out["bev_map_logits"].shape)
        # normalised by the occupied cells, as CenterNet: a mean over the mostly empty grid
        # leaves too little gradient for the heads to find the agents within the budget
        positives = agent_t.sum().clamp(min=1.0)
        return {
            "bev_agents": sigmoid_focal(out["bev_agent_logits"], agent_t) * agent_t.numel() / positives,
            "bev_map": F.binary_cross_entropy_with_logits(out["bev_map_logits"], map_t),
        }

    def odometry_losses(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """L1 of the estimated ego motion (yaw change weighted x10: 0.1 rad ~ 1 m at 10 m) over the
        frames that had their previous frame (``prev_used`` [B], set by the training step)."""
        used = batch["prev_used"].float()  # [B]
        err = (out["ego_motion"] - motion_target(batch["ego_history"])).abs()  # [B, 2]
        err = err[:, 0] + 10.0 * err[:, 1]
        return {"ego_motion": (err * used).sum() / used.sum().clamp(min=1.0)}

    def forward(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """All losses, unweighted: a dict of scalars keyed like ``LossWeights``' fields."""
        return {
            **self.plan_losses(out, batch),
            **self.agent_losses(out, batch),
            **self.map_losses(out, batch),
            **self.bev_losses(out, batch),
            **(self.odometry_losses(out, batch) if "ego_motion" in out else {}),
            **self.aux_agent_losses(out, batch),
        }

    def aux_agent_losses(self, out: dict[str, Tensor], batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """DETR's auxiliary decoding losses: the agent losses of every refinement stage before the
        last (``aux_agents``), each matched on its own, keyed ``aux{i}.<loss>``."""
        return {
            f"{AUX}{i}.{k}": v
            for i, stage in enumerate(out.get("aux_agents", []))
            for k, v in self.agent_losses(stage, batch).items()
        }

    def total(self, losses: dict[str, Tensor]) -> Tensor:
        return sum(getattr(self.weights, weight_key(k)) * v for k, v in losses.items())


def rasterize(xy: Tensor, cls: Tensor, mask: Tensor, shape: torch.Size) -> Tensor:
    """Mark the BEV cells holding points xy [B, K, 2] of class cls [B, K] -> [B, C, nx, ny]."""
    b, c, nx, ny = shape
    ix = ((xy[..., 0] + RANGE_X) / (2 * RANGE_X) * nx).long().clamp(0, nx - 1)
    iy = ((xy[..., 1] + RANGE_Y) / (2 * RANGE_Y) * ny).long().clamp(0, ny - 1)
    flat = torch.zeros(b, c * nx * ny, device=xy.device)
    idx = (cls.long() * nx + ix) * ny + iy
    flat.scatter_reduce_(1, idx, mask.float(), reduce="amax")  # padding rows add 0: no effect
    return flat.view(b, c, nx, ny)
