"""A picture of one plan: ``python -m model.visualize --checkpoint PATH --data DIR --index I --out plan.png``.

Left, the front camera with the predicted (blue) and ground-truth (red) trajectories drawn on
the road; right, the bird's-eye view with the predicted agents and map (solid), the labels
(faint) and both trajectories. The frame fuses its previous keyframe's BEV, as when streamed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from model.checkpoint import load_model
from model.postprocess import decode_agents, decode_map
from model.world.camera import project
from model.world.classes import COMMANDS, EGO_LENGTH, EGO_REAR_OVERHANG, EGO_WIDTH
from model.world.preview import AGENT_COLORS, MAP_COLORS, RANGE_X, RANGE_Y, rect
from model.world.reader import WorldReader

FRONT = 0  # CAM_FRONT in the rig order
PRED, GT = "tab:blue", "red"


@torch.no_grad()
def plan_sample(model, reader: WorldReader, index: int) -> tuple[dict, dict[str, np.ndarray]]:
    """Run the planner on sample ``index``, fusing its previous keyframe's BEV when it has one
    -> (the sample's labels and images, the planner's outputs for it)."""

    def inputs(i: int):
        s = reader[i]
        images = torch.from_numpy(np.ascontiguousarray(s["images"].transpose(0, 3, 1, 2)))[None]
        return s, images, torch.from_numpy(s["ego2img"])[None]

    sample, images, ego2img = inputs(index)
    prev, has_prev = None, torch.zeros(1)
    if sample["prev_index"] >= 0:
        _, prev_images, prev_e2i = inputs(sample["prev_index"])
        prev, has_prev = model.lift_bev(prev_images, prev_e2i), torch.ones(1)
    out = model(images, ego2img, torch.tensor([int(sample["command"])]),
                torch.from_numpy(sample["ego_status"])[None], prev, has_prev)  # fmt: skip
    return sample, {k: v[0].numpy() for k, v in out.items()}


def _ground_line(traj: np.ndarray, ego2img: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Pixels [K, 2] of a trajectory [T, 2] on the road (z = 0), from the ego origin on, densified
    so the line bends as the path does; points behind the camera are dropped."""
    pts = np.concatenate([np.zeros((1, 2)), traj])
    t = np.linspace(0, len(pts) - 1, 20 * len(pts))
    dense = np.stack([np.interp(t, np.arange(len(pts)), pts[:, k]) for k in (0, 1)], -1)
    uv, depth = project(np.concatenate([dense, np.zeros((len(dense), 1))], 1), ego2img)
    h, w = hw
    keep = (depth > 0.5) & (uv[:, 0] > -w) & (uv[:, 0] < 2 * w) & (uv[:, 1] < 2 * h)
    return uv[keep]


def draw_plan(res: dict, pred: dict, out_path: str, threshold: float = 0.3) -> None:
    """res: a sample (labels, images); pred: the planner's outputs for it, batch axis dropped."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    image = res["images"][FRONT]
    h, w = image.shape[:2]
    fig, (cam, bev) = plt.subplots(1, 2, figsize=(13, 6.2), dpi=110, gridspec_kw={"width_ratios": [2.2, 1]})
    cam.imshow(image, extent=(0, w, h, 0))
    gt = res["ego_future"][res["ego_future_mask"].astype(bool)]
    for traj, color, label in ((gt, GT, "ground truth"), (pred["trajectory"], PRED, "plan")):
        uv = _ground_line(traj, res["ego2img"][FRONT], (h, w))
        cam.plot(uv[:, 0], uv[:, 1], color=color, lw=2.5, label=label)
    cam.set_xlim(0, w)
    cam.set_ylim(h, 0)
    cam.axis("off")
    cam.legend(loc="lower right", fontsize=8)
    speed = float(res["ego_status"][0])
    # the odometry's reading beside the truth (arc per 0.5 s keyframe); zero for a first frame
    seen = f" (odometry {float(pred['ego_motion'][0]) / 0.5:.1f})" if "ego_motion" in pred else ""
    cam.set_title(f"CAM_FRONT · command {COMMANDS[int(res['command'])]} · {speed:.1f} m/s{seen} · "
                  f"{res.get('scenario', '?')}", fontsize=9)  # fmt: skip

    def plot(xy, *args, **kw):  # BEV axes: horizontal -y (left is left), vertical x (forward is up)
        xy = np.asarray(xy).reshape(-1, 2)
        bev.plot(-xy[:, 1], xy[:, 0], *args, **kw)

    for k in np.flatnonzero(res["map_mask"]):
        plot(res["map_points"][k], color=MAP_COLORS[int(res["map_cls"][k])], lw=3, alpha=0.2)
    for k in np.flatnonzero(res["agent_mask"]):
        x, y, _, length, width, _, yaw = (float(v) for v in res["agent_boxes"][k])
        plot(rect(x, y, length, width, yaw), color="grey", lw=3, alpha=0.3)
    for m in decode_map(pred["map_logits"], pred["map_points"], threshold):
        plot(m["points"], color=MAP_COLORS[m["cls"]], lw=1.2)
    agents = decode_agents(pred["agent_logits"], pred["agent_boxes"], pred["agent_vel"], pred["agent_future"],
                           threshold)  # fmt: skip
    for a in agents:
        x, y, _, length, width, _, yaw = a["box"]
        color = AGENT_COLORS[a["cls"]]
        plot(rect(x, y, length, width, yaw), color=color, lw=1.2)
        plot(np.concatenate([[[x, y]], a["future"]]), ":", color=color, lw=1.0)
    plot(rect(0.0, 0.0, EGO_LENGTH, EGO_WIDTH, 0.0, rear=EGO_REAR_OVERHANG), color="black", lw=1.5)
    plot(np.concatenate([np.zeros((1, 2)), gt]), "-o", color=GT, lw=1.8, ms=3)
    plot(np.concatenate([np.zeros((1, 2)), pred["trajectory"]]), "-o", color=PRED, lw=1.8, ms=3)
    bev.set_xlim(-RANGE_Y, RANGE_Y)
    bev.set_ylim(-RANGE_X, RANGE_X)
    bev.set_aspect("equal")
    bev.grid(alpha=0.25)
    bev.set_xticks([-10, 0, 10], ["10 L", "0", "10 R"])
    bev.set_title(f"BEV: {len(agents)} agents, predicted solid, labels faint", fontsize=9)
    fig.savefig(out_path, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.visualize", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--index", type=int, required=True)
    p.add_argument("--out", default="plan.png")
    p.add_argument("--threshold", type=float, default=0.3, help="score above which a detection is drawn")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    try:
        reader = WorldReader(args.data, args.split)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    if not 0 <= args.index < len(reader):
        print(f"--index must be in [0, {len(reader)}): the {args.split} split has {len(reader)} samples",
              file=sys.stderr)  # fmt: skip
        return 2
    model, _ = load_model(args.checkpoint)
    if not hasattr(model, "lift_bev"):
        print(f"{args.checkpoint} is not a vision planner", file=sys.stderr)
        return 2
    draw_plan(*plan_sample(model, reader, args.index), args.out, args.threshold)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
