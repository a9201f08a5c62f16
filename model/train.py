"""Train the vision planner (stage 1 of DiMA): ``python -m model.train --config tiny --data DIR --out DIR``.

Progress bar with loss, samples/s and ETA; a JSONL metrics log; checkpoints (config, model,
optimiser, scheduler, step, RNG state) every few minutes and at the end, so ``--resume``
continues a stopped run from its last checkpoint. Multi-process data parallel with
``torchrun --nproc_per_node N -m model.train ...`` (DDP; gloo on CPU, nccl on GPU).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler

from model.admlp import ADMLPConfig
from model.checkpoint import Config, build, config_from, load_model, save_checkpoint, split_note
from model.config import CONFIGS, PlannerConfig
from model.data import WorldDataset, collate
from model.families import family_of
from model.motion_reader import load_reader
from model.planner import upgrade_state_dict
from model.read_status import split_readings

MODELS: dict[str, Config] = {**CONFIGS, "ad_mlp": ADMLPConfig()}
__all__ = ["load_model", "main"]

CHECKPOINT = "checkpoint.pt"


def build_optimizer(model: torch.nn.Module, lr: float, total_steps: int, warmup: int = 200):
    """AdamW (wd 0.01) with linear warm-up then cosine annealing, as the paper trains."""
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)

    def schedule(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total_steps - warmup))))

    return opt, torch.optim.lr_scheduler.LambdaLR(opt, schedule)


def train_step(model, crit, batch: dict, cfg: Config, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """Losses for one batch, by the config's family (``model.families``)."""
    return family_of(cfg).step(model, crit, batch, cfg, gen)


def init_from(model: torch.nn.Module, path: str) -> dict:
    """Load the weights ``model`` shares (by name and shape) with the checkpoint at ``path``; say
    which were new, so a fine-tune that silently started from scratch cannot pass unnoticed.
    Returns the loaded checkpoint."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    theirs = upgrade_state_dict(state["model"])
    ours = model.state_dict()
    shared = {k: v for k, v in theirs.items() if k in ours and ours[k].shape == v.shape}
    model.load_state_dict(shared, strict=False)
    new = sorted(k for k in ours if k not in shared)
    print(f"init from {path}: {len(shared)} tensors loaded, new: {', '.join(new) or 'none'}", file=sys.stderr)
    return state


def add_run_options(p: argparse.ArgumentParser, workers: int | None) -> None:
    """The options every trainer shares: where it runs and how ``start_run`` and ``StepLog`` seed,
    checkpoint, resume and stop it; ``--workers`` (data-loading processes) where it loads with
    workers (``workers`` its default; None: it has none)."""
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    if workers is not None:
        p.add_argument("--workers", type=int, default=workers, help="data-loading processes")
    p.add_argument("--checkpoint-minutes", type=float, default=5.0)
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    p.add_argument("--minutes", type=float, default=None, help="stop (with a checkpoint) after this long")
    p.add_argument("--stop-at", type=int, default=None, help="stop (with a checkpoint) at this step")


def start_run(args) -> tuple[bool, int, Path, Path]:
    """(distributed, rank, run folder, its checkpoint path): joins the process group under
    torchrun (gloo on CPU, nccl on GPU) and makes the run folder."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed:
        dist.init_process_group("nccl" if args.device.startswith("cuda") else "gloo")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    return distributed, dist.get_rank() if distributed else 0, out_dir, out_dir / CHECKPOINT


def epoch_sampler(data, seed: int, epoch: int, skip: int, distributed: bool):
    """The epoch's samples in a seeded order, less the first ``skip`` (already trained on)."""
    if distributed:  # resumes at the epoch's start: DDP runs restart whole epochs
        sampler = DistributedSampler(data, seed=seed)
        sampler.set_epoch(epoch)
        return sampler
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed * 7919 + epoch))
    return order[skip:].tolist()


def open_log(path: Path, step: int, rank: int):
    """The JSONL metrics log, opened to append; a resumed run drops the rows logged after its checkpoint."""
    if rank == 0 and path.exists():
        rows = [line for line in path.read_text().splitlines() if json.loads(line)["step"] <= step]
        path.write_text("".join(f"{line}\n" for line in rows))
    return open(path, "a")  # noqa: SIM115 (kept open for the run)


def logged_seconds(path: Path) -> float:
    """Training seconds a run's log holds so far (its last row's ``elapsed_s``; 0 for a new run),
    so a resumed run's clock counts every sitting: the budget a run is reported with."""
    if not path.exists():
        return 0.0
    rows = path.read_text().splitlines()
    return float(json.loads(rows[-1]).get("elapsed_s", 0.0)) if rows else 0.0


def stop_requested(local: bool, distributed: bool) -> bool:
    """Every rank stops at the same step, when rank 0's clock says so (or ranks would hang)."""
    if not distributed:
        return local
    flag = torch.tensor([float(local)])
    dist.broadcast(flag, src=0)
    return bool(flag.item())


class StepLog:
    """What every trainer does after an optimiser step: on rank 0 the bar (the loss, the ``shown``
    losses, samples/s) and a JSONL row every 20 steps with every loss; on every rank, whether
    ``--minutes`` has run out (all ranks stop at the same step) and whether a checkpoint is due."""

    def __init__(self, args, out_dir: Path, step: int, rank: int, distributed: bool, desc: str | None = None):
        self.args, self.rank, self.distributed = args, rank, distributed
        self.world = dist.get_world_size() if distributed else 1
        self.log = open_log(out_dir / "metrics.jsonl", step, rank)
        self.bar = None
        if rank == 0:
            from tqdm import tqdm

            self.bar = tqdm(total=args.steps, initial=step, unit="step", smoothing=0.05, desc=desc)
        self.start = self.last_save = self.t0 = time.time()
        self.stop_at = min(args.steps, args.stop_at or args.steps)
        self.before_s = logged_seconds(out_dir / "metrics.jsonl") if rank == 0 else 0.0  # earlier sittings

    def after(self, step: int, loss: torch.Tensor, losses: dict[str, torch.Tensor], lr: float,
              shown: dict[str, str]) -> None:  # fmt: skip
        """Record step ``step``; moves ``stop_at`` to it when the clock says stop."""
        if self.rank == 0:
            rate = self.args.batch_size * self.world / max(time.time() - self.t0, 1e-6)
            self.t0 = time.time()
            self.bar.set_postfix(loss=f"{loss.item():.3f}", **shown, samples_s=f"{rate:.1f}")
            self.bar.update(1)
            if step % 20 == 0 or step in (1, self.stop_at):
                row = {"step": step, "loss": loss.item(), "lr": lr,
                       "elapsed_s": round(self.before_s + time.time() - self.start, 1)}  # fmt: skip
                self.log.write(json.dumps(row | {k: v.item() for k, v in losses.items()}) + "\n")
                self.log.flush()
        minutes = self.args.minutes
        if minutes is not None and stop_requested(time.time() - self.start > 60 * minutes, self.distributed):
            self.stop_at = step

    def save_due(self, step: int) -> bool:
        """Rank 0, every ``--checkpoint-minutes`` and at the last step; marks it saved."""
        due = time.time() - self.last_save > 60 * self.args.checkpoint_minutes or step == self.stop_at
        if self.rank == 0 and due:
            self.last_save = time.time()
            return True
        return False

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.log.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.train", description=__doc__.split("\n")[0])
    p.add_argument("--config", choices=sorted(MODELS), required=True, help="planner size, or AD-MLP")
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--out", required=True, help="run folder: checkpoint.pt and metrics.jsonl")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--ego-status", action="store_true", help="the paper's '+' variant")
    p.add_argument("--odometry", action="store_true", help="with the visual odometry (model/odometry.py)")
    p.add_argument("--read-status", metavar="READER",
                   help="with --ego-status: train on the status a motion reader reads")  # fmt: skip
    p.add_argument("--init-from", metavar="CKPT", help="a fine-tune: start from the weights shared with CKPT")
    add_run_options(p, workers=2)
    args = p.parse_args(argv)

    distributed, rank, out_dir, ckpt = start_run(args)
    if ckpt.exists() and not args.resume:
        print(f"{ckpt} exists: pass --resume to continue it, or choose another --out", file=sys.stderr)
        return 2
    if args.init_from and not Path(args.init_from).is_file():
        print(f"--init-from: no checkpoint at {args.init_from}", file=sys.stderr)
        return 2
    cfg = MODELS[args.config]
    if (args.ego_status or args.odometry) and not isinstance(cfg, PlannerConfig):
        print("--ego-status and --odometry are for the planners, not AD-MLP", file=sys.stderr)
        return 2
    if args.read_status and not args.ego_status:
        print("--read-status replaces the ego status: it needs --ego-status", file=sys.stderr)
        return 2
    try:
        data = WorldDataset(args.data, "train", with_images=family_of(cfg).with_images)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2

    torch.manual_seed(args.seed + rank)
    if args.ego_status:
        cfg = PlannerConfig.from_dict({**cfg.to_dict(), "use_ego_status": True, "name": cfg.name + "+"})
    if args.odometry:
        cfg = PlannerConfig.from_dict({**cfg.to_dict(), "odometry": True})
    step = 0
    if args.resume and ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=False)
        cfg = config_from(state)
    model, crit = build(cfg)
    split = data.reader.identity()
    if args.init_from and not (args.resume and ckpt.exists()):  # a resumed fine-tune has its own weights
        init = init_from(model, args.init_from)
        if note := split_note(args.init_from, init, split):
            print(note, file=sys.stderr)
    model = model.to(args.device)
    opt, sched = build_optimizer(model, args.lr, args.steps)
    if args.resume and ckpt.exists():
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"])
        step = state["step"]
    read = None
    if args.read_status:
        try:
            read = torch.from_numpy(split_readings(load_reader(args.read_status), args.data, "train"))
        except (FileNotFoundError, ValueError) as err:
            print(f"--read-status: {err}", file=sys.stderr)
            return 2
    ddp = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    per_epoch = len(data) // (args.batch_size * (dist.get_world_size() if distributed else 1))
    if per_epoch == 0:
        print(f"{len(data)} samples are fewer than one batch of {args.batch_size}", file=sys.stderr)
        return 2

    def epoch_loader(epoch: int, skip: int) -> DataLoader:
        return DataLoader(data, batch_size=args.batch_size, num_workers=args.workers, collate_fn=collate,
                          sampler=epoch_sampler(data, args.seed, epoch, skip * args.batch_size, distributed),
                          drop_last=True)  # fmt: skip

    record = vars(args) | {"train_split": split}
    gen = torch.Generator()  # previous-BEV drops, reseeded per step so a resumed run draws the same
    book = StepLog(args, out_dir, step, rank, distributed)
    model.train()
    while step < book.stop_at:
        epoch = step // per_epoch
        for batch in epoch_loader(epoch, 0 if distributed else step % per_epoch):
            if read is not None:  # withheld with the previous frame it was read against (planner_forward)
                batch["read_status"] = read[batch["index"]]
            batch = {k: v.to(args.device) for k, v in batch.items()}
            gen.manual_seed((args.seed * 1009 + rank) * 1_000_003 + step)
            losses = train_step(ddp, crit, batch, cfg, gen)
            loss = crit.total(losses)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            sched.step()
            step += 1
            book.after(step, loss, losses, sched.get_last_lr()[0], {"l1": f"{losses['plan_l1'].item():.2f}"})
            if book.save_due(step):
                save_checkpoint(ckpt, cfg, model, opt, sched, step, record)
            if step >= book.stop_at or step % per_epoch == 0:
                break
    book.close()
    if distributed:
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
