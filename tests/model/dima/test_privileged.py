"""What a privileged teacher reads: the true agents summarised at PLAN, padding ignored."""

import torch

from model.dima.privileged import AgentSummary, PrivilegedInput, agent_features


def agents(b: int = 2, a: int = 5, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    boxes = torch.rand(b, a, 7, generator=g) * 10
    mask = torch.zeros(b, a, dtype=torch.bool)
    mask[:, :3] = True
    return {"agent_boxes": boxes, "agent_cls": torch.randint(0, 6, (b, a), generator=g),
            "agent_vel": torch.randn(b, a, 2, generator=g), "agent_mask": mask,
            "ego_status": torch.randn(b, 3, generator=g)}  # fmt: skip


def trained(width: int = 16, **kw) -> PrivilegedInput:
    torch.manual_seed(0)
    net = PrivilegedInput(width, **kw)
    for p in net.parameters():  # as if trained: the zero-initialised output layers opened
        torch.nn.init.normal_(p, std=0.3)
    return net


def test_it_starts_at_zero_so_the_mllm_reads_as_before():
    out = PrivilegedInput(16, status=True, agents=True)(agents())
    assert out.shape == (2, 16) and torch.equal(out, torch.zeros(2, 16))


def test_padding_rows_and_their_order_change_nothing_and_no_agents_read_as_zero():
    net, batch = trained(agents=True, status=False), agents()
    base = net(batch)
    padded = batch | {"agent_boxes": batch["agent_boxes"].clone()}
    padded["agent_boxes"][:, 3:] = 99.0  # rows the mask says are empty
    assert torch.allclose(net(padded), base)
    order = torch.tensor([2, 0, 1, 3, 4])  # the same agents in another order
    shuffled = {k: v[:, order] if k.startswith("agent") else v for k, v in batch.items()}
    assert torch.allclose(net(shuffled), base, atol=1e-6)
    none = net(batch | {"agent_mask": torch.zeros_like(batch["agent_mask"])})
    assert torch.isfinite(none).all() and torch.equal(none[0], none[1])  # every empty frame reads alike


def test_a_moved_agent_changes_the_summary_and_the_status_is_ignored_unless_asked():
    net, batch = trained(agents=True, status=False), agents()
    moved = batch | {"agent_boxes": batch["agent_boxes"].clone()}
    moved["agent_boxes"][0, 0, :2] += 5.0
    a, b = net(batch), net(moved)
    assert not torch.allclose(a[0], b[0]) and torch.equal(a[1], b[1])  # only the edited frame
    faster = batch | {"ego_status": batch["ego_status"] + 10}
    assert torch.equal(net(faster), a)
    both = trained(agents=True, status=True)
    assert not torch.allclose(both(faster), both(batch))


def test_the_summary_is_a_max_over_each_agents_features():
    torch.manual_seed(0)
    net = AgentSummary(8)
    torch.nn.init.eye_(net.out.weight)
    b = agents()
    each = net.each(agent_features(b["agent_boxes"], b["agent_cls"], b["agent_vel"]))  # [B, A, 8]
    want = each[:, :3].amax(1)  # the three real agents
    got = net(b["agent_boxes"], b["agent_cls"], b["agent_vel"], b["agent_mask"])
    assert torch.allclose(got, want)
