"""Per-frame latency of the planner sizes, batch 1, in PyTorch and in ONNX Runtime:
``python -m model.latency [--checkpoint PATH ...] [--threads 2] [--runs 50]``.

Without checkpoints it times freshly initialised Tiny and Base (latency does not depend on the
weights). Each graph is exported with the dynamo exporter to a temporary file, checked against
PyTorch, and timed after a warm-up; the figures are medians and 90th percentiles. The budget
(issue 3): Tiny at most 20 ms, Base about 4x Tiny, as the paper's 59.5 vs 224.3 ms.
Run it alone: on a shared two-core machine anything else running skews the figures.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from model.checkpoint import load_model
from model.config import BASE, TINY
from model.planner import Planner
from model.world.camera import CameraRig


class PlanGraph(nn.Module):
    """The planner as served: the inputs of DESIGN §6, trajectory and next state out."""

    def __init__(self, planner: Planner):
        super().__init__()
        self.planner = planner

    def forward(self, images: Tensor, ego2img: Tensor, command: Tensor, prev_bev: Tensor, has_prev: Tensor):
        out = self.planner(images, ego2img, command, None, prev_bev, has_prev)
        return out["trajectory"], out["bev_state"]


def example_inputs(model: Planner) -> tuple[Tensor, ...]:
    cfg = model.cfg
    h, w = cfg.image_size
    g = torch.Generator().manual_seed(0)
    return (
        torch.randint(0, 256, (1, 6, 3, h, w), dtype=torch.uint8, generator=g),
        torch.from_numpy(CameraRig.build(h, w).ego2img)[None],
        torch.tensor([2]),
        torch.randn(1, cfg.dim, *cfg.bev_size, generator=g),
        torch.ones(1),
    )


def _time(fn, runs: int) -> tuple[float, float]:
    for _ in range(5):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3), float(np.percentile(times, 90) * 1e3)


def measure(model: Planner, threads: int, runs: int) -> dict[str, float]:
    import onnxruntime as ort

    torch.set_num_threads(threads)
    graph = PlanGraph(model.eval())
    inputs = example_inputs(model)
    with torch.no_grad():
        ref = graph(*inputs)[0].numpy()
        torch_ms = _time(lambda: graph(*inputs), runs)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "planner.onnx"
        names = ["images", "ego2img", "command", "prev_bev", "has_prev"]
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            torch.onnx.export(graph, inputs, path, dynamo=True, input_names=names,
                              output_names=["trajectory", "bev"], optimize=True)  # fmt: skip
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    feed = {n: t.numpy() for n, t in zip(names, inputs, strict=True)}
    got = session.run(["trajectory"], feed)[0]
    ort_ms = _time(lambda: session.run(None, feed), runs)
    return {"torch_ms": torch_ms[0], "torch_p90_ms": torch_ms[1], "ort_ms": ort_ms[0],
            "ort_p90_ms": ort_ms[1], "max_abs_diff": float(np.abs(got - ref).max())}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.latency", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", nargs="*", default=[], help="planners (default: fresh Tiny and Base)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=50)
    args = p.parse_args(argv)
    models = []
    for path in args.checkpoint:
        if not Path(path).is_file():
            print(f"no checkpoint at {path}", file=sys.stderr)
            return 2
        models.append(load_model(path)[0])
    if not models:
        torch.manual_seed(0)
        models = [Planner(TINY), Planner(BASE)]
    print(f"batch 1, {args.threads} threads, {args.runs} runs; median (p90) ms per frame")
    print("| model | image | BEV | params (M) | PyTorch | ONNX Runtime | x first | ORT vs torch max diff |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    first = None
    for model in models:
        cfg = model.cfg
        r = measure(model, args.threads, args.runs)
        first = first or r["ort_ms"]
        params = sum(t.numel() for t in model.parameters()) / 1e6
        (h, w), (nx, ny) = cfg.image_size, cfg.bev_size
        print(f"| {cfg.name} | {h}x{w} | {nx}x{ny} | {params:.2f} "
              f"| {r['torch_ms']:.1f} ({r['torch_p90_ms']:.1f}) "
              f"| {r['ort_ms']:.1f} ({r['ort_p90_ms']:.1f}) | {r['ort_ms'] / first:.1f} "
              f"| {r['max_abs_diff']:.1e} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
