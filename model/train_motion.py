"""Train the motion reader: ``python -m model.train_motion --data DIR --out DIR``.

The reader (``model/motion_reader.py``) learns the ego's motion between two keyframes from their
ground maps, against the ego's own track (``motion_target``). The maps have no weights before
them, so the split's are computed once (``<data>/ground-<grid>-<res>m/<split>.npy``, float16) and a
step costs the CNN alone. Each pair is mirrored left to right (the yaw changes sign) and played
backwards (arc and yaw change sign: the inverse of an arc is the same arc backwards) at random,
so the reader sees reversing although the expert rarely reverses. The same habits as
``model.train``: a bar, a JSONL log, atomic checkpoints with optimiser, scheduler and step
(``--resume`` continues exactly: each step's batch is drawn from a generator seeded by the step).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch
import torch.nn.functional as F

from model.checkpoint import atomic_save
from model.config import CONFIGS
from model.ground_map import map_cache, split_maps
from model.motion_reader import YAW_SCALE, MotionReader, MotionReaderConfig, reader_checkpoint
from model.odometry import motion_target
from model.train import StepLog, add_run_options, build_optimizer, start_run
from model.world.reader import WorldReader


def motion_pairs(reader: WorldReader) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(this frame, its previous frame, the motion between them [n, 2]) for each frame with a previous one."""
    cur = np.flatnonzero(reader.prev_index >= 0)
    history = np.stack([reader.labels(int(i))["ego_history"] for i in cur])
    return cur, reader.prev_index[cur], motion_target(torch.from_numpy(history)).numpy()


def augment(cur: torch.Tensor, prev: torch.Tensor, target: torch.Tensor, gen: torch.Generator):
    """Per pair, at random: mirrored left to right (yaw negated) and played backwards (both negated)."""
    b = cur.shape[0]
    mirror, back = (torch.rand(b, generator=gen) < 0.5 for _ in range(2))
    cur = torch.where(mirror.view(-1, 1, 1, 1), cur.flip(-1), cur)
    prev = torch.where(mirror.view(-1, 1, 1, 1), prev.flip(-1), prev)
    cur, prev = torch.where(back.view(-1, 1, 1, 1), prev, cur), torch.where(back.view(-1, 1, 1, 1), cur, prev)
    sign = torch.stack([torch.where(back, -1.0, 1.0), torch.where(mirror ^ back, -1.0, 1.0)], 1)
    return cur, prev, target * sign


def loss_of(reader: MotionReader, cur: torch.Tensor, prev: torch.Tensor, target: torch.Tensor) -> dict:
    """Smooth L1 on arc length (m) and on yaw change x 10, unweighted."""
    pred = reader.read(cur, prev)
    return {
        "arc": F.smooth_l1_loss(pred[:, 0], target[:, 0], beta=0.1),
        "yaw": F.smooth_l1_loss(pred[:, 1] * YAW_SCALE, target[:, 1] * YAW_SCALE, beta=0.1),
    }


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m model.train_motion", description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--out", required=True, help="run folder: checkpoint.pt, metrics.jsonl")
    p.add_argument("--config", choices=sorted(CONFIGS), default="tiny", help="its planner (BEV grid)")
    p.add_argument("--width", type=int, default=MotionReaderConfig.width)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=2e-3)
    add_run_options(p, workers=None)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        data = WorldReader(args.data, "train")
    except FileNotFoundError as err:
        print(f"train_motion: {err}", file=sys.stderr)
        return 2
    planner = CONFIGS[args.config]
    cfg = MotionReaderConfig(bev_size=planner.bev_size, ground_res=planner.ground_res, width=args.width)
    _, _, out_dir, ckpt = start_run(args)
    torch.manual_seed(args.seed)
    model = MotionReader(cfg).to(args.device)
    opt, sched = build_optimizer(model, args.lr, args.steps, warmup=100)
    step = 0
    if args.resume and ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step = state["step"]
    maps = split_maps(data, model.ground, map_cache(args.data, model.ground, "train"))
    cur_i, prev_i, targets = motion_pairs(data)
    log = StepLog(args, out_dir, step, 0, False, desc="motion reader")
    record = vars(args) | {"train_split": data.identity()}
    model.train()
    while step < log.stop_at:
        gen = torch.Generator().manual_seed(args.seed * 1_000_003 + step)
        pick = torch.randint(len(cur_i), (args.batch_size,), generator=gen).numpy()
        cur = torch.from_numpy(maps[cur_i[pick]].astype(np.float32))
        prev = torch.from_numpy(maps[prev_i[pick]].astype(np.float32))
        cur, prev, target = augment(cur, prev, torch.from_numpy(targets[pick]), gen)
        losses = loss_of(model, cur.to(args.device), prev.to(args.device), target.to(args.device))
        loss = sum(losses.values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        step += 1
        log.after(step, loss, losses, sched.get_last_lr()[0], {"arc": f"{losses['arc'].item():.3f}"})
        if log.save_due(step):
            training = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict()}
            atomic_save(reader_checkpoint(model, step, record) | training, ckpt)
    log.close()
    print(f"motion reader: {step} steps -> {ckpt}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
