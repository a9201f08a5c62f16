"""Per-frame values of the planning evaluation (numpy only): what every table row is summarised
from, and what ``model.evaluate`` stores in its JSON so that later commands can draw 95% scene
intervals and paired differences across reports (DESIGN §5).

Per method and frame (``FIELDS``): "l2", the standardized L2 Ave_all (mean of the six waypoint
errors; NaN for a frame whose future is not fully valid); for each collision definition, the
colliding steps ("exact_hits", "vad_hits") among the counted ones ("exact_steps", "vad_steps":
the valid steps where the ground truth itself does not collide); "reacts", whether the plan
shortens against constant velocity (``model.reaction``), scored on the reaction split alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.bootstrap import mean_terms, ratio_bootstrap, scene_bootstrap
from model.metrics import (
    COLLISIONS,
    PROTOCOL_COLLISION,
    Protocol,
    agent_boxes_future,
    collision_rates,
    constant_velocity,
    l2_errors,
    step_collisions,
    summarise,
)
from model.reaction import reaction_split, shortens

FIELDS = ("l2", "exact_hits", "exact_steps", "vad_hits", "vad_steps", "reacts")
DECIMALS = 4  # rounding of the stored floats: keeps a 3000-frame report small


@dataclass
class Truth:
    """What every method is scored against, from the labels of N frames."""

    gt: np.ndarray  # [N, 6, 2] the expert's future
    valid: np.ndarray  # bool [N] frames whose future is fully valid
    boxes: np.ndarray  # [N, A, 6, 5] agent boxes at each future step
    fmask: np.ndarray  # bool [N, A, 6]
    cls: np.ndarray  # int [N, A]
    gt_hits: dict[str, np.ndarray]  # collision -> bool [N, 6], the expert's own, valid frames only
    cv: np.ndarray  # [N, 6, 2] constant velocity, the reaction split's reference
    reaction: np.ndarray  # bool [N] the reaction split

    def counted(self, collision: str) -> np.ndarray:
        """Steps a collision rate counts: bool [N, 6], valid and clear for the expert."""
        return self.valid[:, None] & ~self.gt_hits[collision]


def truth(labels: dict[str, np.ndarray]) -> Truth:
    """``Truth`` from stacked labels (``model.evaluate.load_labels``)."""
    boxes = agent_boxes_future(labels["agent_boxes"], labels["agent_future"])
    fmask = labels["agent_future_mask"] & labels["agent_mask"][..., None]
    gt, valid = labels["ego_future"], labels["ego_future_mask"].all(-1)
    cls = labels["agent_cls"]
    gt_hits = {c: step_collisions(gt, boxes, fmask, cls, c) & valid[:, None] for c in COLLISIONS}
    cv = constant_velocity(labels["ego_history"], labels["ego_status"])
    return Truth(gt, valid, boxes, fmask, cls, gt_hits, cv,
                 reaction_split(gt, labels["ego_future_mask"], cv))  # fmt: skip


def step_values(pred: np.ndarray, t: Truth) -> dict[str, np.ndarray]:
    """One method's plans [N, 6, 2] -> {"l2": [N, 6], "exact", "vad": hits bool [N, 6],
    "reacts": bool [N]}."""
    out = {"l2": l2_errors(pred, t.gt), "reacts": shortens(pred, t.cv)}
    return out | {c: step_collisions(pred, t.boxes, t.fmask, t.cls, c) for c in COLLISIONS}


def table_row(v: dict[str, np.ndarray], t: Truth, idx: np.ndarray, protocol: Protocol) -> dict:
    """One method's row on the frames ``idx`` [n], as ``model.metrics.planning_metrics`` gives it,
    with the protocol's own collision."""
    valid, collision = t.valid[idx], PROTOCOL_COLLISION[protocol]
    s = summarise(np.where(valid[:, None], v["l2"][idx], 0.0), np.repeat(valid[:, None], 6, 1), protocol)
    out = {f"L2_{k}": val for k, val in s.items()}
    out |= {"frames": int(valid.sum()), "invalid_frames": int((~valid).sum())}
    out |= collision_rates(v[collision][idx], t.counted(collision)[idx], protocol)
    gt_steps = int(t.gt_hits[collision][idx].sum())
    return out | {"gt_collision_steps": gt_steps, "collision": collision, "protocol": protocol}


def frame_record(v: dict[str, np.ndarray], t: Truth) -> dict[str, np.ndarray]:
    """One method's per-frame values {field: [N]} (``FIELDS``)."""
    out = {"l2": np.where(t.valid, v["l2"].mean(-1), np.nan), "reacts": v["reacts"].astype(np.int64)}
    for c in COLLISIONS:
        counted = t.counted(c)
        out[f"{c}_hits"] = (v[c] & counted).sum(-1)
        out[f"{c}_steps"] = counted.sum(-1)
    return out


def pack(record: dict[str, np.ndarray]) -> dict[str, list]:
    """JSON-ready: floats rounded to ``DECIMALS``, NaN as None (JSON has no NaN)."""
    out = {}
    for k, a in record.items():
        a = np.asarray(a)
        if a.dtype.kind == "f":
            out[k] = [None if np.isnan(x) else round(float(x), DECIMALS) for x in a]
        else:
            out[k] = [int(x) for x in a]
    return out


def unpack(record: dict[str, list]) -> dict[str, np.ndarray]:
    """Back from ``pack``: None as NaN."""
    return {k: np.array([np.nan if x is None else x for x in v], np.float64) for k, v in record.items()}


def interval(point_low_high: tuple[float, float, float], scale: float = 1.0) -> dict[str, float]:
    m, lo, hi = point_low_high
    return {"mean": m * scale, "low": lo * scale, "high": hi * scale}


def headline_stats(record: dict[str, np.ndarray], scenes: np.ndarray, idx: np.ndarray) -> dict:
    """Standardized L2 Ave_all (m) and exact collision Ave_all (%) of one method on the frames
    ``idx``, each {"mean", "low", "high"} over scenes; record as ``unpack`` gives it."""
    s = scenes[idx]
    return {
        "l2": interval(ratio_bootstrap(*mean_terms(record["l2"][idx]), s)),
        "col": interval(ratio_bootstrap(record["exact_hits"][idx], record["exact_steps"][idx], s), 100.0),
    }


def reaction_stats(reacts: np.ndarray, split: np.ndarray, idx: np.ndarray, scenes: np.ndarray | None) -> dict:
    """The share of the reaction-split frames among ``idx`` where a method's plan shortens too:
    reacts, split bool [N]; {"frames", "share", "low", "high"}, the interval over scenes (None
    without scenes; None throughout when the subset holds no reaction frame)."""
    k = idx[split[idx]]
    if not len(k):
        return {"frames": 0, "share": None, "low": None, "high": None}
    if scenes is None:
        return {"frames": len(k), "share": float(reacts[k].mean()), "low": None, "high": None}
    share, lo, hi = scene_bootstrap(reacts[k].astype(np.float64), scenes[k])
    return {"frames": len(k), "share": share, "low": lo, "high": hi}
