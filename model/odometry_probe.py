"""How well the cameras show the ego's own motion: ``python -m model.odometry_probe --data DIR``.

The vision planners' largest error is their own speed (cruise at 10 m/s: the 4,000-step control's
L2 Ave_all is 2.1 m, constant velocity's 0.01 m). This probe streams a split's scenes through the
visual odometry (``model/odometry.py``, no trained weights) and reports, per scenario, on every
frame with a previous one:

- the speed it reads (its motion over the last keyframe / 0.5 s) against the ego's own track:
  median and 90th percentile of the error; with ``--reader`` the speed the learned motion reader
  reads (``model/motion_reader.py``) in place of the correlation's;
- how often the ground under no motion at all matches this frame as well as the ground under the
  true motion, for frames where the ego moves faster than 2 m/s: the share where forward motion
  is not visible on the ground map at this image size;
- with ``--status-planner`` (a planner trained on the true ego status, the "+" variants), its L2
  Ave_all when it plans with the status the odometry reads instead (speed and yaw rate; no
  acceleration, whose derivative of two readings is noise), beside the true status and the true
  status without acceleration.

``--picture PNG --index N`` draws frame N's ground map, its previous frame's, their difference
under no motion, and the front camera.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model.checkpoint import load_model
from model.config import CONFIGS
from model.evaluate import load_labels, scene_chains
from model.ground_map import unpack
from model.motion_reader import load_reader
from model.odometry import GroundOdometry, motion_target
from model.world.reader import WorldReader
from model.world.scenes import KEYFRAME_S

MOVING = 2.0  # m/s: above it, a frame counts for the no-motion share


def _images(reader: WorldReader, i: int) -> torch.Tensor:
    images = reader[i]["images"].transpose(0, 3, 1, 2)[None]  # [1, 6, 3, H, W]
    return torch.from_numpy(np.ascontiguousarray(images))


@torch.no_grad()
def probe(
    odo: GroundOdometry, reader: WorldReader, labels: dict, scenes: int, planner=None, motion_reader=None
) -> dict:
    """Per frame with a previous one: the true and read motion, the correlation at the true, the
    zero and the best candidate; with ``planner``, its plans under each status. With
    ``motion_reader`` (``model/motion_reader.py``) the motion is its reading, not the correlation's."""
    truth = motion_target(torch.from_numpy(labels["ego_history"])).numpy()  # [N, 2]
    cand = odo.candidates.numpy()
    zero = int(np.argmin(np.abs(cand).sum(1)))
    rows: dict[str, list] = {k: [] for k in ("index", "true", "read", "ncc_true", "ncc_zero", "ncc_best")}
    plans: dict[str, list] = {"true": [], "true, no accel.": [], "odometry": []}
    chains = scene_chains(reader)[::scenes]
    for chain in tqdm(chains, unit="scene", desc="odometry probe"):
        prev_map, states = None, {}
        for i in chain:
            images, ego2img = _images(reader, i), torch.from_numpy(labels["ego2img"][i][None])
            ground = odo.ground_map(images, ego2img)
            read = None
            if prev_map is not None:
                seen = odo(ground, prev_map, torch.ones(1))
                ncc, read = seen["ncc"], seen["motion"][0].numpy()  # [1, K], [2]
                if motion_reader is not None:
                    read = motion_reader(ground, prev_map, torch.ones(1))[0].numpy()
                near = int(np.argmin(np.abs(cand - truth[i]).sum(1)))
                rows["index"].append(i)
                rows["true"].append(truth[i])
                rows["read"].append(read)
                rows["ncc_true"].append(float(ncc[0, near]))
                rows["ncc_zero"].append(float(ncc[0, zero]))
                rows["ncc_best"].append(float(ncc.max()))
            if planner is not None:
                states = _plan_all(planner, images, ego2img, labels, i, read, states, plans)
            prev_map = ground
    out = {k: np.asarray(v) for k, v in rows.items()}
    if planner is not None:  # each status's trajectories [n, 6, 2], in the order of out["index"]
        out["plans"] = {k: np.stack(v) if v else np.zeros((0, 6, 2), np.float32) for k, v in plans.items()}
    return out


def _plan_all(planner, images, ego2img, labels, i, read, states: dict, plans: dict) -> dict:
    """Plan frame i under each status, each with its own stream (``states``: status -> the
    previous frame's bev_state; returns this frame's). A first frame has no odometry reading
    (``read`` None): it plans with the true status, and is left out of the comparison."""
    true = torch.from_numpy(labels["ego_status"][i][None])
    no_accel = true.clone()
    no_accel[:, 1] = 0.0
    odo = no_accel if read is None else torch.tensor([[read[0] / KEYFRAME_S, 0.0, read[1] / KEYFRAME_S]])
    command = torch.from_numpy(labels["command"][i][None])
    nxt = {}
    for name, status in (("true", true), ("true, no accel.", no_accel), ("odometry", odo)):
        prev = states.get(name)
        has = torch.ones(1) if prev is not None else torch.zeros(1)
        prev = prev if prev is not None else torch.zeros(1, *planner.state_shape)
        out = planner(images, ego2img, command, status, prev, has)
        if read is not None:
            plans[name].append(out["trajectory"][0].numpy())
        nxt[name] = out["bev_state"]
    return nxt


def report(rows: dict, reader: WorldReader, labels: dict) -> dict:
    scenario = np.array([reader.meta[i]["scenario"] for i in rows["index"]])
    speed = rows["true"][:, 0] / KEYFRAME_S
    err = np.abs(rows["read"][:, 0] - rows["true"][:, 0]) / KEYFRAME_S
    flat = rows["ncc_zero"] >= rows["ncc_true"]
    plan_l2 = {  # per status, each frame's L2 averaged over its waypoints [n]
        k: np.linalg.norm(t - labels["ego_future"][rows["index"]], axis=-1).mean(-1)
        for k, t in rows.get("plans", {}).items()
    }
    out = {}
    for name in [*sorted(set(scenario)), "all"]:
        m = scenario == name if name != "all" else np.ones(len(scenario), bool)
        moving = m & (np.abs(speed) > MOVING)
        out[name] = {
            "frames": int(m.sum()), "speed": float(np.abs(speed[m]).mean()),
            "err_median": float(np.median(err[m])), "err_p90": float(np.percentile(err[m], 90)),
            "moving": int(moving.sum()),
            "no_motion_share": float(flat[moving].mean()) if moving.any() else None,
        }  # fmt: skip
        for plan, l2 in plan_l2.items():
            out[name][f"l2 ({plan})"] = float(l2[m].mean())
    return out


def markdown(table: dict) -> str:
    plans = [k for k in table["all"] if k.startswith("l2 (")]
    head = ["scenario", "frames", "speed (m/s)", "speed read: median / p90 error (m/s)",
            "moving frames where no motion matches as well"]  # fmt: skip
    head += [f"status planner {p}" for p in plans]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for name, r in table.items():
        share = r["no_motion_share"]
        share = "n/a" if share is None else f"{100 * share:.0f}% of {r['moving']}"
        err = f"{r['err_median']:.2f} / {r['err_p90']:.2f}"
        cells = [name, str(r["frames"]), f"{r['speed']:.1f}", err, share]
        lines.append("| " + " | ".join(cells + [f"{r[p]:.2f} m" for p in plans]) + " |")
    return "\n".join(lines) + "\n"


def picture(odo: GroundOdometry, reader: WorldReader, labels: dict, index: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prev = int(reader.prev_index[index])
    if prev < 0:
        raise ValueError(f"frame {index} is its scene's first: it has no previous frame")
    maps = []
    for i in (prev, index):
        ground = odo.ground_map(_images(reader, i), torch.from_numpy(labels["ego2img"][i][None]))
        maps.append(unpack(ground, odo.k)[0, 0])  # the grey level [gx, gy]
    speed = float(labels["ego_status"][index][0])
    fig, ax = plt.subplots(1, 4, figsize=(15, 4.5))
    for a, img, frame in ((ax[0], maps[0], prev), (ax[1], maps[1], index)):
        a.imshow(img.numpy(), cmap="gray", origin="lower")
        a.set_title(f"ground, frame {frame}")
    diff = (maps[1] - maps[0]).numpy()
    ax[2].imshow(diff, cmap="bwr", origin="lower", vmin=-abs(diff).max(), vmax=abs(diff).max())
    ax[2].set_title("difference under no motion")
    ax[3].imshow(reader[index]["images"][0])
    ax[3].set_title(f"front camera, {speed:.1f} m/s")
    for a in ax[:3]:
        a.set_xlabel("y (0.5 m cells)")
        a.set_ylabel("x, forward (0.5 m cells)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def scatter(rows: dict, reader: WorldReader, path: Path, title: str) -> None:
    """The speed read against the ego's own, one dot per frame, coloured by scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenario = np.array([reader.meta[i]["scenario"] for i in rows["index"]])
    true, read = rows["true"][:, 0] / KEYFRAME_S, rows["read"][:, 0] / KEYFRAME_S
    fig, ax = plt.subplots(figsize=(6.5, 6))
    for name in sorted(set(scenario)):
        m = scenario == name
        ax.scatter(true[m], read[m], s=4, alpha=0.5, label=name)
    lo, hi = min(true.min(), read.min()), max(true.max(), read.max())
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
    ax.set_xlabel("the ego's speed over the last keyframe (m/s)")
    ax.set_ylabel("speed read (m/s)")
    ax.set_title(title)
    ax.legend(markerscale=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.odometry_probe", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--split", default="val")
    p.add_argument("--config", choices=sorted(CONFIGS), default="tiny", help="the image size and BEV grid")
    p.add_argument("--every", type=int, default=1, help="every Nth scene")
    p.add_argument("--reader", type=Path, help="a motion reader's checkpoint: its reading")
    p.add_argument("--status-planner", type=Path, help="a planner checkpoint trained with the ego status")
    p.add_argument("--picture", type=Path)
    p.add_argument("--scatter", type=Path, help="draw the speed read against the true one here (PNG)")
    p.add_argument("--index", type=int, help="the frame --picture draws")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        reader = WorldReader(args.data, args.split)
        planner = None
        if args.status_planner:
            planner = load_model(args.status_planner)[0].eval()
            if not planner.cfg.use_ego_status:
                raise ValueError(f"{args.status_planner} does not read the ego status")
        motion_reader = load_reader(args.reader) if args.reader else None
        grid = (planner.cfg if planner is not None else CONFIGS[args.config]).bev_size
        if motion_reader is not None and tuple(motion_reader.cfg.bev_size) != tuple(grid):
            raise ValueError(f"the reader's BEV grid {motion_reader.cfg.bev_size} is not {grid}")
        if args.picture and args.index is None:
            raise ValueError("--picture needs --index")
    except (FileNotFoundError, ValueError) as err:
        print(f"odometry_probe: {err}", file=sys.stderr)
        return 2
    cfg = planner.cfg if planner is not None else CONFIGS[args.config]
    odo = GroundOdometry(replace(cfg, odometry=True, temporal=True)).eval()
    labels = load_labels(reader)
    if args.picture:
        try:
            picture(odo, reader, labels, args.index, args.picture)
        except (IndexError, ValueError) as err:
            print(f"odometry_probe: {err}", file=sys.stderr)
            return 2
    rows = probe(odo, reader, labels, args.every, planner, motion_reader)
    table = report(rows, reader, labels)
    if args.scatter:
        scatter(rows, reader, args.scatter, "motion reader" if motion_reader is not None else "correlation")
    print(markdown(table))
    if args.json:
        args.json.write_text(json.dumps(table, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
