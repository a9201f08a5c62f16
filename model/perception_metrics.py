"""How well the planner's perception heads see (numpy only): a sanity check beside the planning
metrics, not a benchmark protocol. Agents: a detection (score >= threshold) is a hit when it lies
within ``radius`` of a not yet matched ground-truth centre of the same class (greedy, best score
first); precision and recall over all frames. Map: each predicted polyline's mean distance to
the nearest labelled polyline of its class (a one-sided Chamfer), and the share of labelled
polylines with a prediction within ``map_radius``.
"""

from __future__ import annotations

import numpy as np

from model.postprocess import decode_agents, decode_map


class PerceptionMeter:
    def __init__(self, threshold: float = 0.3, radius: float = 2.0, map_radius: float = 1.5):
        self.threshold, self.radius, self.map_radius = threshold, radius, map_radius
        self.hits = self.dets = self.gts = 0
        self.chamfer: list[float] = []
        self.map_found = self.map_gts = 0

    def add(self, out: dict[str, np.ndarray], labels: dict[str, np.ndarray]) -> None:
        """One frame: ``out`` the planner's outputs (batch axis dropped), ``labels`` its labels."""
        dets = decode_agents(out["agent_logits"], out["agent_boxes"], out["agent_vel"], out["agent_future"],
                             self.threshold)  # fmt: skip
        m = labels["agent_mask"].astype(bool)
        gt_xy, gt_cls = labels["agent_boxes"][m][:, :2], labels["agent_cls"][m]
        free = np.ones(len(gt_xy), bool)
        for d in dets:  # best score first
            dist = np.linalg.norm(gt_xy - np.asarray(d["box"][:2]), axis=-1)
            ok = free & (gt_cls == d["cls"]) & (dist <= self.radius)
            if ok.any():
                free[np.flatnonzero(ok)[np.argmin(dist[ok])]] = False
                self.hits += 1
        self.dets += len(dets)
        self.gts += len(gt_xy)

        mm = labels["map_mask"].astype(bool)
        gt_pts, gt_cls = labels["map_points"][mm], labels["map_cls"][mm]
        preds = decode_map(out["map_logits"], out["map_points"], self.threshold)
        found = np.zeros(len(gt_pts), bool)
        for p in preds:
            same = np.flatnonzero(gt_cls == p["cls"])
            if not len(same):
                continue
            pts = np.asarray(p["points"])
            # [P] mean over predicted points of the distance to each candidate's nearest point
            d = np.linalg.norm(pts[None, :, None] - gt_pts[same][:, None], axis=-1).min(-1).mean(-1)
            self.chamfer.append(float(d.min()))
            found[same[d <= self.map_radius]] = True
        self.map_found += int(found.sum())
        self.map_gts += len(gt_pts)

    def summary(self) -> dict[str, float | None]:
        """None where a score is undefined (nothing detected or labelled): JSON has no NaN."""

        def ratio(a: int, b: int) -> float | None:
            return a / b if b else None

        return {
            "agent_precision": ratio(self.hits, self.dets), "agent_recall": ratio(self.hits, self.gts),
            "agent_detections": self.dets, "agents": self.gts,
            "map_chamfer_m": float(np.mean(self.chamfer)) if self.chamfer else None,
            "map_recall": ratio(self.map_found, self.map_gts), "map_elements": self.map_gts,
        }  # fmt: skip
