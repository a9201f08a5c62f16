"""Ship a camera-only planner made of a status planner and the motion reader (``model/read_status.py``):
``python -m export.read_status --planner artifacts/tiny_plus/checkpoint.pt --reader RUN/checkpoint.pt
--out artifacts/tiny_read``.

Writes ``planner.onnx`` with the camera-only contract of DESIGN §6 (no ``ego_status`` input; the
stream state carries the planner's BEV, the ground map and the speed read; ``ego_motion`` out, as
an odometry planner's), checked against PyTorch as ``python -m export`` checks a planner, the
reader's checkpoint (``reader.pt``, without its optimiser) and ``manifest.json``, which names the
status planner it wraps. ``/plan?model=tiny_read`` then needs nothing new.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from export.__main__ import PLANNER, export_folder
from export.exporter import OPT_LEVELS, PARITY_TOL_M
from export.manifest import sha256, write_manifest
from model.checkpoint import atomic_save, load_model
from model.motion_reader import reader_checkpoint, reader_from_state
from model.read_status import ReadStatusPlanner

READER = "reader.pt"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.read_status", description=__doc__.split("\n")[0])
    p.add_argument("--planner", required=True, help="a planner trained with the ego status (--ego-status)")
    p.add_argument("--reader", required=True, help="a motion reader (python -m model.train_motion)")
    p.add_argument("--out", required=True, help="the model folder, e.g. artifacts/tiny_read")
    p.add_argument("--accel", action="store_true", help="the difference of two readings as the acceleration")
    p.add_argument("--opt-level", choices=[lv for lv in OPT_LEVELS if lv != "disable"], default="extended")
    args = p.parse_args(argv)
    try:
        planner, state = load_model(args.planner)
        reader_state = torch.load(args.reader, map_location="cpu", weights_only=False)
        reader = reader_from_state(reader_state, args.reader)
        model = ReadStatusPlanner(planner.eval(), reader, accel=args.accel).eval()
    except (FileNotFoundError, ValueError, KeyError) as err:
        print(f"export.read_status: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    slim = reader_checkpoint(reader, reader_state["step"], reader_state.get("args"))  # without the optimiser
    atomic_save(slim, out / READER)
    try:
        manifest = export_folder(model, out, state, args.opt_level, (READER,))
    except ValueError as err:
        print(f"parity check failed: {err}", file=sys.stderr)
        return 1
    manifest["read_status"] = {
        "planner": str(args.planner), "planner_sha256": sha256(args.planner), "accel": args.accel,
        "reader_step": reader_state["step"],
    }  # fmt: skip
    write_manifest(out, manifest)
    worst = max(v for k, v in manifest["export"]["parity"].items() if k.endswith("trajectory"))
    print(f"{out / PLANNER}: {manifest['version']}, parity {worst:.1e} m (at most {PARITY_TOL_M} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
