"""Ask the MLLM about a scene: ``python -m model.ask --checkpoint CKPT --data DIR --index N
[--question "..."]``. Without ``--question`` it asks the sample's own questions and prints each
reference answer beside the MLLM's. The frame is encoded as a stream would encode it (fused with
its previous keyframe), by the scene encoder inside the MLLM's checkpoint.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from model.mllm.checkpoint import load_mllm
from model.mllm.generate import Sampling, generate
from model.world.reader import WorldReader


def frame_tensors(reader: WorldReader, i: int) -> dict[str, torch.Tensor]:
    s = reader[i]
    return {
        "images": torch.from_numpy(np.ascontiguousarray(s["images"].transpose(0, 3, 1, 2)))[None],
        "ego2img": torch.from_numpy(np.asarray(s["ego2img"], np.float32))[None],
        "command": torch.tensor([int(s["command"])]),
    }


def encode_frame(mllm, reader: WorldReader, i: int) -> dict[str, torch.Tensor]:
    """BEAM tokens of frame i, fused with its previous keyframe when it has one."""
    now = frame_tensors(reader, i)
    j = int(reader.prev_index[i])
    prev, has_prev = None, None
    if j >= 0:
        with torch.no_grad():
            prev = mllm.planner.lift_bev(frame_tensors(reader, j)["images"], now["ego2img"])
        has_prev = torch.ones(1)
    return mllm.beam(now["images"], now["ego2img"], now["command"], prev, has_prev)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.ask", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--index", type=int, required=True)
    p.add_argument("--question")
    p.add_argument("--max-new-tokens", type=int, default=64)
    p.add_argument("--temperature", type=float, default=0.0, help="0: greedy")
    p.add_argument("--top-p", type=float, default=1.0)
    p.add_argument("--top-k", type=int, default=0)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--blind", action="store_true", help="zero the scene tokens (the language prior alone)")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    if args.temperature < 0 or not 0 < args.top_p <= 1 or args.top_k < 0 or args.max_new_tokens < 1:
        print(
            "need --temperature >= 0, 0 < --top-p <= 1, --top-k >= 0, --max-new-tokens >= 1", file=sys.stderr
        )
        return 2
    try:
        reader = WorldReader(args.data, args.split)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    if not 0 <= args.index < len(reader):
        print(f"--index must be in 0..{len(reader) - 1}", file=sys.stderr)
        return 2
    mllm, tokenizer, _ = load_mllm(args.checkpoint)
    beam = encode_frame(mllm, reader, args.index)
    keep = torch.zeros(1) if args.blind else None
    s = Sampling(args.max_new_tokens, args.temperature, args.top_p, args.top_k, args.seed)
    meta = reader.meta[args.index]
    qas = [{"question": args.question, "answer": None}] if args.question else meta["qa"]
    print(f"{args.split} #{args.index}: {meta['scenario']}, tags {meta['tags']}")
    for qa in qas:
        out = generate(mllm, beam, qa["question"], tokenizer, s, keep=keep)
        print(f"\nQ: {qa['question']}\nA: {out['text']}")
        if qa["answer"] is not None:
            print(f"reference: {qa['answer']}")
        rate = out["completion_tokens"] / max(out["total_s"] - out["ttft_s"], 1e-9)
        first = 1e3 * out["ttft_s"]
        print(f"({out['completion_tokens']} tokens, {out['finish_reason']}, first token {first:.0f} ms, "
              f"{rate:.0f} tokens/s after it)")  # fmt: skip
    lab = reader.labels(args.index)
    with torch.no_grad():
        plan = mllm.plan_only(beam, torch.tensor([int(lab["command"])]), keep)["trajectory"][0].numpy()
    fmt = ", ".join(f"({x:.1f}, {y:.1f})" for x, y in plan)
    print(f"\nLLM planning head (command {int(lab['command'])}): {fmt}")
    print("expert:                   " + ", ".join(f"({x:.1f}, {y:.1f})" for x, y in lab["ego_future"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
