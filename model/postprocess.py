"""Post-processing (as DETR's ``PostProcess``): raw planner outputs -> scored detections in metres.

Kept apart from the network so the service and the pictures decode the same way.
"""

from __future__ import annotations

import numpy as np


def decode_agents(logits: np.ndarray, boxes: np.ndarray, vel: np.ndarray, future: np.ndarray,
                  threshold: float = 0.3) -> list[dict]:  # fmt: skip
    """One frame's agent queries: logits [Q, 6], boxes [Q, 8] (x, y, z, log l, log w, log h,
    sin, cos), vel [Q, 2], future [Q, 6, 2] -> detections scoring at least ``threshold``, best
    first, each {"score", "cls", "box": [x, y, z, l, w, h, yaw], "velocity", "future"}."""
    prob = 1 / (1 + np.exp(-logits))
    cls, score = prob.argmax(-1), prob.max(-1)
    out = []
    for q in np.argsort(-score):
        if score[q] < threshold:
            break
        x, y, z, ll, lw, lh, s, c = (float(v) for v in boxes[q])
        box = [x, y, z, float(np.exp(ll)), float(np.exp(lw)), float(np.exp(lh)), float(np.arctan2(s, c))]
        out.append({"score": float(score[q]), "cls": int(cls[q]), "box": box,
                    "velocity": vel[q].tolist(), "future": future[q].tolist()})  # fmt: skip
    return out


def decode_map(logits: np.ndarray, points: np.ndarray, threshold: float = 0.3) -> list[dict]:
    """One frame's map queries: logits [Q, 3], points [Q, P, 2] -> polylines scoring at least
    ``threshold``, best first, each {"score", "cls", "points": [[x, y], ...]}."""
    prob = 1 / (1 + np.exp(-logits))
    cls, score = prob.argmax(-1), prob.max(-1)
    keep = [q for q in np.argsort(-score) if score[q] >= threshold]
    return [{"score": float(score[q]), "cls": int(cls[q]), "points": points[q].tolist()} for q in keep]
