"""Invariants of the agent and map Hungarian matchers."""

import torch

from model.matcher import AgentMatcher, MapMatcher, ordered_points_cost

C, P = 4, 6


def agent_targets(gen, sizes):
    return [
        {"labels": torch.randint(0, C, (n,), generator=gen), "centers": torch.randn(n, 2, generator=gen) * 20}
        for n in sizes
    ]


def map_targets(gen, sizes):
    out = []
    for n in sizes:
        pts = torch.randn(n, P, 2, generator=gen) * 10
        closed = torch.arange(n) % 2 == 1
        pts[closed, -1] = pts[closed, 0]  # closed polygons repeat their first point last
        out.append({"labels": torch.randint(0, C, (n,), generator=gen), "points": pts, "closed": closed})
    return out


def as_pairs(match):
    return {int(j): int(i) for i, j in zip(match[0], match[1], strict=True)}


def test_batched_equals_per_sample_and_empty_targets():
    gen = torch.Generator().manual_seed(0)
    sizes, q = [3, 0, 5], 8
    logits, centers = torch.randn(3, q, C, generator=gen), torch.randn(3, q, 2, generator=gen) * 20
    tgts = agent_targets(gen, sizes)
    agent = AgentMatcher(cost_class=2.0, cost_center=1.0, scale=10.0)
    batched = agent(logits, centers, tgts)
    mlogits, mpoints = torch.randn(3, q, C, generator=gen), torch.randn(3, q, P, 2, generator=gen) * 10
    mtgts = map_targets(gen, sizes)
    mapm = MapMatcher(cost_class=1.0, cost_points=1.0, scale=5.0)
    mbatched = mapm(mlogits, mpoints, mtgts)
    for b, n in enumerate(sizes):
        single = agent(logits[b : b + 1], centers[b : b + 1], [tgts[b]])[0]
        msingle = mapm(mlogits[b : b + 1], mpoints[b : b + 1], [mtgts[b]])[0]
        assert all(torch.equal(x, y) for x, y in zip(batched[b], single, strict=True))
        assert all(torch.equal(x, y) for x, y in zip(mbatched[b], msingle, strict=True))
        assert len(batched[b][0]) == len(mbatched[b][0]) == n
        assert batched[b][0].dtype == batched[b][1].dtype == torch.int64
    assert mbatched[1][2].shape == (0, P, 2)


def test_prediction_permutation_permutes_assignment():
    gen = torch.Generator().manual_seed(1)
    q = 10
    logits, centers = torch.randn(1, q, C, generator=gen), torch.randn(1, q, 2, generator=gen) * 20
    mpoints = torch.randn(1, q, P, 2, generator=gen) * 10
    perm = torch.randperm(q, generator=gen)
    agent, mapm = AgentMatcher(1.0, 1.0, scale=10.0), MapMatcher(1.0, 1.0)
    tgts, mtgts = agent_targets(gen, [6]), map_targets(gen, [6])
    base, moved = agent(logits, centers, tgts)[0], agent(logits[:, perm], centers[:, perm], tgts)[0]
    assert as_pairs(base) == {j: int(perm[i]) for j, i in as_pairs(moved).items()}
    mbase, mmoved = mapm(logits, mpoints, mtgts)[0], mapm(logits[:, perm], mpoints[:, perm], mtgts)[0]
    assert as_pairs(mbase) == {j: int(perm[i]) for j, i in as_pairs(mmoved).items()}
    assert torch.equal(mbase[2][mbase[1].argsort()], mmoved[2][mmoved[1].argsort()])


def test_perfect_prediction_matches_its_slots():
    gen = torch.Generator().manual_seed(2)
    q, slots = 12, torch.tensor([7, 2, 10, 4])
    tgt, mtgt = agent_targets(gen, [4])[0], map_targets(gen, [4])[0]
    logits = torch.full((1, q, C), -8.0)
    logits[0, slots, tgt["labels"]] = 8.0
    centers = torch.full((1, q, 2), 1000.0)
    centers[0, slots] = tgt["centers"]
    assert as_pairs(AgentMatcher(1.0, 1.0)(logits, centers, [tgt])[0]) == dict(enumerate(slots.tolist()))
    mlogits = torch.full((1, q, C), -8.0)
    mlogits[0, slots, mtgt["labels"]] = 8.0
    points = torch.full((1, q, P, 2), 1000.0)
    points[0, slots] = mtgt["points"]
    rows, cols, ordered = MapMatcher(1.0, 1.0)(mlogits, points, [mtgt])[0]
    assert as_pairs((rows, cols)) == dict(enumerate(slots.tolist()))
    assert torch.equal(ordered, points[0, rows])


def test_reversed_polyline_same_cost_and_ordered_like_prediction():
    gen = torch.Generator().manual_seed(3)
    tgt = torch.randn(3, P, 2, generator=gen) * 10
    pred = tgt + 0.05 * torch.randn(3, P, 2, generator=gen)
    closed = torch.zeros(3, dtype=torch.bool)
    cost, _ = ordered_points_cost(pred, tgt, closed)
    cost_rev, _ = ordered_points_cost(pred, tgt.flip(1), closed)
    torch.testing.assert_close(cost, cost_rev)
    target = {"labels": torch.zeros(3, dtype=torch.int64), "points": tgt.flip(1), "closed": closed}
    rows, cols, ordered = MapMatcher(1.0, 1.0)(torch.zeros(1, 3, C), pred[None], [target])[0]
    assert torch.equal(rows, cols) and torch.equal(ordered, tgt)


def test_closed_polygon_any_start_and_direction_has_zero_cost():
    gen = torch.Generator().manual_seed(4)
    ring = torch.randn(P - 1, 2, generator=gen) * 10
    poly = torch.cat([ring, ring[:1]])
    closed = torch.ones(1, dtype=torch.bool)
    for shifted in (ring.roll(2, 0), ring.flip(0).roll(3, 0)):
        tgt = torch.cat([shifted, shifted[:1]])[None]
        cost, _ = ordered_points_cost(poly[None], tgt, closed)
        assert float(cost) == 0.0
        target = {"labels": torch.zeros(1, dtype=torch.int64), "points": tgt, "closed": closed}
        _, _, ordered = MapMatcher(0.0, 1.0)(
            torch.zeros(1, 2, C), torch.stack([poly, poly + 50])[None], [target]
        )[0]
        assert torch.equal(ordered[0], poly)
    # An open polyline must not get the cyclic shifts.
    open_cost, _ = ordered_points_cost(poly[None], tgt, torch.zeros(1, dtype=torch.bool))
    assert float(open_cost) > 0.0


def test_fewer_queries_than_targets_returns_q_matches():
    gen = torch.Generator().manual_seed(5)
    q, n = 3, 7
    agent = AgentMatcher(1.0, 1.0)(torch.randn(1, q, C), torch.randn(1, q, 2), agent_targets(gen, [n]))[0]
    mapm = MapMatcher(1.0, 1.0)(torch.randn(1, q, C), torch.randn(1, q, P, 2), map_targets(gen, [n]))[0]
    for rows, cols in (agent, mapm[:2]):
        assert torch.equal(rows, torch.arange(q)) and len(set(cols.tolist())) == q and int(cols.max()) < n
    assert mapm[2].shape == (q, P, 2)
