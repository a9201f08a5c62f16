"""Stage 2 of DiMA: the vision planner, its scene encoder and the MLLM trained together with every
loss: ``python -m model.train_dima --init-from artifacts/tiny/checkpoint.pt --init-mllm
artifacts/mllm_tiny/checkpoint.pt --data DIR --out DIR``.

``--control`` trains the same planner from the same init on the same batches, steps and schedule
with no MLLM at all ("tiny, stage 1 continued"): a gain counts only against it. ``--no-distill``,
``--no-recon``, ``--no-future``, ``--no-edit``, ``--no-dual`` drop one task each (the ablation's
rows). Stage 1's habits: a bar with the losses and samples/s, a JSONL log, atomic checkpoints with
optimiser, scheduler, step and RNG (``--resume`` continues exactly), ``--device cuda``, DDP through
``torchrun``. Future BEV targets are the stage-1 encoder's BEV tokens of t+1 and t+2, read from
its BEAM cache (``model.mllm.cache``, written on first use), not two more encoder passes a sample.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from model.checkpoint import config_from, split_note
from model.config import PlannerConfig
from model.criterion import Criterion
from model.dima.checkpoint import build_dima, load_dima, save_dima
from model.dima.config import DiMAConfig, DiMALossWeights, DiMATasks
from model.dima.criterion import DiMACriterion
from model.dima.data import DiMADataset, make_collate
from model.dima.step import dima_step
from model.heatmap_queries import unseeded
from model.mllm.cache import BeamCache, ensure_cache
from model.mllm.checkpoint import load_mllm
from model.planner import STUDY_PARTS, resize_bev_grid, upgrade_state_dict
from model.train import StepLog, add_run_options, build_optimizer, epoch_sampler, start_run
from model.train_mllm import to_device
from model.world.reader import WorldReader

TASKS = ("distill", "recon", "future", "edit", "dual")


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m model.train_dima", description=__doc__.split("\n")[0])
    p.add_argument("--init-from", required=True, metavar="CKPT", help="the stage-1 planner to start from")
    p.add_argument("--init-mllm", required=True, metavar="CKPT", help="the MLLM to start from")
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--out", required=True, help="run folder: checkpoint.pt, metrics.jsonl")
    p.add_argument("--name", default=None, help="what the shipped planner is called (default dima_<size>)")
    p.add_argument("--control", action="store_true", help="no MLLM: stage 1 continued, the control")
    for task in TASKS:
        p.add_argument(f"--no-{task}", action="store_true", help=f"leave out the {task} task")
    p.add_argument(
        "--bev-size",
        type=int,
        nargs=2,
        metavar=("NX", "NY"),
        default=None,
        help="the encoder study: retrain the planner on another BEV grid (with --control)",
    )
    p.add_argument(
        "--image-size",
        type=int,
        nargs=2,
        metavar=("H", "W"),
        default=None,
        help="the encoder study: retrain the planner on cameras of another size (with --control; the "
        "data must be rendered at it)",
    )
    p.add_argument(
        "--heatmap-queries",
        action="store_true",
        help="the encoder study: seed the agent queries at the dense heatmap's peaks (TransFusion) "
        "instead of learned ones; the rest of the init is kept",
    )
    p.add_argument(
        "--lift-subdiv",
        type=int,
        default=None,
        metavar="S",
        help="the encoder study: each BEV cell lifts S x S pillars, folded into its token",
    )
    p.add_argument(
        "--lift-mix-heights",
        action="store_true",
        help="the encoder study: a learned mix of each pillar's heights (starts as their mean)",
    )
    p.add_argument(
        "--agent-reads-bev",
        action="store_true",
        help="the encoder study: each agent token adds the BEV at its predicted centre (starts as a no-op)",
    )
    p.add_argument(
        "--agent-refine",
        type=int,
        default=None,
        metavar="N",
        help="the encoder study: N agent decoder layers that look near their last estimate, each "
        "supervised (start as copies of the trained layer behind a zero gate)",
    )
    p.add_argument(
        "--refine-open",
        action="store_true",
        help="with --agent-refine: the refinement layers start open (gate 1), not as a no-op",
    )
    p.add_argument(
        "--agent-image-lookup",
        action="store_true",
        help="with --agent-refine: each refinement layer adds the camera features at its query's "
        "centre (DETR3D; starts as a no-op)",
    )
    p.add_argument(
        "--agent-cls-weight",
        type=float,
        default=None,
        metavar="W",
        help="the encoder study: the agent classification loss's weight (stage 1: 1.0; VAD's 2.0 over "
        "the matched positives is about 3 on this criterion's per-query normalization)",
    )
    p.add_argument(
        "--privileged-teacher",
        action="store_true",
        help="a study: the LLM reads the true ego status at PLAN in training (needs --no-dual, whose "
        "pooled features would carry it to the vision head); the vision planner still plans alone",
    )
    p.add_argument(
        "--privileged-agents",
        action="store_true",
        help="a study: the LLM reads the true agents (box, velocity, class) at PLAN in training "
        "(needs --no-dual, as --privileged-teacher); the vision planner still plans alone",
    )
    p.add_argument(
        "--distill-weight",
        type=float,
        default=DiMALossWeights.distill,
        metavar="W",
        help="the distillation term's weight (a study of how hard the student is pulled to the teacher)",
    )
    p.add_argument("--mask-ratio", type=float, default=DiMAConfig.mask_ratio)
    p.add_argument("--max-text", type=int, default=96, help="prompt + answer tokens kept per sequence")
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-4)
    add_run_options(p, workers=1)
    return p.parse_args(argv)


def stage2_config(args, size: str) -> DiMAConfig:
    if args.control:
        tasks = DiMATasks.control()
    else:
        tasks = DiMATasks(**{t: not getattr(args, f"no_{t}") for t in TASKS})
    name = args.name or (f"{size}_control" if args.control else f"dima_{size}")
    cfg = DiMAConfig(
        name=name,
        mask_ratio=args.mask_ratio,
        tasks=tasks,
        privileged_teacher=args.privileged_teacher,
        privileged_agents=args.privileged_agents,
        weights=DiMALossWeights(distill=args.distill_weight),
    )
    if cfg.privileged and (not tasks.mllm or tasks.dual):
        raise SystemExit(
            "--privileged-teacher and --privileged-agents need the MLLM and --no-dual: dual's pooled "
            "features would hand the true labels to the vision head, which has none at inference"
        )
    return cfg


def setup(args, ckpt: Path):
    """(model, tokenizer, checkpoint state or None): the run's own model when resuming, else the
    MLLM of ``--init-mllm`` over the planner of ``--init-from`` (saying so when that planner learnt
    other frames than ``--data`` holds)."""
    if args.resume and ckpt.exists():
        return load_dima(ckpt)
    mllm, tokenizer, _ = load_mllm(args.init_mllm)
    planner_state = torch.load(args.init_from, map_location="cpu", weights_only=False)
    if note := split_note(args.init_from, planner_state, WorldReader(args.data, "train").identity()):
        print(note, file=sys.stderr)
    planner_cfg = config_from(planner_state)
    if planner_cfg.to_dict() | {"name": ""} != mllm.planner_cfg.to_dict() | {"name": ""}:
        raise ValueError(f"{args.init_mllm} reads another encoder than {args.init_from}")
    weights = upgrade_state_dict(planner_state["model"])
    if args.bev_size:  # the MLLM's Q-formers and the future-BEV cache know one grid: the control's alone
        if not args.control:
            raise ValueError("--bev-size trains the control only: the MLLM reads the grid it was trained on")
        planner_cfg = replace(planner_cfg, bev_size=tuple(args.bev_size))
        weights = resize_bev_grid(weights, planner_cfg.bev_size)
    planner_cfg = with_image_size(args, planner_cfg)
    studied = ("heatmap_queries", "lift_mix_heights", "agent_reads_bev", "agent_image_lookup")
    study = {k: True for k in studied if getattr(args, k)}
    planner_cfg = replace(planner_cfg, **study, lift_subdiv=args.lift_subdiv or planner_cfg.lift_subdiv)
    if args.agent_refine:
        planner_cfg = replace(planner_cfg, agent_refine=args.agent_refine)
    if args.agent_cls_weight is not None:
        planner_cfg = replace(
            planner_cfg, weights=replace(planner_cfg.weights, agent_cls=args.agent_cls_weight)
        )
    if planner_cfg.heatmap_queries:
        weights = unseeded(weights)
    model = build_dima(stage2_config(args, planner_cfg.name), mllm.cfg, planner_cfg, tokenizer)
    ours = {k: v for k, v in mllm.state_dict().items() if not k.startswith("planner.")}
    loaded = model.mllm.load_state_dict(ours, strict=False)  # the planner's weights come next
    if loaded.unexpected_keys or any(not k.startswith("planner.") for k in loaded.missing_keys):
        raise ValueError(f"{args.init_mllm} does not fit the MLLM: {loaded}")
    loaded = model.planner.load_state_dict(weights, strict=False)  # a study's own parts start fresh
    if loaded.unexpected_keys or not all(k.startswith(STUDY_PARTS) for k in loaded.missing_keys):
        raise ValueError(f"{args.init_from} does not fit the planner: {loaded}")
    encoder = model.planner.encoder
    if encoder.refine is not None:  # the refinement layers start as the trained decoder layer
        encoder.refine.copy_from(encoder.agents.layers[-1])
        if args.refine_open:
            encoder.refine.gates.data.fill_(1.0)
    return model, tokenizer, None


def with_image_size(args, cfg: PlannerConfig) -> PlannerConfig:
    """The planner's config at the cameras of ``--data``. No weight depends on the image size (the
    backbone is convolutional, the lifting reads ``ego2img``), but the exported graph's input and
    the service's resize do, so the config must say what the network was trained on."""
    size = WorldReader(args.data, "train").image_size
    wanted = tuple(args.image_size) if args.image_size else cfg.image_size
    if wanted != size:
        raise ValueError(f"{args.data} is rendered at {size[0]}x{size[1]}, the planner would see "
                         f"{wanted[0]}x{wanted[1]}: render the data at that size, or pass --image-size "
                         "to retrain the control on the data's")  # fmt: skip
    if args.image_size and not args.control:
        raise ValueError("--image-size trains the control only: the MLLM was trained on the planner's tokens")
    return replace(cfg, image_size=size)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    distributed, rank, out_dir, ckpt = start_run(args)
    if ckpt.exists() and not args.resume:
        print(f"{ckpt} exists: pass --resume to continue it, or choose another --out", file=sys.stderr)
        return 2
    for path, flag in ((args.init_from, "--init-from"), (args.init_mllm, "--init-mllm")):
        if not Path(path).is_file():
            print(f"{flag}: no checkpoint at {path}", file=sys.stderr)
            return 2
    torch.manual_seed(args.seed + rank)
    try:
        model, tokenizer, state = setup(args, ckpt)
        tasks = model.cfg.tasks
        cache = BeamCache(ensure_cache(args.init_from, args.data, "train")) if tasks.future else None
        data = DiMADataset(
            args.data, "train", tokenizer, args.max_text, cache, args.seed, tasks.mllm, tasks.edit
        )
    except (FileNotFoundError, ValueError) as err:
        print(err, file=sys.stderr)
        return 2
    split = data.reader.identity()
    crit = DiMACriterion(model.cfg, Criterion(model.planner.cfg), model.mllm.cfg)
    model = model.to(args.device)
    opt, sched = build_optimizer(model, args.lr, args.steps)
    step = 0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"])
        step = state["step"]
    world = dist.get_world_size() if distributed else 1
    per_epoch = len(data) // (args.batch_size * world)
    if per_epoch == 0:
        print(f"{len(data)} samples are fewer than one batch of {args.batch_size}", file=sys.stderr)
        return 2
    collate = make_collate(tokenizer.pad_token_id)
    ddp = model
    if distributed:  # find_unused_parameters: the control, and a run without a task, leave heads idle
        ddp = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True)
    core = ddp.module if distributed else ddp
    provenance = {"init_from": str(args.init_from), "init_mllm": str(args.init_mllm),
                  "args": vars(args) | {"train_split": split}}  # fmt: skip

    gen = torch.Generator()  # drops and masks: reseeded per step, so a resumed run draws the same
    book = StepLog(args, out_dir, step, rank, distributed, desc=model.cfg.name)
    model.train()
    while step < book.stop_at:
        epoch = step // per_epoch
        data.epoch = epoch
        skip = 0 if distributed else (step % per_epoch) * args.batch_size
        loader = DataLoader(data, batch_size=args.batch_size, num_workers=args.workers, collate_fn=collate,
                            sampler=epoch_sampler(data, args.seed, epoch, skip, distributed),
                            drop_last=True)  # fmt: skip
        for batch in loader:
            batch = to_device(batch, args.device)
            gen.manual_seed((args.seed * 1009 + rank) * 1_000_003 + step)
            losses = dima_step(core, crit, batch, gen)
            loss = crit.total(losses)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            sched.step()
            step += 1
            shown = {k: f"{losses[k].item():.3f}" for k in ("plan_l1", "lm_ce", "distill") if k in losses}
            book.after(step, loss, losses, sched.get_last_lr()[0], shown)
            if book.save_due(step):
                extra = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                         "rng": torch.get_rng_state()} | provenance  # fmt: skip
                save_dima(ckpt, model, tokenizer, step, extra)
            if step >= book.stop_at or step % per_epoch == 0:
                break
    book.close()
    if distributed:
        dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
