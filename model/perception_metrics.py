"""How well the planner's perception heads see (numpy only): a sanity check beside the planning
metrics, not a benchmark protocol. Agents: a detection (score >= threshold) is a hit when it lies
within ``radius`` of a not yet matched ground-truth centre of the same class (greedy, best score
first); precision and recall over all frames, in total and per agent class (a detection counts
for the class it predicts, a labelled agent for its own; a hit is both). Map: each predicted
polyline's mean distance to the nearest labelled polyline of its class (a one-sided Chamfer), and
the share of labelled polylines with a prediction within ``map_radius``.
"""

from __future__ import annotations

import numpy as np

from model.postprocess import decode_agents, decode_map
from model.world.classes import AGENT_CLASSES


class PerceptionMeter:
    def __init__(self, threshold: float = 0.3, radius: float = 2.0, map_radius: float = 1.5):
        self.threshold, self.radius, self.map_radius = threshold, radius, map_radius
        # per agent class [C]: hits, detections and labelled agents; the totals are their sums
        self.hits, self.dets, self.gts = (np.zeros(len(AGENT_CLASSES), np.int64) for _ in range(3))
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
                self.hits[d["cls"]] += 1
            self.dets[d["cls"]] += 1
        np.add.at(self.gts, gt_cls.astype(np.int64), 1)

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

    def summary(self) -> dict:
        """The totals, and "per_class": {class name: {"precision", "recall", "detections",
        "agents"}}; None where a score is undefined (nothing detected or labelled): JSON has no NaN."""

        def ratio(a: int, b: int) -> float | None:
            return a / b if b else None

        hits, dets, gts = int(self.hits.sum()), int(self.dets.sum()), int(self.gts.sum())
        per_class = {
            name: {"precision": ratio(int(h), int(d)), "recall": ratio(int(h), int(g)),
                   "detections": int(d), "agents": int(g)}
            for name, h, d, g in zip(AGENT_CLASSES, self.hits, self.dets, self.gts, strict=True)
        }  # fmt: skip
        return {
            "agent_precision": ratio(hits, dets), "agent_recall": ratio(hits, gts),
            "agent_detections": dets, "agents": gts,
            "map_chamfer_m": float(np.mean(self.chamfer)) if self.chamfer else None,
            "map_recall": ratio(self.map_found, self.map_gts), "map_elements": self.map_gts,
            "per_class": per_class,
        }  # fmt: skip
