"""Hungarian matchers for the DETR-style agent and map queries (cost design after DETR and VAD).

Classification cost is focal-style on sigmoid probabilities (as in Deformable DETR / VAD): the heads have
no background column, so a softmax over the C real classes would force every unmatched query to claim
some class, while a per-class sigmoid matches the focal loss the heads are trained with. The cost is
``alpha (1-p)^gamma (-log p) - (1-alpha) p^gamma (-log(1-p))`` for the target class, which decreases
monotonically in p, so it plays the role of DETR's ``-prob``.

Cost matrices are built for the whole batch at once on the predictions' device, then split by target
counts and solved per sample on CPU with ``scipy.optimize.linear_sum_assignment``.
"""

from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

_EPS = 1e-8
Match = tuple[Tensor, Tensor]


def focal_class_cost(logits: Tensor, labels: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Focal-style class cost: logits [M, C], labels int64 [N] -> cost [M, N] (float32)."""
    prob = logits.float()[:, labels].sigmoid()
    pos = alpha * (1 - prob).pow(gamma) * -(prob + _EPS).log()
    neg = (1 - alpha) * prob.pow(gamma) * -(1 - prob + _EPS).log()
    return pos - neg


def polyline_orderings(num_points: int, device: torch.device | None = None) -> Tensor:
    """Index table [2, O, P] of equivalent point orderings: row 0 open polylines, row 1 closed polygons.

    A closed polygon repeats its first point last, so its P-1 distinct vertices admit every cyclic shift in
    both directions: index (s + d*i) mod (P-1) for i in 0..P-1 also lands on the start again at i = P-1,
    keeping the reordered polygon closed. Open polylines have only forward/reverse; their rows are padded
    by repetition to the same O = max(2, 2(P-1)) so all targets share one tensor (duplicates leave the
    minimum unchanged).
    """
    if num_points < 2:
        raise ValueError(f"polylines need at least 2 points, got {num_points}")
    n, i = num_points - 1, torch.arange(num_points, device=device)
    closed = [(s + d * i) % n for d in (1, -1) for s in range(n)]
    fwd, rev = i, i.flip(0)
    open_ = [fwd if k % 2 == 0 else rev for k in range(len(closed))]
    if num_points == 2:  # the closed "polygon" is degenerate; still offer both directions
        closed, open_ = [fwd, rev], [fwd, rev]
    return torch.stack([torch.stack(open_), torch.stack(closed)])


def ordered_points_cost(pred: Tensor, tgt: Tensor, closed: Tensor) -> tuple[Tensor, Tensor]:
    """Min over each target's equivalent orderings of the mean per-point L1 distance.

    Args:
        pred: [M, P, 2] predicted polylines.
        tgt: [N, P, 2] target polylines.
        closed: bool [N], True for closed polygons (first point == last point).
    Returns:
        cost [M, N] (float32) and order int64 [M, N] indexing ``polyline_orderings(P)[closed]``.
    """
    m, p = pred.shape[:2]
    n = tgt.shape[0]
    perms = polyline_orderings(p, tgt.device)[closed.long()]  # [N, O, P]
    variants = tgt.float()[torch.arange(n, device=tgt.device)[:, None, None], perms]  # [N, O, P, 2]
    num_orders = perms.shape[1]
    # cdist with p=1 over the flattened points is the summed L1; dividing by P gives the per-point mean.
    flat = variants.reshape(n * num_orders, p * 2)
    cost = torch.cdist(pred.float().reshape(m, p * 2), flat, p=1) / p
    best, order = cost.view(m, n, num_orders).min(-1)
    return best, order


def _solve(cost: Tensor, sizes: list[int]) -> list[Match]:
    """cost [B, Q, sum(sizes)] on CPU -> per sample (pred_idx, tgt_idx), int64, k = min(Q, n_b)."""
    out = []
    for b, c in enumerate(cost.split(sizes, -1)):
        if c.shape[-1] == 0:  # scipy's handling of empty matrices varies across versions
            empty = torch.empty(0, dtype=torch.int64)
            out.append((empty, empty.clone()))
            continue
        rows, cols = linear_sum_assignment(c[b].numpy())
        out.append((torch.as_tensor(rows, dtype=torch.int64), torch.as_tensor(cols, dtype=torch.int64)))
    return out


class AgentMatcher(nn.Module):
    """One-to-one matching of agent queries to ground-truth agents by class and centre position."""

    def __init__(
        self,
        cost_class: float = 1.0,
        cost_center: float = 1.0,
        scale: float = 1.0,
        alpha: float = 0.25,
        gamma: float = 2.0,
    ) -> None:
        super().__init__()
        if cost_class == 0 and cost_center == 0:
            raise ValueError("at least one matching cost must be non-zero")
        self.cost_class, self.cost_center, self.scale = cost_class, cost_center, scale
        self.alpha, self.gamma = alpha, gamma

    @torch.no_grad()
    def forward(self, logits: Tensor, centers: Tensor, targets: list[dict[str, Tensor]]) -> list[Match]:
        """Match agents.

        Args:
            logits: [B, Q, C] class logits (sigmoid, no background column).
            centers: [B, Q, 2] predicted centres (x, y) in metres, ego frame.
            targets: B dicts with ``labels`` int64 [n_b] and ``centers`` float [n_b, 2].
        Returns:
            B tuples (pred_idx int64 [k], tgt_idx int64 [k]) on CPU, k = min(Q, n_b), pred_idx ascending.
        """
        bsz, nq = logits.shape[:2]
        dev = logits.device
        labels = torch.cat([t["labels"] for t in targets]).to(dev)
        tgt_centers = torch.cat([t["centers"] for t in targets]).to(dev).float()
        cls = focal_class_cost(logits.flatten(0, 1), labels, self.alpha, self.gamma)
        # Dividing by `scale` brings metres to ~unit range so cost_center is comparable to the class cost.
        dist = torch.cdist(centers.flatten(0, 1).float(), tgt_centers, p=1) / self.scale
        cost = (self.cost_class * cls + self.cost_center * dist).view(bsz, nq, -1).cpu()
        return _solve(cost, [len(t["labels"]) for t in targets])


class MapMatcher(nn.Module):
    """One-to-one matching of map queries to ground-truth polylines, invariant to point ordering."""

    def __init__(
        self,
        cost_class: float = 1.0,
        cost_points: float = 1.0,
        scale: float = 1.0,
        alpha: float = 0.25,
        gamma: float = 2.0,
    ) -> None:
        super().__init__()
        if cost_class == 0 and cost_points == 0:
            raise ValueError("at least one matching cost must be non-zero")
        self.cost_class, self.cost_points, self.scale = cost_class, cost_points, scale
        self.alpha, self.gamma = alpha, gamma

    @torch.no_grad()
    def forward(
        self, logits: Tensor, points: Tensor, targets: list[dict[str, Tensor]]
    ) -> list[tuple[Tensor, Tensor, Tensor]]:
        """Match map elements.

        Args:
            logits: [B, Q, C] class logits (sigmoid, no background column).
            points: [B, Q, P, 2] predicted polylines in metres, ego frame.
            targets: B dicts with ``labels`` int64 [n_b], ``points`` float [n_b, P, 2] and ``closed``
                bool [n_b] (True for polygons such as pedestrian crossings, first point == last point).
        Returns:
            B tuples (pred_idx int64 [k], tgt_idx int64 [k], tgt_points [k, P, 2]) with k = min(Q, n_b);
            indices on CPU, pred_idx ascending; tgt_points is each matched target reordered to the
            ordering closest to its prediction, on the target's device and dtype.
        """
        bsz, nq, p = points.shape[:3]
        dev = logits.device
        labels = torch.cat([t["labels"] for t in targets]).to(dev)
        tgt_points = torch.cat([t["points"] for t in targets]).to(dev)
        closed = torch.cat([t["closed"] for t in targets]).to(dev).bool()
        cls = focal_class_cost(logits.flatten(0, 1), labels, self.alpha, self.gamma)
        pts, order = ordered_points_cost(points.flatten(0, 1), tgt_points, closed)
        cost = (self.cost_class * cls + self.cost_points * pts / self.scale).view(bsz, nq, -1).cpu()
        order = order.view(bsz, nq, -1).cpu()
        sizes = [len(t["labels"]) for t in targets]
        perms = polyline_orderings(p)
        out, offset = [], 0
        for b, (rows, cols) in enumerate(_solve(cost, sizes)):
            t = targets[b]
            chosen = perms[t["closed"].bool().long().cpu()[cols], order[b, rows, offset + cols]]  # [k, P]
            dev_t = t["points"].device
            ordered = t["points"][cols.to(dev_t)[:, None], chosen.to(dev_t)]  # exact copy, no recast
            out.append((rows, cols, ordered))
            offset += sizes[b]
        return out
