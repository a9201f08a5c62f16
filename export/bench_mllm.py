"""/ask's MLLM, torch-free against PyTorch eager, in one run: ``python -m export.bench_mllm
--model artifacts/mllm_tiny [--tokens 32] [--runs 7]``.

Both answer the same question about the same six camera frames (``examples/frame0``, decoded
once at the model's size), batch 1, from frames: PyTorch as ``model.ask`` does it (the scene
encoder in the checkpoint, then ``generate`` with its KV cache), torch-free as /ask does it
(``scene.onnx``, then ``service.mllm.generation``). Answers run to ``--tokens`` (EOS ignored), so
both generate the same count. Prints, per path and thread count, the median scene time, time to
first token (from the frames), tokens/s after it and the whole answer, and the ratio of the
whole answers. Figures only: on a shared machine, compare within one run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from model.mllm.checkpoint import load_mllm
from model.mllm.generate import generate
from model.mllm.sampling import Sampling
from model.world.camera import CAMERAS, CameraRig
from service.decode import Opened
from service.mllm.generation import Generation
from service.mllm.runtime import MLLMRuntime

QUESTION = "What are the important objects in the current scene?"
FRAMES = Path(__file__).resolve().parents[1] / "examples" / "frame0"


def load_frames(folder: Path, size: tuple[int, int]) -> np.ndarray:
    """uint8 [6, H, W, 3]: the folder's camera JPEGs at the model's size."""
    return np.stack([Opened((folder / f"{cam}.jpg").read_bytes()).decode(size) for cam in CAMERAS])


def pytorch_once(mllm, tokenizer, images: np.ndarray, ego2img: np.ndarray, s: Sampling) -> dict:
    t0 = time.perf_counter()
    x = torch.from_numpy(np.ascontiguousarray(images.transpose(0, 3, 1, 2)))[None]
    beam = mllm.beam(x, torch.from_numpy(ego2img)[None], torch.tensor([2]))
    scene_s = time.perf_counter() - t0
    out = generate(mllm, beam, QUESTION, tokenizer, s)
    return {"scene_s": scene_s, "ttft_s": scene_s + out["ttft_s"], "total_s": time.perf_counter() - t0,
            "tokens": out["completion_tokens"]}  # fmt: skip


def onnx_once(rt: MLLMRuntime, images: np.ndarray, ego2img: np.ndarray, s: Sampling) -> dict:
    t0 = time.perf_counter()
    scene, _ = rt.scene(images, ego2img, 2, None)
    scene_s = time.perf_counter() - t0
    gen = Generation(rt, scene, QUESTION, s)
    list(gen)
    a = gen.answer
    return {"scene_s": scene_s, "ttft_s": scene_s + a.ttft_s, "total_s": time.perf_counter() - t0,
            "tokens": a.completion_tokens}  # fmt: skip


def median_of(runs: list[dict]) -> dict[str, float]:
    m = {k: statistics.median(r[k] for r in runs) for k in ("scene_s", "ttft_s", "total_s")}
    rate = statistics.median((r["tokens"] - 1) / (r["total_s"] - r["ttft_s"]) for r in runs)
    return m | {"tokens_s": rate}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.bench_mllm", description=__doc__.split("\n")[0])
    p.add_argument("--model", type=Path, default=Path("artifacts/mllm_tiny"), help="the MLLM's folder")
    p.add_argument("--tokens", type=int, default=32)
    p.add_argument("--runs", type=int, default=7)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = p.parse_args(argv)
    ckpt = args.model / "checkpoint.pt"
    if not ckpt.is_file() or not (args.model / "mllm" / "generation.json").is_file():
        print(f"{args.model} needs checkpoint.pt and mllm/ (python -m export.mllm --model {args.model})",
              file=sys.stderr)  # fmt: skip
        return 2
    if args.tokens < 2 or args.runs < 1:
        print("need --tokens >= 2 and --runs >= 1", file=sys.stderr)
        return 2
    mllm, tokenizer, _ = load_mllm(ckpt)
    s = Sampling(args.tokens, ignore_eos=True)
    print(f"batch 1, {args.tokens}-token answers from six {FRAMES.name} frames, median of {args.runs}\n")
    print(
        "| path | threads | scene (ms) | time to first token (ms) | tokens/s after it | whole answer (ms) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    ratios = []
    for n in args.threads:
        torch.set_num_threads(n)
        rt = MLLMRuntime(args.model, threads=n)
        images = load_frames(FRAMES, rt.image_size)
        ego2img = CameraRig.build(*rt.image_size).ego2img
        paths = {
            "PyTorch eager (model.ask)": lambda: pytorch_once(mllm, tokenizer, images, ego2img, s),  # noqa: B023
            "ONNX Runtime + numpy (/ask)": lambda: onnx_once(rt, images, ego2img, s),  # noqa: B023
        }  # called within this iteration only
        totals = []
        for name, once in paths.items():
            once()  # warm-up
            r = median_of([once() for _ in range(args.runs)])
            totals.append(r["total_s"])
            cells = (r["scene_s"] * 1e3, r["ttft_s"] * 1e3, r["tokens_s"], r["total_s"] * 1e3)
            print(f"| {name} | {n} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
        ratios.append((n, totals[0] / totals[1]))
    print()
    for n, ratio in ratios:
        print(f"{n} thread(s): the torch-free answer is {ratio:.2f}x as fast as PyTorch eager's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
