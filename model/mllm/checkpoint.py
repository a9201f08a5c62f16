"""MLLM checkpoints: the MLLM's config, the scene encoder's config, the tokenizer and the weights,
so ``load_mllm`` rebuilds the whole MLLM alone. With a pretrained LM only what trains here (and
the encoder) is stored; the base LM is read again from ``cfg.lm.pretrained``."""

from __future__ import annotations

from pathlib import Path

import torch
from tokenizers import Tokenizer
from transformers import PreTrainedTokenizerFast

from model.checkpoint import atomic_save
from model.config import PlannerConfig
from model.mllm.config import MLLMConfig
from model.mllm.model import MLLM
from model.mllm.tokenizer import BOS, EOS, PAD, load_tokenizer


def build_mllm(cfg: MLLMConfig, planner_cfg: PlannerConfig, tokenizer) -> MLLM:
    return MLLM(cfg, planner_cfg, tokenizer.pad_token_id, tokenizer.bos_token_id or 0, tokenizer.eos_token_id)


def stored_weights(model: MLLM) -> dict[str, torch.Tensor]:
    """All weights, less a pretrained LM's frozen base (it is not ours to copy, and 500 MB)."""
    state = model.state_dict()
    if not model.cfg.lm.pretrained:
        return state
    return {k: v for k, v in state.items() if not k.startswith("lm.") or "lora_" in k}


def tokenizer_state(tokenizer, cfg: MLLMConfig) -> str | None:
    return None if cfg.lm.pretrained else tokenizer.backend_tokenizer.to_str()


def tokenizer_from(state: dict, cfg: MLLMConfig):
    if cfg.lm.pretrained:
        return load_tokenizer(cfg.lm.pretrained)
    tok = Tokenizer.from_str(state["tokenizer"])
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token=PAD, bos_token=BOS, eos_token=EOS)


def save_mllm(path: Path, model: MLLM, tokenizer, step: int = 0, extra: dict | None = None) -> None:
    """Write atomically; ``extra`` carries training state (optimiser, scheduler, RNG) and provenance."""
    state = {
        "arch": "mllm",
        "config": model.cfg.to_dict(),
        "planner_config": model.planner_cfg.to_dict(),
        "tokenizer": tokenizer_state(tokenizer, model.cfg),
        "model": stored_weights(model),
        "step": step,
    } | (extra or {})
    atomic_save(state, path)


def load_mllm(path: str | Path, map_location: str = "cpu") -> tuple[MLLM, object, dict]:
    """(model in eval mode, tokenizer, the raw checkpoint dict)."""
    state = torch.load(path, map_location=map_location, weights_only=False)
    cfg = MLLMConfig.from_dict(state["config"])
    tokenizer = tokenizer_from(state, cfg)
    model = build_mllm(cfg, PlannerConfig.from_dict(state["planner_config"]), tokenizer)
    missing, unexpected = model.load_state_dict(state["model"], strict=False)
    if unexpected or any(not cfg.lm.pretrained or not k.startswith("lm.") or "lora_" in k for k in missing):
        raise ValueError(
            f"{path}: checkpoint does not fit its MLLM (missing {missing[:3]}, unexpected {unexpected[:3]})"
        )
    return model.eval(), tokenizer, state
