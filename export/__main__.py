"""Export a trained planner for serving: ``python -m export --checkpoint PATH --out artifacts/NAME``.

Writes ``planner.onnx`` (DESIGN §6: uint8 images in, normalisation inside, dynamic batch axis,
ONNX Runtime's graph optimisations applied offline at ``--opt-level``) and ``manifest.json``
(DESIGN §7), after checking the graph against PyTorch: the trajectory within 1e-3 m for batch 1
and 3, with and without the previous BEV, before and after optimisation.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from export.exporter import OPT_LEVELS, PARITY_TOL_M, check_parity, export_checked, export_onnx
from export.manifest import build_manifest, write_manifest
from model.checkpoint import load_model
from model.planner import Planner

PLANNER = "planner.onnx"


def evaluation_summary(folder: Path, name: str) -> dict | None:
    """The model's own rows of ``eval.json`` (written by model.evaluate), if the folder has one."""
    path = folder / "eval.json"
    if not path.is_file():
        return None
    report = json.loads(path.read_text())
    split = report["split"]
    row = report["results"][split]
    return {"split": split, "samples": row["samples"], "step": report.get("step"),
            **{p: row[p][name] for p in ("standard", "vad") if name in row[p]}}  # fmt: skip


def export_folder(planner, out: Path, state: dict, opt_level: str, extra_files: tuple[str, ...] = ()) -> dict:
    """``planner.onnx`` into ``out``, parity-checked before and after ONNX Runtime's offline
    optimisation (ValueError when off), and the folder's manifest with the export's figures, not
    yet written (a caller may add to it)."""
    diffs = export_checked(lambda p: export_onnx(planner, p), lambda p: check_parity(planner, p),
                           out / PLANNER, opt_level)  # fmt: skip
    summary = evaluation_summary(out, planner.cfg.name)
    manifest = build_manifest(planner, out, [PLANNER, *extra_files], state, summary)
    manifest["export"] = {"opt_level": opt_level, "parity_tol_m": PARITY_TOL_M, "parity": diffs}
    return manifest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a planner checkpoint (model.train or a slim copy)")
    p.add_argument("--out", required=True, help="the model folder, e.g. artifacts/tiny")
    p.add_argument("--opt-level", choices=[lv for lv in OPT_LEVELS if lv != "disable"], default="extended",
                   help="ONNX Runtime graph optimisation applied offline")  # fmt: skip
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    planner, state = load_model(args.checkpoint)
    if not isinstance(planner, Planner):
        print(f"{args.checkpoint} is not a vision planner: only planners are served", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        manifest = export_folder(planner, out, state, args.opt_level)
    except ValueError as err:
        print(f"parity check failed: {err}", file=sys.stderr)
        return 1
    write_manifest(out, manifest)
    worst = max(v for k, v in manifest["export"]["parity"].items() if k.endswith("trajectory"))
    print(f"{out / PLANNER}: {manifest['version']}, trajectory parity {worst:.1e} m "
          f"(tolerance {PARITY_TOL_M} m)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
