"""Dual mode as one ONNX graph (DESIGN §6, paper §3.5): ``python -m export.dual --checkpoint
RUN/checkpoint.pt --out artifacts/dima_tiny``.

``dual.onnx`` takes the planner's inputs (uint8 images, ``ego2img``, ``command``, and
``prev_bev`` / ``has_prev`` when temporal) and runs both branches: the vision planner, then the LM
over [BOS; scene tokens; PLAN] up to its penultimate layer, whose state at PLAN is the LLM's ego
feature; the two are max-pooled (``DiMA.dual``) and fed to both planning heads. Outputs
``trajectory`` (the vision head's), ``mllm_trajectory`` and ``bev`` (the next ``prev_bev``).
The planning prompt is fixed and empty: PLAN comes before any text, so no question can change the
plan. The export refuses to write a graph whose trajectories differ from PyTorch's by more than
``PARITY_TOL_M``, for batch 1 and 3, with and without the previous BEV. Into a served model
folder (one with ``manifest.json``: export the planner first) it adds the graph's sha256, so the
server serves ``/plan?mode=dual`` from it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from export.exporter import PARITY_TOL_M, export_checked, session
from export.graph import example_inputs
from export.manifest import MANIFEST, sha256, write_manifest
from export.mllm_graph import DecoderStep, cache_shape, plain_lm
from model.dima.checkpoint import load_dima
from model.dima.model import DiMA

DUAL = "dual.onnx"
OUTPUTS = ("trajectory", "mllm_trajectory", "bev")


class DualGraph(nn.Module):
    """forward(images, ego2img, command[, prev_bev, has_prev]) -> (trajectory, mllm_trajectory, bev)."""

    def __init__(self, model: DiMA):
        super().__init__()
        self.model = model.eval()
        self.lm = DecoderStep(plain_lm(model.mllm))

    def forward(self, images: Tensor, ego2img: Tensor, command: Tensor, prev_bev: Tensor | None = None,
                has_prev: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
        model = self.model
        out = model.planner(images, ego2img, command, None, prev_bev, has_prev)
        prefix = model.mllm.scene_embeds(model.beam(out))  # [B, 2 + S, H]: BOS, scene, PLAN last
        lm = self.lm.lm
        empty = prefix.new_zeros(cache_shape(lm, prefix.shape[0], 0))
        hidden, _, _ = self.lm.layers(prefix, empty, empty, upto=lm.config.num_hidden_layers - 1)
        dual = model.dual(out["p_vis"], hidden[:, -1], command)
        return dual["trajectory"], dual["mllm_trajectory"], out["bev_state"]


@torch.no_grad()
def reference(model: DiMA, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
    """The same in PyTorch through the MLLM's own text-free pass (``MLLM.plan_only``)."""
    out = model.planner(inputs["images"], inputs["ego2img"], inputs["command"], None,
                        inputs.get("prev_bev"), inputs.get("has_prev"))  # fmt: skip
    ego = model.mllm.plan_only(model.beam(out), inputs["command"])["ego_features"]
    return model.dual(out["p_vis"], ego, inputs["command"]) | {"bev": out["bev_state"]}


def export_dual(model: DiMA, path: str | Path) -> Path:
    graph = DualGraph(model)
    inputs = example_inputs(model.planner, batch=2)
    batch = torch.export.Dim("batch", min=1, max=256)
    quiet = contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO())
    with warnings.catch_warnings(), quiet[0], quiet[1]:
        warnings.simplefilter("ignore")
        torch.onnx.export(graph, (), path, kwargs=inputs, dynamo=True, input_names=list(inputs),
                          output_names=list(OUTPUTS), dynamic_shapes={k: {0: batch} for k in inputs},
                          optimize=True, external_data=False)  # fmt: skip
    return Path(path)


def parity(model: DiMA, path: str | Path) -> dict[str, float]:
    """Largest |ONNX Runtime - PyTorch| of each output: {"<case>/<output>": max abs diff}."""
    sess = session(path, level="disable")
    out = {}
    for batch in (1, 3):
        for with_prev in (False, True) if model.planner.cfg.temporal else (False,):
            inputs = example_inputs(model.planner, batch=batch, seed=batch, with_prev=with_prev)
            ref = reference(model, inputs)
            got = dict(zip(OUTPUTS, sess.run(None, {k: v.numpy() for k, v in inputs.items()}), strict=True))
            case = f"batch{batch}/{'prev' if with_prev else 'first'}"
            for name in OUTPUTS:
                out[f"{case}/{name}"] = float(np.abs(got[name] - ref[name].numpy()).max())
    return out


def check_parity(model: DiMA, path: str | Path) -> dict[str, float]:
    diffs = parity(model, path)
    worst = max(v for k, v in diffs.items() if not k.endswith("/bev"))
    if not worst <= PARITY_TOL_M:
        raise ValueError(
            f"dual.onnx's trajectories differ from PyTorch by {worst:.2e} m (> {PARITY_TOL_M} m)"
        )
    return diffs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.dual", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a stage-2 checkpoint (model.train_dima)")
    p.add_argument("--out", required=True, help="the model folder, e.g. artifacts/dima_tiny")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    model, _, _ = load_dima(args.checkpoint)
    if model.planner.cfg.use_ego_status:
        print("dual.onnx is built for planners without ego status", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        diffs = export_checked(lambda p: export_dual(model, p), lambda p: check_parity(model, p), out / DUAL,
                               "extended")  # fmt: skip
    except ValueError as err:
        print(f"parity check failed: {err}", file=sys.stderr)
        return 1
    worst = max(v for k, v in diffs.items() if not k.endswith("/bev"))
    if (out / MANIFEST).is_file():  # the served folder: the server checks dual.onnx by its sha256
        manifest = json.loads((out / MANIFEST).read_text())
        manifest["files"][DUAL] = sha256(out / DUAL)
        manifest["dual"] = {"outputs": list(OUTPUTS), "parity_tol_m": PARITY_TOL_M, "parity": diffs}
        write_manifest(out, manifest)
    print(f"{out / DUAL}: trajectories within {worst:.1e} m of PyTorch (tolerance {PARITY_TOL_M} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
