"""PyTorch eager vs ONNX Runtime, per planner size and batch: ``python -m export.bench
[--models artifacts/tiny artifacts/base] [--batch 1 8] [--runs 50] [--threads 2] [--opt-levels]``.

For each model folder (its ``planner.onnx``; without folders, freshly initialised Tiny and Base
exported on the fly) and batch size: median and p90 latency over ``--runs`` runs after a
warm-up, the eager/ORT ratio, and the achieved GFLOP/s (FLOPs counted by PyTorch's
FlopCounterMode) beside this machine's measured float32 matmul peak at the same thread count.
``--opt-levels`` also times batch 1 at each of ONNX Runtime's graph optimisation levels, applied
offline to a fresh export as ``python -m export --opt-level`` does, and as served (the portable
extended graph on disk, the CPU-specific "all" layout passes applied when the session opens):
how the shipped levels are chosen. ``--image-size 144x240 192x320`` (without folders) times Tiny at
each camera image size instead, for the encoder study's latency budget (Tiny's is 20 ms).
Run it alone: anything else on a two-core machine skews the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from export.exporter import OPT_LEVELS, export_onnx, optimize_offline, session
from export.graph import PlanGraph, example_inputs
from model.checkpoint import load_model
from model.config import BASE, TINY
from model.planner import Planner


def timed(fn, runs: int, warmup: int = 5) -> tuple[float, float]:
    """(median, p90) seconds of fn() over ``runs`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(np.percentile(times, 90))


def matmul_peak(threads: int, n: int = 1024) -> float:
    """GFLOP/s of a float32 n x n matmul in PyTorch at ``threads`` threads: the machine's peak."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    med, _ = timed(lambda: a @ b, runs=20)
    return 2 * n**3 / med / 1e9


def flops(graph: PlanGraph, inputs: dict) -> int:
    with FlopCounterMode(display=False) as counter:  # with autograd on: its module tracker needs it
        graph(**inputs)
    return counter.get_total_flops()


def bench_model(planner: Planner, onnx_path: Path, batch: int, runs: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    graph = PlanGraph(planner.eval())
    inputs = example_inputs(planner, batch=batch)
    with torch.no_grad():
        eager = timed(lambda: graph(**inputs), runs)
    sess = session(onnx_path, threads=threads)
    feed = {k: v.numpy() for k, v in inputs.items()}
    ort = timed(lambda: sess.run(["trajectory", "bev"], feed), runs)
    gflop = flops(graph, inputs) / 1e9
    return {"batch": batch, "gflop": gflop, "eager_ms": eager[0] * 1e3, "eager_p90_ms": eager[1] * 1e3,
            "ort_ms": ort[0] * 1e3, "ort_p90_ms": ort[1] * 1e3, "speedup": eager[0] / ort[0],
            "ort_gflops": gflop / ort[0], "ort_fps": batch / ort[0]}  # fmt: skip


def bench_levels(planner: Planner, runs: int, threads: int) -> dict[str, float]:
    """{opt level: batch-1 ms in ONNX Runtime}, each level applied offline to one fresh export."""
    feed = {k: v.numpy() for k, v in example_inputs(planner, batch=1).items()}
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        raw = export_onnx(planner, Path(tmp) / "raw.onnx")
        for level in OPT_LEVELS:
            path = raw if level == "disable" else optimize_offline(raw, Path(tmp) / f"{level}.onnx", level)
            sess = session(path, threads=threads, level="disable")  # exactly what is on disk
            out[level] = timed(lambda s=sess: s.run(["trajectory", "bev"], feed), runs)[0] * 1e3
        # as served: the portable extended graph on disk, the CPU-specific layout passes at load
        served = session(Path(tmp) / "extended.onnx", threads=threads, level="all")
        out["served"] = timed(lambda: served.run(["trajectory", "bev"], feed), runs)[0] * 1e3
    return out


def image_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like 144x240 (HxW), got {text!r}") from None
    if not (32 <= h <= 1080 and 32 <= w <= 1920 and h % 16 == 0 and w % 16 == 0):
        raise argparse.ArgumentTypeError(f"image size {h}x{w}: each side 32..1920 and a multiple of 16 "
                                         "(the backbone's stride)")  # fmt: skip
    return h, w


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.bench", description=__doc__.split("\n")[0])
    p.add_argument("--models", nargs="*", default=[], help="model folders (planner.onnx, checkpoint.pt)")
    p.add_argument("--batch", nargs="+", type=int, default=[1, 8])
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--opt-levels", action="store_true", help="also time each graph optimisation level")
    p.add_argument("--image-size", nargs="+", type=image_size, default=[],
                   help="HxW: time freshly initialised Tiny at each camera image size instead")  # fmt: skip
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    if args.image_size and args.models:
        p.error("--image-size times fresh Tiny planners; it does not take --models")
    models: list[tuple[Planner, Path]] = []
    tmp = tempfile.TemporaryDirectory()
    for folder in map(Path, args.models):
        ckpt, onnx_path = folder / "checkpoint.pt", folder / "planner.onnx"
        if not (ckpt.is_file() and onnx_path.is_file()):
            print(f"{folder} needs checkpoint.pt and planner.onnx (run python -m export first)",
                  file=sys.stderr)  # fmt: skip
            return 2
        models.append((load_model(ckpt)[0], onnx_path))
    if not models:
        torch.manual_seed(0)
        sizes = [replace(TINY, name=f"tiny@{h}x{w}", image_size=(h, w)) for h, w in args.image_size]
        for cfg in sizes or (TINY, BASE):
            planner = Planner(cfg).eval()
            models.append((planner, export_onnx(planner, Path(tmp.name) / f"{cfg.name}.onnx")))
    peak = matmul_peak(args.threads)
    print(f"{args.threads} threads, {args.runs} runs; float32 matmul peak {peak:.0f} GFLOP/s")
    print("| model | batch | GFLOP | eager ms (p90) | ORT ms (p90) | eager / ORT | ORT GFLOP/s (% peak) "
          "| FPS |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for planner, path in models:
        for batch in args.batch:
            r = bench_model(planner, path, batch, args.runs, args.threads) | {"model": planner.cfg.name}
            rows.append(r)
            print(f"| {r['model']} | {batch} | {r['gflop']:.2f} "
                  f"| {r['eager_ms']:.1f} ({r['eager_p90_ms']:.1f}) "
                  f"| {r['ort_ms']:.1f} ({r['ort_p90_ms']:.1f}) | {r['speedup']:.2f} "
                  f"| {r['ort_gflops']:.1f} ({100 * r['ort_gflops'] / peak:.0f}%) | {r['ort_fps']:.0f} |",
                  flush=True)  # fmt: skip
    levels = {}
    if args.opt_levels:
        cols = (*OPT_LEVELS, "served")
        print("\nbatch 1, ONNX Runtime; served = the extended graph on disk, level all applied at load")
        print(f"| model | {' | '.join(f'{lv} ms' for lv in cols)} |")
        print(f"|---|{'---:|' * len(cols)}")
        for planner, _ in models:
            levels[planner.cfg.name] = ms = bench_levels(planner, args.runs, args.threads)
            print(f"| {planner.cfg.name} | {' | '.join(f'{ms[lv]:.2f}' for lv in cols)} |", flush=True)
    if args.json:
        report = {"peak_gflops": peak, "threads": args.threads, "rows": rows, "opt_levels_ms": levels}
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
