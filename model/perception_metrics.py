"""How well the planner's perception heads see (numpy only): a sanity check beside the planning
metrics, not a benchmark protocol. Agents: a detection (score >= threshold) is a hit when it lies
within ``radius`` of a not yet matched ground-truth centre of the same class (greedy, best score
first); precision and recall over all frames, in total and per agent class (a detection counts
for the class it predicts, a labelled agent for its own; a hit is both). Map: each predicted
polyline's mean distance to the nearest labelled polyline of its class (a one-sided Chamfer), and
the share of labelled polylines with a prediction within ``map_radius``. The agent scores carry
95% intervals over scenes (DESIGN §5), from each frame's counts and the scene it belongs to.
"""

from __future__ import annotations

import numpy as np

from model.bootstrap import ratio_bootstrap
from model.postprocess import decode_agents, decode_map
from model.world.classes import AGENT_CLASSES


class PerceptionMeter:
    def __init__(self, threshold: float = 0.3, radius: float = 2.0, map_radius: float = 1.5):
        self.threshold, self.radius, self.map_radius = threshold, radius, map_radius
        # per frame [3, C]: its hits, detections and labelled agents by agent class; the totals are their sums
        self.frames: list[np.ndarray] = []
        self.scenes: list[int] = []
        self.chamfer: list[float] = []
        self.map_found = self.map_gts = 0

    def add(
        self, out: dict[str, np.ndarray], labels: dict[str, np.ndarray], scene: int | None = None
    ) -> None:
        """One frame: ``out`` the planner's outputs (batch axis dropped), ``labels`` its labels,
        ``scene`` the scene it belongs to (None: a scene of its own)."""
        counts = np.zeros((3, len(AGENT_CLASSES)), np.int64)  # hits, detections, agents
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
                counts[0, d["cls"]] += 1
            counts[1, d["cls"]] += 1
        np.add.at(counts[2], gt_cls.astype(np.int64), 1)
        self.frames.append(counts)
        self.scenes.append(len(self.scenes) if scene is None else scene)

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

        by_class = np.sum(self.frames, 0) if self.frames else np.zeros((3, len(AGENT_CLASSES)), np.int64)
        hits, dets, gts = (int(v) for v in by_class.sum(1))
        per_class = {
            name: {"precision": ratio(int(h), int(d)), "recall": ratio(int(h), int(g)),
                   "detections": int(d), "agents": int(g)}
            for name, h, d, g in zip(AGENT_CLASSES, *by_class, strict=True)
        }  # fmt: skip
        return {
            "agent_precision": ratio(hits, dets), "agent_recall": ratio(hits, gts),
            "agent_detections": dets, "agents": gts,
            "map_chamfer_m": float(np.mean(self.chamfer)) if self.chamfer else None,
            "map_recall": ratio(self.map_found, self.map_gts), "map_elements": self.map_gts,
            "per_class": per_class,
            "intervals": self.intervals(),
        }  # fmt: skip

    def intervals(self) -> dict[str, dict[str, list[float] | None]]:
        """95% intervals over scenes: {"agents" (all classes) or a class name: {"precision",
        "recall": [low, high], or None where the score is undefined}}."""
        if not self.frames:
            return {}
        counts, scenes = np.stack(self.frames), np.asarray(self.scenes)  # [N, 3, C], [N]
        hits, dets, gts = counts[:, 0], counts[:, 1], counts[:, 2]  # each [N, C]

        def ci(num: np.ndarray, den: np.ndarray) -> list[float] | None:
            if not den.sum():
                return None
            return list(ratio_bootstrap(num, den, scenes)[1:])

        out = {"agents": {"precision": ci(hits.sum(1), dets.sum(1)), "recall": ci(hits.sum(1), gts.sum(1))}}
        for c, name in enumerate(AGENT_CLASSES):
            out[name] = {"precision": ci(hits[:, c], dets[:, c]), "recall": ci(hits[:, c], gts[:, c])}
        return out
