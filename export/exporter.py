"""Export a planner to ONNX (dynamo exporter, dynamic batch), check it against PyTorch, and let
ONNX Runtime optimise the graph offline so a service start does not redo it."""

from __future__ import annotations

import contextlib
import io
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from export.graph import PlanGraph, example_inputs, output_names
from model.planner import Planner

PARITY_TOL_M = 1e-3  # trajectory, metres: what the issue holds us to
OPT_LEVELS = ("disable", "basic", "extended", "all")


def export_onnx(planner: Planner, path: str | Path) -> Path:
    """Write ``path``: every input and output with a dynamic batch axis ``batch``."""
    graph = PlanGraph(planner)
    inputs = example_inputs(planner, batch=2)
    batch = torch.export.Dim("batch", min=1, max=256)
    dynamic = {name: {0: batch} for name in inputs}
    path = Path(path)
    quiet = contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO())
    with warnings.catch_warnings(), quiet[0], quiet[1]:
        warnings.simplefilter("ignore")  # the exporter's chatter: torchvision ops, constant folding
        torch.onnx.export(graph, (), path, kwargs=inputs, dynamo=True, input_names=list(inputs),
                          output_names=list(output_names(planner)), dynamic_shapes=dynamic, optimize=True,
                          external_data=False)  # fmt: skip
    return path


def _options(level: str, threads: int = 1):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = {
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
    }[level]
    return opts


def session(path: str | Path, threads: int = 1, level: str = "all"):
    import onnxruntime as ort

    return ort.InferenceSession(str(path), _options(level, threads), providers=["CPUExecutionProvider"])


def optimize_offline(src: str | Path, dst: str | Path, level: str) -> Path:
    """Let ONNX Runtime apply its graph optimisations at ``level`` and save the result."""
    import onnxruntime as ort

    opts = _options(level)
    opts.optimized_model_filepath = str(dst)
    ort.InferenceSession(str(src), opts, providers=["CPUExecutionProvider"])
    return Path(dst)


def export_checked(export, check, dst: Path, level: str) -> dict[str, float]:
    """``export(path)`` a raw graph, ``check(path)`` it (raising ValueError when off), optimise it
    offline at ``level`` into ``dst`` and check that too: the parity of what ships."""
    with tempfile.TemporaryDirectory() as tmp:
        raw = export(Path(tmp) / "raw.onnx")
        check(raw)
        optimize_offline(raw, dst, level)
        return check(dst)


@torch.no_grad()
def parity(planner: Planner, path: str | Path) -> dict[str, float]:
    """Largest |ONNX Runtime - PyTorch| of the trajectory (m) and the BEV state, for batch 1 and
    3, with and without the previous BEV; {"<case>/<output>": max abs diff}."""
    sess = session(path, level="disable")  # the graph as exported; the service's level is checked too
    graph = PlanGraph(planner)
    out: dict[str, float] = {}
    for batch in (1, 3):
        for with_prev in (False, True) if planner.cfg.temporal else (False,):
            inputs = example_inputs(planner, batch=batch, seed=batch, with_prev=with_prev)
            ref = dict(zip(output_names(planner), graph(**inputs), strict=True))
            feed = {k: v.numpy() for k, v in inputs.items()}
            got = dict(zip(output_names(planner), sess.run(None, feed), strict=True))
            case = f"batch{batch}/{'prev' if with_prev else 'first'}"
            for name in ("trajectory", "bev"):
                out[f"{case}/{name}"] = float(np.abs(got[name] - ref[name].numpy()).max())
    return out


def check_parity(planner: Planner, path: str | Path) -> dict[str, float]:
    """``parity``, raising if the trajectory is off by more than PARITY_TOL_M anywhere."""
    diffs = parity(planner, path)
    worst = max(v for k, v in diffs.items() if k.endswith("trajectory"))
    if not worst <= PARITY_TOL_M:
        raise ValueError(f"ONNX trajectory differs from PyTorch by {worst:.2e} m (> {PARITY_TOL_M} m)")
    return diffs
