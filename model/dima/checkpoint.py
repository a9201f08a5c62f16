"""DiMA checkpoints: stage 2's config, the MLLM's and the planner's configs, the tokenizer and all
weights, so ``load_dima`` rebuilds the whole model alone; and the two checkpoints it ships as, a
stage-1-format planner (what ``/plan``, ``model.evaluate`` and the ONNX export read) and an MLLM
over the trained encoder (what ``model.evaluate_vqa`` and ``/ask`` read)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from model.checkpoint import atomic_save, save_checkpoint
from model.config import PlannerConfig
from model.dima.config import DiMAConfig
from model.dima.model import DiMA
from model.mllm.checkpoint import build_mllm, save_mllm, tokenizer_from, tokenizer_state
from model.mllm.config import MLLMConfig


def build_dima(cfg: DiMAConfig, mllm_cfg: MLLMConfig, planner_cfg: PlannerConfig, tokenizer) -> DiMA:
    return DiMA(cfg, build_mllm(mllm_cfg, planner_cfg, tokenizer))


def save_dima(path: Path, model: DiMA, tokenizer, step: int = 0, extra: dict | None = None) -> None:
    """Write atomically; ``extra`` carries training state (optimiser, scheduler, RNG) and provenance."""
    state = {
        "arch": "dima",
        "config": model.cfg.to_dict(),
        "mllm_config": model.mllm.cfg.to_dict(),
        "planner_config": model.planner.cfg.to_dict(),
        "tokenizer": tokenizer_state(tokenizer, model.mllm.cfg),
        "model": model.state_dict(),
        "step": step,
    } | (extra or {})
    atomic_save(state, path)


def load_dima(path: str | Path, map_location: str = "cpu") -> tuple[DiMA, object, dict]:
    """(model in eval mode, tokenizer, the raw checkpoint dict)."""
    state = torch.load(path, map_location=map_location, weights_only=False)
    mllm_cfg = MLLMConfig.from_dict(state["mllm_config"])
    tokenizer = tokenizer_from(state, mllm_cfg)
    model = build_dima(DiMAConfig.from_dict(state["config"]), mllm_cfg,
                       PlannerConfig.from_dict(state["planner_config"]), tokenizer)  # fmt: skip
    # the first privileged study (2026-12-23) named its status layer status_in
    weights = {k.replace("status_in.", "privileged.status.", 1) if k.startswith("status_in.") else k: v
               for k, v in state["model"].items()}  # fmt: skip
    model.load_state_dict(weights)
    return model.eval(), tokenizer, state


def save_parts(
    model: DiMA, tokenizer, step: int, planner_path: Path, mllm_path: Path | None, args=None
) -> None:
    """The vision planner as a stage-1 planner checkpoint named after the run (``dima_tiny``), and
    the MLLM branch over the trained encoder (``dima_tiny`` 's MLLM) unless ``mllm_path`` is None."""
    cfg = replace(model.planner.cfg, name=model.cfg.name)
    save_checkpoint(Path(planner_path), cfg, model.planner, step=step, args=args)
    if mllm_path is not None:
        named = {"config": replace(model.mllm.cfg, name=f"{model.cfg.name}_mllm").to_dict(),
                 "planner_config": cfg.to_dict()}  # fmt: skip
        save_mllm(Path(mllm_path), model.mllm, tokenizer, step, named)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    what = "Split a DiMA checkpoint into the planner and the MLLM it ships as."
    p = argparse.ArgumentParser(prog="python -m model.dima.checkpoint", description=what)
    p.add_argument("src", help="a stage-2 checkpoint.pt (model.train_dima)")
    p.add_argument("--planner", required=True, help="where the planner checkpoint goes")
    p.add_argument("--mllm", help="where the MLLM checkpoint goes (none: the planner alone)")
    args = p.parse_args(argv)
    if not Path(args.src).is_file():
        print(f"no checkpoint at {args.src}", file=sys.stderr)
        return 2
    model, tokenizer, state = load_dima(args.src)
    Path(args.planner).parent.mkdir(parents=True, exist_ok=True)
    save_parts(model, tokenizer, state["step"], Path(args.planner), args.mllm and Path(args.mllm),
               {"stage2": state.get("args", {}), "init_from": state.get("init_from")})  # fmt: skip
    print(
        f"{args.planner}: {model.cfg.name} at step {state['step']}" + (f"; {args.mllm}" if args.mllm else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
