"""What dual mode costs beside the planner alone: ``python -m export.bench_dual --model
artifacts/dima_tiny [--batch 1 8] [--runs 50] [--threads 1]``.

Times the folder's ``planner.onnx`` and ``dual.onnx`` as the server opens them (ONNX Runtime's
"all" level on top of the saved graph), batch by batch, on the same random inputs: median and p90
ms and the dual/vision ratio. Run it alone: anything else on a two-core machine skews it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from export.bench import timed
from service.models import DUAL, PLANNER, ModelLoadError, ServedModel


def feeds(model: ServedModel, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    h, w = model.image_size
    feed = {"images": rng.integers(0, 256, (batch, 6, 3, h, w), dtype=np.uint8),
            "ego2img": np.repeat(model.default_ego2img[None].astype(np.float32), batch, 0),
            "command": np.arange(batch, dtype=np.int64) % 3,
            "prev_bev": rng.standard_normal((batch, *model.state_shape)).astype(np.float32),
            "has_prev": np.ones(batch, np.float32)}  # fmt: skip
    return {k: feed[k] for k in model.inputs}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.bench_dual", description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True, type=Path, help="a model folder with planner.onnx and dual.onnx")
    p.add_argument("--batch", type=int, nargs="+", default=[1, 8])
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    try:
        model = ServedModel(args.model, args.threads)
    except ModelLoadError as err:
        print(err, file=sys.stderr)
        return 2
    if model.dual is None:
        print(f"{args.model} has no {DUAL} in its manifest: run python -m export.dual", file=sys.stderr)
        return 2
    graphs = {PLANNER: model.session, DUAL: model.dual}  # the server's own sessions
    print(f"{model.name}, {args.threads} thread(s), {args.runs} runs")
    print("| batch | planner.onnx p50 / p90 (ms) | dual.onnx p50 / p90 (ms) | dual / planner (p50) |")
    print("|---:|---:|---:|---:|")
    for b in args.batch:
        feed = feeds(model, b)
        res = {g: timed(lambda s=s, f=feed: s.run(None, f), args.runs) for g, s in graphs.items()}
        (pm, pp), (dm, dp) = res[PLANNER], res[DUAL]
        print(f"| {b} | {pm * 1e3:.1f} / {pp * 1e3:.1f} | {dm * 1e3:.1f} / {dp * 1e3:.1f} | {dm / pm:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
