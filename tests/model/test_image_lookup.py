"""The image lookup: it samples the views where a point projects, averages the views that see it,
and starts as a no-op inside the refinement of a trained planner."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from model.config import TINY
from model.image_lookup import ImageLookup, sample_views
from model.planner import Planner
from model.world.camera import CameraRig

H, W = 96, 160
LOOKING = replace(TINY, agent_refine=2, agent_image_lookup=True)


def rig(b: int = 1) -> torch.Tensor:
    return torch.from_numpy(CameraRig.build(H, W).ego2img).float().expand(b, -1, -1, -1)


def pixel_ramp(views: int = 6, stride: int = 8) -> torch.Tensor:
    """Features whose channels are each cell centre's pixel (u, v) plus 1000 x its view's index, so
    a bilinear sample reads back where it landed, and in which view."""
    h, w = H // stride, W // stride
    u = (torch.arange(w) + 0.5) * stride
    v = (torch.arange(h) + 0.5) * stride
    uv = torch.stack(torch.meshgrid(u, v, indexing="xy"))  # [2, h, w]
    return torch.stack([uv + 1000 * k for k in range(views)])  # [6, 2, h, w]


def projected(ego2img: torch.Tensor, point: list[float]) -> list[tuple[int, float, float]]:
    """(view, u, v) of each view that sees ``point``, by hand."""
    out = []
    for k, m in enumerate(ego2img[0].numpy()):
        x = m @ np.array([*point, 1.0])
        u, v = x[0] / x[2], x[1] / x[2]
        if x[2] > 0.1 and 0 <= u <= W and 0 <= v <= H:
            out.append((k, u, v))
    return out


def test_a_point_reads_the_pixel_it_projects_to_and_the_mean_of_the_views_that_see_it():
    ego2img, feats = rig(), pixel_ramp()
    ahead, front_left, behind = [12.0, 0.0, 1.0], [9.1, 4.2, 1.0], [-15.0, 0.5, 1.0]
    seen = sample_views(feats, ego2img, (H, W), torch.tensor([[ahead, front_left, behind]]))  # [1, 3, 2]
    for i, point in enumerate((ahead, front_left, behind)):
        views = projected(ego2img, point)
        assert views, point
        want = np.mean([[u + 1000 * k, v + 1000 * k] for k, u, v in views], 0)
        # interior points of a linear ramp: bilinear sampling is exact up to the border cells
        np.testing.assert_allclose(seen[0, i].numpy(), want, atol=1e-2)
    assert len(projected(ego2img, front_left)) == 2  # the overlap of two views: their mean
    assert sample_views(feats, ego2img, (H, W), torch.tensor([[[0.0, 0.0, 40.0]]])).abs().max() == 0


def test_the_lookup_adds_per_height_features_through_a_layer_that_starts_at_zero():
    torch.manual_seed(0)
    look = ImageLookup(2, heights=(0.5, 1.6))
    tokens, centres = torch.randn(1, 3, 2), torch.tensor([[[12.0, 0.0], [8.0, 6.0], [-15.0, 0.5]]])
    torch.testing.assert_close(look(tokens, centres, pixel_ramp(), rig(), (H, W)), tokens)
    with torch.no_grad():
        look.proj.weight.zero_()
        look.proj.weight[0, 3] = 1.0  # output 0 <- the v of the second height
    out = look(tokens, centres, pixel_ramp(), rig(), (H, W))
    high = sample_views(pixel_ramp(), rig(), (H, W), torch.tensor([[[12.0, 0.0, 1.6]]]))
    torch.testing.assert_close(out[0, 0, 0] - tokens[0, 0, 0], high[0, 0, 1])
    torch.testing.assert_close(out[..., 1], tokens[..., 1])


def inputs(b: int = 2):
    images = torch.randint(0, 256, (b, 6, 3, H, W), dtype=torch.uint8)
    return images, rig(b), torch.tensor([0, 2][:b])


def test_it_starts_as_a_no_op_on_a_trained_planner_and_then_changes_what_the_heads_read():
    torch.manual_seed(0)
    plain = Planner(TINY).eval()
    model = Planner(LOOKING).eval()
    loaded = model.load_state_dict(plain.state_dict(), strict=False)
    assert all(k.startswith("encoder.refine.") for k in loaded.missing_keys)
    assert any(".lookups." in k for k in loaded.missing_keys)
    model.encoder.refine.copy_from(model.encoder.agents.layers[-1])
    with torch.no_grad():
        model.encoder.refine.gates.fill_(1.0)  # open: the layers, and their lookups, count
    x = inputs()
    with torch.no_grad():
        before = model(*x)
        for look in model.encoder.refine.lookups:
            torch.nn.init.normal_(look.proj.weight, std=0.02)
        after = model(*x)
    assert not torch.allclose(before["agent_logits"], after["agent_logits"])


def test_the_lookup_learns_in_training():
    torch.manual_seed(0)
    model = Planner(replace(LOOKING, image_size=(32, 48))).train()
    images = torch.randint(0, 256, (2, 6, 3, 32, 48), dtype=torch.uint8)
    ego2img = torch.from_numpy(CameraRig.build(32, 48).ego2img).float().expand(2, -1, -1, -1)
    out = model(images, ego2img, torch.tensor([0, 2]))
    out["agent_logits"].sum().backward()
    assert all(look.proj.weight.grad.abs().sum() > 0 for look in model.encoder.refine.lookups)


def test_the_lookup_needs_the_refinement():
    with pytest.raises(ValueError, match="agent_refine"):
        Planner(replace(TINY, agent_image_lookup=True))
