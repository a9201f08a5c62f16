"""Generation speed of the MLLM with its KV cache, batch 1: ``python -m model.mllm.bench
--checkpoint CKPT [--smollm2]``. Prints time to first token (prefill of the scene and prompt,
and the first token) and tokens/s for a 64-token answer, with one and with two torch threads;
``--smollm2`` times the same MLLM around SmolLM2-135M (``make smollm2``) beside it.
Figures only: on a shared machine, compare within one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import replace
from pathlib import Path

import torch

from model.mllm.checkpoint import build_mllm, load_mllm
from model.mllm.config import LMConfig
from model.mllm.generate import Sampling, generate
from model.mllm.lm import SMOLLM2
from model.mllm.tokenizer import load_tokenizer

QUESTION = "What are objects to the front left of the ego car?"


def scene(mllm, seed: int = 0) -> dict[str, torch.Tensor]:
    c = mllm.cfg
    g = torch.Generator().manual_seed(seed)
    sizes = {"bev": c.bev_tokens, "agent": c.agent_tokens, "map": c.map_tokens, "ego": 1}
    return {k: torch.randn(1, n, c.token_dim, generator=g) for k, n in sizes.items()}


def time_it(mllm, tokenizer, tokens: int, runs: int) -> dict[str, float]:
    beam = scene(mllm)
    s = Sampling(max_new_tokens=tokens, ignore_eos=True)
    generate(mllm, beam, QUESTION, tokenizer, s)  # warm-up
    out = [generate(mllm, beam, QUESTION, tokenizer, s) for _ in range(runs)]
    ttft = statistics.median(o["ttft_s"] for o in out)
    rate = statistics.median((o["completion_tokens"] - 1) / (o["total_s"] - o["ttft_s"]) for o in out)
    return {
        "ttft_ms": 1e3 * ttft,
        "tokens_s": rate,
        "total_ms": 1e3 * statistics.median(o["total_s"] for o in out),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.mllm.bench", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="an MLLM checkpoint")
    p.add_argument("--tokens", type=int, default=64)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--smollm2", action="store_true", help="also time the MLLM around SmolLM2-135M")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    mllm, tokenizer, _ = load_mllm(args.checkpoint)
    models = [(f"{mllm.cfg.name} (LM {mllm.cfg.lm.hidden}x{mllm.cfg.lm.layers})", mllm, tokenizer)]
    if args.smollm2:
        try:
            tok = load_tokenizer(SMOLLM2)
            cfg = replace(mllm.cfg, lm=LMConfig(pretrained=SMOLLM2, vocab_size=len(tok)))
            models.append(("SmolLM2-135M + LoRA", build_mllm(cfg, mllm.planner_cfg, tok).eval(), tok))
        except FileNotFoundError as err:
            print(err, file=sys.stderr)
            return 2
    print(f"batch 1, {args.tokens}-token answers, median of {args.runs}\n")
    print("| model | threads | time to first token (ms) | tokens/s after it | whole answer (ms) |")
    print("|---|---:|---:|---:|---:|")
    for name, model, tok in models:
        for n in args.threads:
            torch.set_num_threads(n)
            r = time_it(model, tok, args.tokens, args.runs)
            print(f"| {name} | {n} | {r['ttft_ms']:.1f} | {r['tokens_s']:.0f} | {r['total_ms']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
