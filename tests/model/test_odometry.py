"""Visual odometry: the packing of the ground map, the motion it finds between two views of a
known ground, and the target it is trained against."""

import math

import numpy as np
import pytest
import torch

from model.config import BASE, TINY
from model.ground_map import pack, unpack
from model.odometry import GroundOdometry, motion_target
from model.planner import RANGE_X, RANGE_Y


def test_pack_unpack_round_trip():
    x = torch.randn(2, 2, 120, 60)
    packed = pack(x, 6)
    assert packed.shape == (2, 72, 20, 10)
    torch.testing.assert_close(unpack(packed, 6), x)
    # a BEV cell holds the ground cells under it
    torch.testing.assert_close(packed[0, :36, 3, 4].reshape(6, 6), x[0, 0, 18:24, 24:30])


def _texture(x: torch.Tensor, y: torch.Tensor, seed: int = 0) -> torch.Tensor:
    """A smooth random ground (wavelengths 2-8 m, so the 0.5 m map resolves it), x, y in metres."""
    g = np.random.default_rng(seed)
    out = torch.zeros_like(x)
    for _ in range(12):
        k = 2 * math.pi / g.uniform(2.0, 8.0)
        a = g.uniform(0, 2 * math.pi)
        out += torch.cos(k * (x * math.cos(a) + y * math.sin(a)) + g.uniform(0, 2 * math.pi))
    return out


def _maps(odo: GroundOdometry, arc: float, yaw: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Packed ground maps of the previous frame and of this one, the ego having driven ``arc``
    metres and turned ``yaw`` radians in between."""
    res = 2 * RANGE_X / odo.gx
    xs = (torch.arange(odo.gx) + 0.5) * res - RANGE_X
    ys = (torch.arange(odo.gy) + 0.5) * res - RANGE_Y
    qx, qy = torch.meshgrid(xs, ys, indexing="ij")
    tx, ty = arc * math.cos(yaw / 2), arc * math.sin(yaw / 2)  # the chord, in the previous frame
    px = math.cos(yaw) * qx - math.sin(yaw) * qy + tx
    py = math.sin(yaw) * qx + math.cos(yaw) * qy + ty

    def ground(level):
        return pack(torch.stack([level, torch.ones_like(level)])[None], odo.k)

    return ground(_texture(qx, qy)), ground(_texture(px, py))


@pytest.mark.parametrize("arc,yaw", [(0.0, 0.0), (3.1, 0.0), (5.6, 0.12), (1.2, -0.2), (-0.3, 0.0)])
def test_finds_a_known_motion(arc, yaw):
    odo = GroundOdometry(TINY)
    prev, cur = _maps(odo, arc, yaw)
    out = odo(cur, prev, torch.ones(1))
    assert abs(out["motion"][0, 0].item() - arc) < 0.15
    assert abs(out["motion"][0, 1].item() - yaw) < 0.03
    assert out["profile"].shape == (1, odo.arcs + odo.yaws)
    assert out["profile"].max() > 0.9  # the right candidate matches almost perfectly


def test_no_previous_frame_means_no_motion():
    odo = GroundOdometry(BASE)
    prev, cur = _maps(odo, 4.0, 0.0)
    out = odo(cur, prev, torch.zeros(1))
    assert not out["motion"].any() and not out["profile"].any()


def test_ground_res_must_divide_a_square_bev_cell():
    from dataclasses import replace

    with pytest.raises(ValueError, match="must divide"):
        GroundOdometry(replace(TINY, ground_res=0.7))
    with pytest.raises(ValueError, match="square"):
        GroundOdometry(replace(TINY, bev_size=(20, 12)))  # 3 m by 2.5 m cells


def test_motion_target_from_the_track():
    """The ego's position one keyframe back, on arcs of known length and turn, gives them back."""
    for arc, yaw in [(5.0, 0.0), (4.0, 0.2), (3.0, -0.25), (-2.0, 0.0), (0.0, 0.0)]:
        if abs(yaw) > 0:
            r = arc / yaw  # turning radius, centre at (0, r) in the previous frame
            tx, ty = r * math.sin(yaw), r * (1 - math.cos(yaw))
        else:
            tx, ty = arc, 0.0
        # the previous origin seen from the current frame: -R(-yaw) t
        c, s = math.cos(yaw), math.sin(yaw)
        back = torch.tensor([[-(c * tx + s * ty), -(-s * tx + c * ty)]])
        history = torch.cat([torch.zeros(1, 3, 2), back[:, None]], 1)  # [1, 4, 2]; earlier rows unused
        got = motion_target(history)[0]
        assert abs(got[0].item() - arc) < 1e-3 and abs(got[1].item() - yaw) < 1e-3, (arc, yaw, got)
