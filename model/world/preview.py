"""A one-picture summary of a sample: the six views, a bird's-eye view of the labels, and text.

matplotlib is imported inside ``draw_preview`` only, so importing the world package never pulls
it in (nor a display backend: Agg is selected before pyplot is loaded).
"""

from __future__ import annotations

import textwrap

import numpy as np

from model.world.classes import (
    AGENT_CLASSES,
    COMMANDS,
    EGO_LENGTH,
    EGO_REAR_OVERHANG,
    EGO_WIDTH,
    MAP_CLASSES,
)

# nuScenes' arrangement; values index the rig order of camera.CAMERAS.
_GRID = (("CAM_FRONT_LEFT", 2), ("CAM_FRONT", 0), ("CAM_FRONT_RIGHT", 1),
         ("CAM_BACK_LEFT", 4), ("CAM_BACK", 3), ("CAM_BACK_RIGHT", 5))  # fmt: skip
MAP_COLORS = ("tab:orange", "tab:blue", "tab:red")  # divider, ped_crossing, boundary
AGENT_COLORS = ("darkgreen", "tab:brown", "tab:purple", "limegreen", "tab:cyan", "dimgray")
RANGE_X, RANGE_Y = 30.0, 15.0  # m, half extents of the bird's-eye view


def rect(x: float, y: float, length: float, width: float, yaw: float, rear: float | None = None):
    """Corners [5, 2] (closed) of an oriented rectangle; ``rear`` puts the origin that far
    ahead of the back edge instead of at the centre."""
    x0 = -length / 2 if rear is None else -rear
    lx = np.array([x0, x0 + length, x0 + length, x0, x0])
    ly = np.array([-width, -width, width, width, -width]) / 2
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([x + c * lx - s * ly, y + s * lx + c * ly], axis=1)


def _bev(ax, sample: dict) -> None:
    # The plot's horizontal axis is -y (left is left) and its vertical axis is x (forward is up).
    def plot(xy, *args, **kw):
        xy = np.asarray(xy).reshape(-1, 2)
        ax.plot(-xy[:, 1], xy[:, 0], *args, **kw)

    pts, cls = sample["map_points"], sample["map_cls"]
    for k in np.flatnonzero(sample["map_mask"]):
        plot(pts[k], color=MAP_COLORS[int(cls[k])], lw=1.2)
    boxes, acls, vel = sample["agent_boxes"], sample["agent_cls"], sample["agent_vel"]
    fut, fmask = sample["agent_future"], sample["agent_future_mask"]
    for k in np.flatnonzero(sample["agent_mask"]):
        x, y, _, length, width, _, yaw = (float(v) for v in boxes[k])
        color = AGENT_COLORS[int(acls[k]) % len(AGENT_COLORS)]
        plot(rect(x, y, length, width, yaw), color=color, lw=1.2)
        plot([[x, y], [x + length / 2 * np.cos(yaw), y + length / 2 * np.sin(yaw)]], color=color, lw=0.8)
        vx, vy = (float(v) for v in vel[k])
        if np.hypot(vx, vy) > 0.2:
            ax.arrow(
                -y, x, -vy * 0.5, vx * 0.5, color=color, width=0.08, head_width=0.5, length_includes_head=True
            )
        if fmask[k].any():
            plot(np.concatenate([[[x, y]], fut[k][fmask[k]]]), ":", color=color, lw=1.0)
    plot(rect(0.0, 0.0, EGO_LENGTH, EGO_WIDTH, 0.0, rear=EGO_REAR_OVERHANG), color="black", lw=1.5)
    hist = np.concatenate([sample["ego_history"], np.zeros((1, 2))])
    plot(hist, "-o", color="grey", ms=2.5, lw=1.2)
    future = sample["ego_future"][np.asarray(sample["ego_future_mask"], bool)]
    plot(np.concatenate([np.zeros((1, 2)), future]), "-", color="red", lw=1.8)
    plot(future, "o", color="red", ms=3.5)
    ax.set_xlim(-RANGE_Y, RANGE_Y)  # plotting -y puts y = +15 (left) at the left edge
    ax.set_ylim(-RANGE_X, RANGE_X)
    ax.set_aspect("equal")
    ax.set_xticks([-10, 0, 10], ["10 L", "0", "10 R"])
    ax.set_xlabel("y (m, left ←)")
    ax.set_ylabel("x (m, forward ↑)")
    ax.grid(alpha=0.25)
    handles = [ax.plot([], [], color=c, label=n)[0] for c, n in zip(MAP_COLORS, MAP_CLASSES, strict=True)]
    handles += [
        ax.plot([], [], color=c, label=n)[0] for c, n in zip(AGENT_COLORS, AGENT_CLASSES, strict=True)
    ]
    ax.legend(handles=handles, fontsize=6, loc="lower left", ncol=2, framealpha=0.7)
    ax.set_title("BEV (ego frame)", fontsize=9)


def _text(sample: dict) -> str:
    speed, accel, yaw_rate = (float(v) for v in sample["ego_status"])
    command = int(sample["command"])
    lines = [
        f"command: {COMMANDS[command] if 0 <= command < len(COMMANDS) else command}",
        f"speed: {speed:.1f} m/s   accel: {accel:+.1f} m/s²",
        f"yaw rate: {yaw_rate:+.3f} rad/s",
        f"scenario: {sample.get('scenario', '?')}",
        "tags: " + (", ".join(sample.get("tags", [])) or "-"),
        "",
    ]
    for qa in list(sample.get("qa", []))[:6]:
        lines += textwrap.wrap(f"[{qa['category']}] Q: {qa['question']}", 48)
        lines += textwrap.wrap(f"A: {qa['answer']}", 48, initial_indent="  ", subsequent_indent="  ")
        lines.append("")
    return "\n".join(lines)


def draw_preview(sample: dict, out_path: str) -> None:
    """Write a PNG (or any format matplotlib infers from ``out_path``) of one sample."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = np.asarray(sample["images"])
    h, w = images.shape[1:3]
    # Size the views so that their two rows are about as tall as the 60 m x 30 m BEV beside them.
    bev_h = 6.4
    view_w = min(5.0, (bev_h / 2 - 0.3) * w / h)  # inches per camera view
    fig_h = max(2 * (view_w * h / w + 0.3), bev_h) + 0.4
    fig = plt.figure(figsize=(3 * view_w + bev_h / 2 + 4.0, fig_h), dpi=110)
    outer = fig.add_gridspec(1, 3, width_ratios=[3 * view_w, bev_h / 2 + 0.6, 3.4], wspace=0.12)
    views = outer[0].subgridspec(2, 3, wspace=0.04, hspace=0.12)
    for slot, (name, index) in enumerate(_GRID):
        ax = fig.add_subplot(views[slot // 3, slot % 3])
        ax.imshow(images[index])
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    _bev(fig.add_subplot(outer[1]), sample)
    ax = fig.add_subplot(outer[2])
    ax.axis("off")
    ax.text(
        0.0, 1.0, _text(sample), va="top", ha="left", fontsize=7, family="monospace", transform=ax.transAxes
    )
    fig.savefig(out_path, bbox_inches="tight")
    plt.close(fig)
