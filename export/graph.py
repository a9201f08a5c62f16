"""The planner as the ONNX graph of DESIGN §6 sees it: named inputs in, a fixed tuple of outputs.

Which inputs exist follows the config (``ego_status`` only for the "+" variants, ``prev_bev`` and
``has_prev`` only when temporal), so a served model is never fed a tensor it ignores; with
odometry the graph also returns ``ego_motion``, what the cameras say the ego did since the
previous frame.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.planner import Planner
from model.world.camera import CameraRig

# (name, what the service reads it as); bev is the planner's bev_state: the next frame's prev_bev
OUTPUTS: tuple[tuple[str, str], ...] = (
    ("trajectory", "trajectory"),
    ("trajectories", "trajectories"),
    ("bev", "bev_state"),
    ("agent_logits", "agent_logits"),
    ("agent_boxes", "agent_boxes"),
    ("agent_vel", "agent_vel"),
    ("agent_future", "agent_future"),
    ("map_logits", "map_logits"),
    ("map_points", "map_points"),
)
ODOMETRY_OUTPUT = ("ego_motion", "ego_motion")


def outputs(planner: Planner) -> tuple[tuple[str, str], ...]:
    return (*OUTPUTS, ODOMETRY_OUTPUT) if planner.odometry is not None else OUTPUTS


def output_names(planner: Planner) -> tuple[str, ...]:
    return tuple(name for name, _ in outputs(planner))


def input_names(planner: Planner) -> tuple[str, ...]:
    cfg = planner.cfg
    names = ["images", "ego2img", "command"]
    if cfg.use_ego_status:
        names.append("ego_status")
    if cfg.temporal:
        names += ["prev_bev", "has_prev"]
    return tuple(names)


class PlanGraph(nn.Module):
    """forward(**inputs named by ``input_names``) -> the tensors of ``output_names``, in order."""

    def __init__(self, planner: Planner):
        super().__init__()
        self.planner = planner.eval()
        self.keys = tuple(key for _, key in outputs(planner))

    def forward(
        self,
        images: Tensor,
        ego2img: Tensor,
        command: Tensor,
        ego_status: Tensor | None = None,
        prev_bev: Tensor | None = None,
        has_prev: Tensor | None = None,
    ) -> tuple[Tensor, ...]:
        out = self.planner(images, ego2img, command, ego_status, prev_bev, has_prev)
        return tuple(out[key] for key in self.keys)


def example_inputs(
    planner: Planner, batch: int = 2, seed: int = 0, with_prev: bool = True
) -> dict[str, Tensor]:
    """Inputs of the right shapes and dtypes: random images, the rig's ego2img, mixed commands.

    ``batch`` must be at least 2 for export: torch.export fixes an axis whose example size is 1.
    """
    cfg = planner.cfg
    h, w = cfg.image_size
    g = torch.Generator().manual_seed(seed)
    inputs = {
        "images": torch.randint(0, 256, (batch, 6, 3, h, w), dtype=torch.uint8, generator=g),
        "ego2img": torch.from_numpy(CameraRig.build(h, w).ego2img)[None].repeat(batch, 1, 1, 1),
        "command": torch.arange(batch) % 3,
        "ego_status": torch.rand(batch, 3, generator=g) * torch.tensor([15.0, 2.0, 0.2]),
        "prev_bev": torch.randn(batch, *planner.state_shape, generator=g),
        "has_prev": torch.full((batch,), float(with_prev)),
    }
    return {k: inputs[k] for k in input_names(planner)}
