"""Checkpoints: what a model is (its typed config), its weights and, for training, the optimiser
state. A checkpoint rebuilds its model alone, so evaluation, export and serving need no flags."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import torch
from torch import nn

from model.admlp import ADMLPConfig
from model.config import PlannerConfig
from model.families import family, family_of

Config = PlannerConfig | ADMLPConfig


def build(cfg: Config) -> tuple[nn.Module, nn.Module]:
    """The network and its criterion for a config."""
    f = family_of(cfg)
    return f.network(cfg), f.criterion(cfg)


def config_from(state: dict) -> Config:
    return family(state.get("arch", "planner")).config.from_dict(state["config"])


def save_checkpoint(path: Path, cfg: Config, model, opt=None, sched=None, step: int = 0, args=None) -> None:
    """Write atomically; without ``opt`` it is a slim, inference-only checkpoint."""
    state = {
        "arch": family_of(cfg).arch,
        "config": cfg.to_dict(), "model": model.state_dict(), "step": step, "args": args or {},
    }  # fmt: skip
    if opt is not None:
        state |= {"optimizer": opt.state_dict(), "scheduler": sched.state_dict()}
        state["rng"] = torch.get_rng_state()
    atomic_save(state, path)


def learnt_split(state: dict) -> dict | None:
    """The training split a checkpoint records (``args.train_split``; a DiMA planner's under
    ``args.stage2``), or None where it predates the record."""
    args = state.get("args") or {}
    return args.get("train_split") or (args.get("stage2") or {}).get("train_split")


def split_note(init: str | Path, state: dict, split: dict) -> str | None:
    """A fine-tune on other frames than its init learnt (a subset of them, another world) mixes
    two changes in its figures: the line that says so, or None where the two agree or the init
    (``state``, loaded from ``init``) does not record its split."""
    learnt = learnt_split(state)
    if learnt is None or learnt == split:
        return None
    return f"note: {init} learnt {_frames(learnt)}; this run trains on {_frames(split)}"


def _frames(split: dict) -> str:
    h, w = split["image_size"]
    return f"{split['samples']} {split['split']} frames of world seed {split['seed']} at {h}x{w}"


def atomic_save(state: dict, path: str | Path) -> None:
    """``torch.save`` to a temporary file, then rename: a crash mid-write never leaves a broken
    checkpoint (every family's checkpoints are written this way)."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_model(path: str | Path, map_location: str = "cpu") -> tuple[nn.Module, dict]:
    """Rebuild a planner (or AD-MLP) from a checkpoint alone, in eval mode."""
    state = torch.load(path, map_location=map_location, weights_only=False)
    return model_from_state(state), state


def model_from_state(state: dict) -> nn.Module:
    """The planner (or AD-MLP) a loaded checkpoint dict describes, in eval mode."""
    model, _ = build(config_from(state))
    model.load_state_dict(state["model"])
    return model.eval()


def slim(src: str | Path, dst: str | Path, name: str | None = None) -> dict:
    """Copy a training checkpoint without its optimiser state (a third of the size): what ships;
    ``name`` renames the model (the name its manifest and version carry)."""
    state = torch.load(src, map_location="cpu", weights_only=False)
    cfg = config_from(state)
    model, _ = build(cfg)
    model.load_state_dict(state["model"])
    cfg = replace(cfg, name=name) if name else cfg
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(Path(dst), cfg, model, step=state["step"], args=state.get("args"))
    return state | {"config": cfg.to_dict()}


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m model.checkpoint", description="Write a slim copy to ship.")
    p.add_argument("src", help="a training checkpoint.pt")
    p.add_argument("dst", help="where the slim copy goes")
    p.add_argument("--name", help="ship it under this model name (default: the run's)")
    args = p.parse_args(argv)
    if not Path(args.src).is_file():
        print(f"no checkpoint at {args.src}", file=sys.stderr)
        return 2
    state = slim(args.src, args.dst, args.name)
    size = Path(args.dst).stat().st_size / 2**20
    print(f"{args.dst}: {state['config']['name']} at step {state['step']}, {size:.1f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
