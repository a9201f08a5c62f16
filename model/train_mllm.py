"""Train the MLLM branch over a frozen stage-1 scene encoder:
``python -m model.train_mllm --init-from artifacts/tiny/checkpoint.pt --data DIR --out DIR``.

The same habits as ``model.train``: a bar with loss and samples/s, a JSONL log, atomic
checkpoints every few minutes with optimiser, scheduler, step and RNG (``--resume`` continues
exactly), ``--device cuda``, DDP through ``torchrun``. The encoder is frozen in this stage, so its
BEAM tokens are computed once (``model.mllm.cache``) and a step costs the Q-formers and the LM.
The tokenizer is trained on the training split's QA (never val) unless ``--lm`` brings its own.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader

from model.config import PlannerConfig
from model.mllm.cache import BeamCache, ensure_cache
from model.mllm.checkpoint import build_mllm, load_mllm, save_mllm
from model.mllm.config import LMConfig, MLLMConfig
from model.mllm.criterion import MLLMCriterion
from model.mllm.data import QADataset, make_collate, qa_pairs
from model.mllm.lm import resolve
from model.mllm.tokenizer import load_tokenizer, train_tokenizer
from model.train import CHECKPOINT, StepLog, add_run_options, build_optimizer, epoch_sampler, start_run
from model.world.reader import WorldReader


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m model.train_mllm", description=__doc__.split("\n")[0])
    p.add_argument("--init-from", required=True, metavar="CKPT", help="the stage-1 planner (scene encoder)")
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--out", required=True, help="run folder: checkpoint.pt, metrics.jsonl, tokenizer/")
    p.add_argument(
        "--lm", metavar="PATH", help="a local pretrained causal LM (folder or .gguf), trained with LoRA"
    )
    p.add_argument(
        "--init-mllm", metavar="CKPT", help="warm start from this MLLM (adding a fresh tag pointer)"
    )
    p.add_argument(
        "--init-lm", metavar="CKPT",
        help="another encoder's MLLM: its tokenizer, LM and LLM planning head warm-start this one; the "
             "Q-formers and tag pointer, which read the encoder's tokens, start fresh",
    )  # fmt: skip
    p.add_argument("--no-tag-pointer", action="store_true", help="the LM reads object tags as text alone")
    p.add_argument("--tag-grounding", action="store_true",
                   help="also train the tag pointer to name the tagged object's class, place and motion "
                        "(model/mllm/grounding.py; a fresh head, training only)")  # fmt: skip
    p.add_argument("--question-queries", type=int, default=0, metavar="K",
                   help="K more tag-pointer queries steered by the question "
                        "(model/mllm/pointer.py)")  # fmt: skip
    p.add_argument("--lm-hidden", type=int, default=LMConfig.hidden)
    p.add_argument("--lm-layers", type=int, default=LMConfig.layers)
    p.add_argument("--lm-heads", type=int, default=LMConfig.heads)
    p.add_argument("--lm-ffn", type=int, default=LMConfig.ffn)
    p.add_argument("--vocab-size", type=int, default=1024)
    p.add_argument("--max-text", type=int, default=96, help="prompt + answer tokens kept per sequence")
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--lr", type=float, default=5e-4)
    add_run_options(p, workers=0)
    return p.parse_args(argv)


def setup(args, out_dir: Path, reader: WorldReader):
    """(model, tokenizer, checkpoint state or None): the run's own MLLM when resuming, a warm
    start from ``--init-mllm``, else a fresh one over the planner's encoder."""
    ckpt = out_dir / CHECKPOINT
    if args.resume and ckpt.exists():
        model, tokenizer, state = load_mllm(ckpt)
        return model, tokenizer, state
    if args.init_mllm:
        return *warm_start(args.init_mllm, reading(args)), None
    from model.checkpoint import config_from

    planner_state = torch.load(args.init_from, map_location="cpu", weights_only=False)
    planner_cfg = config_from(planner_state)
    if args.init_lm:
        encoder = (planner_cfg, planner_state["model"])
        return *warm_start(args.init_lm, reading(args), encoder), None
    if args.lm:
        tokenizer = load_tokenizer(args.lm)
    else:
        tokenizer = train_tokenizer((t for _, qa in qa_pairs(reader) for t in (qa["question"], qa["answer"])),
                                    args.vocab_size)  # fmt: skip
        tokenizer.save_pretrained(out_dir / "tokenizer")
    lm = LMConfig(hidden=args.lm_hidden, layers=args.lm_layers, heads=args.lm_heads, ffn=args.lm_ffn,
                  vocab_size=len(tokenizer), pretrained=str(args.lm) if args.lm else None)  # fmt: skip
    cfg = replace(over_encoder(MLLMConfig(lm=lm), planner_cfg), **reading(args))
    model = build_mllm(cfg, planner_cfg, tokenizer)
    model.planner.load_state_dict(planner_state["model"])
    return model, tokenizer, None


def over_encoder(cfg: MLLMConfig, planner_cfg: PlannerConfig) -> MLLMConfig:
    """``cfg`` sized to read ``planner_cfg``'s BEAM tokens: their width and how many of each kind."""
    return replace(
        cfg,
        name=f"mllm_{planner_cfg.name}",
        token_dim=planner_cfg.dim,
        bev_tokens=planner_cfg.bev_size[0] * planner_cfg.bev_size[1],
        agent_tokens=planner_cfg.agent_queries,
        map_tokens=planner_cfg.map_queries,
    )


# what reads the LM's width only, so it carries over to an encoder of another width
LANGUAGE_SIDE = ("lm.", "plan_token", "plan_head.", "adapter.kind.")


def reading(args) -> dict:
    """The ``MLLMConfig`` fields the command line sets on how the MLLM reads a question's scene."""
    return {"tag_pointer": not args.no_tag_pointer, "tag_grounding": args.tag_grounding,
            "question_queries": args.question_queries}  # fmt: skip


def warm_start(path: str, parts: dict, encoder: tuple[PlannerConfig, dict] | None = None):
    """(model, tokenizer): the MLLM at ``path``, its weights, tokenizer and scene encoder, with
    ``parts`` (fields of ``reading``) replacing its config's, the tag pointer and
    tag grounding head they add freshly initialised. With ``encoder``
    (another encoder's config and weights) only its language side (``LANGUAGE_SIDE``) is kept, and
    the Q-formers that read the encoder's tokens start fresh too."""
    _, tokenizer, state = load_mllm(path)
    cfg = replace(MLLMConfig.from_dict(state["config"]), **parts)
    planner_cfg = PlannerConfig.from_dict(state["planner_config"])
    weights, fresh = state["model"], ("pointer.", "grounding.")  # what may be missing: it starts fresh
    if encoder is not None:
        planner_cfg, planner_weights = encoder
        cfg = over_encoder(cfg, planner_cfg)
        weights = {k: v for k, v in weights.items() if k.startswith(LANGUAGE_SIDE)}
        weights |= {f"planner.{k}": v for k, v in planner_weights.items()}
        fresh = ("pointer.", "grounding.", "adapter.qformers.")
    model = build_mllm(cfg, planner_cfg, tokenizer)
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if unexpected or any(not k.startswith(fresh) for k in missing):
        raise ValueError(f"{path}: weights do not fit (missing {missing[:3]}, unexpected {unexpected[:3]})")
    return model, tokenizer


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    distributed, rank, out_dir, ckpt = start_run(args)
    if ckpt.exists() and not args.resume:
        print(f"{ckpt} exists: pass --resume to continue it, or choose another --out", file=sys.stderr)
        return 2
    try:
        lm_path = resolve(args.lm) if args.lm else None
    except FileNotFoundError as err:
        print(f"--lm: {err}", file=sys.stderr)
        return 2
    for path, what in ((args.init_from, "--init-from: no checkpoint"), (lm_path, "--lm: no language model"),
                       (args.init_mllm, "--init-mllm: no checkpoint"),
                       (args.init_lm, "--init-lm: no checkpoint")):  # fmt: skip
        if path and not Path(path).exists():
            print(f"{what} at {path}", file=sys.stderr)
            return 2
    try:
        reader = WorldReader(args.data, "train")
        cache = BeamCache(ensure_cache(args.init_from, args.data, "train"))
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    torch.manual_seed(args.seed + rank)
    model, tokenizer, state = setup(args, out_dir, reader)
    data = QADataset(reader, cache, tokenizer, args.max_text)
    crit = MLLMCriterion(model.cfg)
    model = model.to(args.device)
    params = [p for p in model.parameters() if p.requires_grad]
    opt, sched = build_optimizer_for(params, args)
    step = 0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"])
        step = state["step"]
    ddp = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    world = dist.get_world_size() if distributed else 1
    per_epoch = len(data) // (args.batch_size * world)
    if per_epoch == 0:
        print(f"{len(data)} QA pairs are fewer than one batch of {args.batch_size}", file=sys.stderr)
        return 2
    collate = make_collate(tokenizer.pad_token_id)
    provenance = {"encoder": {"path": str(args.init_from), "sha256": cache.meta["sha256"],
                              "version": cache.meta["version"]},
                  "args": vars(args) | {"train_split": reader.identity()}}  # fmt: skip

    gen = torch.Generator()  # scene drops, reseeded per step so a resumed run draws the same
    book = StepLog(args, out_dir, step, rank, distributed)
    model.train()
    model.planner.eval()  # frozen: its batch norms keep their statistics
    while step < book.stop_at:
        epoch = step // per_epoch
        skip = 0 if distributed else (step % per_epoch) * args.batch_size
        sampler = epoch_sampler(data, args.seed, epoch, skip, distributed)
        loader = DataLoader(data, batch_size=args.batch_size, sampler=sampler, num_workers=args.workers,
                            collate_fn=collate, drop_last=True)  # fmt: skip
        for batch in loader:
            batch = to_device(batch, args.device)
            gen.manual_seed((args.seed * 1009 + rank) * 1_000_003 + step)
            b = batch["input_ids"].shape[0]
            keep = (torch.rand(b, generator=gen) >= model.cfg.scene_drop).float().to(args.device)
            out = ddp(batch["beam"], batch["input_ids"], batch["attention_mask"], batch["command"], keep,
                      batch["tag"], batch["answer_mask"])  # fmt: skip
            losses = crit(out, batch)
            loss = crit.total(losses)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            sched.step()
            step += 1
            shown = {"ce": f"{losses['lm_ce'].item():.3f}", "l1": f"{losses['llm_plan_l1'].item():.2f}"}
            if "tag_cls_ce" in losses:
                shown["tag"] = f"{losses['tag_cls_ce'].item():.2f}"
            book.after(step, loss, losses, sched.get_last_lr()[0], shown)
            if book.save_due(step):
                extra = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                         "rng": torch.get_rng_state()} | provenance  # fmt: skip
                save_mllm(ckpt, model, tokenizer, step, extra)
            if step >= book.stop_at or step % per_epoch == 0:
                break
    book.close()
    if distributed:
        dist.destroy_process_group()
    return 0


def build_optimizer_for(params: list, args):
    """``model.train``'s AdamW and warm-up-then-cosine schedule, over the parameters that train."""
    return build_optimizer(torch.nn.ParameterList(params), args.lr, args.steps)


def to_device(batch: dict, device: str) -> dict:
    return {k: to_device(v, device) if isinstance(v, dict) else v.to(device) for k, v in batch.items()}


if __name__ == "__main__":
    sys.exit(main())
