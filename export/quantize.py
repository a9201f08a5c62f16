"""The int8 trial: ``python -m export.quantize --model artifacts/tiny --data data/world
[--calib 64] [--frames 600] [--runs 50] [--threads 2]``.

Static int8 quantisation (onnxruntime.quantization, QDQ, per-channel int8 weights, uint8
activations) calibrated on real training frames with real previous BEVs, then measured against
the float graph it came from: batch-1 latency in ONNX Runtime, and what it costs in plan quality
(L2 Ave_all, standardized, and the largest waypoint change) over the first ``--frames`` val
frames streamed scene by scene as the service streams them. ``planner.int8.onnx`` is kept in the
model folder only when it is faster and costs at most 5% of L2 Ave_all; the figures go to
``quantize.json`` either way.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from export.bench import timed
from export.exporter import export_onnx, optimize_offline, session
from export.graph import example_inputs, input_names
from export.manifest import sha256, write_manifest
from model.checkpoint import load_model
from model.evaluate import scene_chains
from model.metrics import agent_boxes_future, planning_metrics
from model.planner import Planner
from model.world.reader import WorldReader

INT8 = "planner.int8.onnx"
L2_BUDGET = 0.05  # int8 is kept only if it is faster and costs at most 5% of L2 Ave_all


def stream_feeds(planner: Planner, reader: WorldReader, limit: int, sess):
    """(sample index, feed) for up to ``limit`` frames, scene by scene in time order; each feed's
    prev_bev is what ``sess`` returned for the frame before (none for a scene's first frame)."""
    names, cfg = input_names(planner), planner.cfg
    seen = 0
    for chain in scene_chains(reader):
        prev = None
        for i in chain:
            if seen >= limit:
                return
            s = reader[i]
            feed = {
                "images": np.ascontiguousarray(s["images"].transpose(0, 3, 1, 2)[None]),
                "ego2img": s["ego2img"][None].astype(np.float32),
                "command": np.array([s["command"]], np.int64),
                "ego_status": s["ego_status"][None].astype(np.float32),
                "prev_bev": np.zeros((1, *planner.state_shape), np.float32) if prev is None else prev,
                "has_prev": np.array([0.0 if prev is None else 1.0], np.float32),
            }
            feed = {k: feed[k] for k in names}
            yield i, feed
            if cfg.temporal:
                prev = sess.run(["bev"], feed)[0]
            seen += 1


class Calibration:
    """onnxruntime.quantization's CalibrationDataReader over real training frames."""

    def __init__(self, feeds):
        self._feeds = iter(feeds)

    def get_next(self) -> dict | None:
        return next(self._feeds, None)


def quantize(raw: Path, calib: list[dict], dst: Path, ops: list[str]) -> Path:
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    pre = raw.with_name("pre.onnx")
    quant_pre_process(str(raw), str(pre), skip_symbolic_shape=True)  # symbolic pass trips on dynamo Reshapes
    quantize_static(str(pre), str(dst), Calibration(calib), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, op_types_to_quantize=ops,
                    calibrate_method=CalibrationMethod.MinMax)  # fmt: skip
    return dst


def plan_quality(planner, reader, frames: int, sessions: dict) -> dict:
    """{name: L2 Ave_all (standardized) over the streamed frames}, and the largest waypoint change."""
    preds: dict[str, dict[int, np.ndarray]] = {}
    for name, sess in sessions.items():
        preds[name] = {}
        feeds = stream_feeds(planner, reader, frames, sess)
        for i, feed in tqdm(feeds, total=frames, desc=f"{name} val", unit="frame", leave=False):
            preds[name][i] = sess.run(["trajectory"], feed)[0][0]
    idx = sorted(preds["float"])
    labels = [reader.labels(i) for i in idx]
    gt = np.stack([lb["ego_future"] for lb in labels])
    mask = np.stack([lb["ego_future_mask"] for lb in labels])
    boxes = agent_boxes_future(np.stack([lb["agent_boxes"] for lb in labels]),
                               np.stack([lb["agent_future"] for lb in labels]))  # fmt: skip
    fmask = np.stack([lb["agent_future_mask"] & lb["agent_mask"][..., None] for lb in labels])
    out = {"frames": len(idx)}
    for name, p in preds.items():
        pred = np.stack([p[i] for i in idx])
        row = planning_metrics(pred, gt, mask, boxes, fmask, "standard")
        out[name] = {"l2_ave_all": row["L2_all"], "collision_ave_all": row["col_all"]}
    drift = np.abs(np.stack([preds["int8"][i] - preds["float"][i] for i in idx]))
    out["max_waypoint_change_m"], out["mean_waypoint_change_m"] = float(drift.max()), float(drift.mean())
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.quantize", description=__doc__.split("\n")[0])
    p.add_argument("--model", required=True, type=Path, help="model folder: checkpoint.pt, planner.onnx")
    p.add_argument("--data", required=True, type=Path, help="the world (train frames calibrate, val scores)")
    p.add_argument("--calib", type=int, default=64, help="calibration frames")
    p.add_argument("--frames", type=int, default=600, help="val frames scored")
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--ops", nargs="+", default=["Conv"],
                   help="op types quantised (the backbone's convs carry most FLOPs; quantising the "
                   "attention and norms too wrecked the plans in our trial)")  # fmt: skip
    args = p.parse_args(argv)
    ckpt, served = args.model / "checkpoint.pt", args.model / "planner.onnx"
    if not (ckpt.is_file() and served.is_file()):
        print(f"{args.model} needs checkpoint.pt and planner.onnx (run python -m export)", file=sys.stderr)
        return 2
    if not (args.data / "train").is_dir() or not (args.data / "val").is_dir():
        print(f"{args.data} has no train/ and val/ splits (run make data)", file=sys.stderr)
        return 2
    planner, _ = load_model(ckpt)
    manifest = json.loads((args.model / "manifest.json").read_text())
    level = manifest["export"]["opt_level"]
    with tempfile.TemporaryDirectory() as tmp:
        raw = export_onnx(planner, Path(tmp) / "raw.onnx")
        float_sess = session(served, threads=args.threads, level="all")  # as the service opens it
        calib = [f for _, f in stream_feeds(planner, WorldReader(args.data, "train"), args.calib, float_sess)]
        q = quantize(raw, calib, Path(tmp) / "int8.onnx", args.ops)
        candidate = optimize_offline(q, Path(tmp) / INT8, level)
        int8_sess = session(candidate, threads=args.threads, level="all")
        feed = {k: v.numpy() for k, v in example_inputs(planner, batch=1).items()}
        latency = {name: timed(lambda s=s: s.run(["trajectory", "bev"], feed), args.runs)[0] * 1e3
                   for name, s in (("float", float_sess), ("int8", int8_sess))}  # fmt: skip
        quality = plan_quality(planner, WorldReader(args.data, "val"), args.frames,
                               {"float": float_sess, "int8": int8_sess})  # fmt: skip
        cost = quality["int8"]["l2_ave_all"] / quality["float"]["l2_ave_all"] - 1
        faster = latency["int8"] < latency["float"]
        kept = faster and cost <= L2_BUDGET
        manifest["files"].pop(INT8, None)
        manifest.pop("int8", None)
        (args.model / INT8).unlink(missing_ok=True)
        if kept:  # listed in the manifest, so the service can check it like the float graph
            (args.model / INT8).write_bytes(candidate.read_bytes())
            manifest["files"][INT8] = sha256(args.model / INT8)
            manifest["int8"] = {"ops": args.ops, "latency_ms": latency, "l2_cost": cost,
                                "l2_ave_all": quality["int8"]["l2_ave_all"],
                                "frames": quality["frames"]}  # fmt: skip
        write_manifest(args.model, manifest)
    report = {"model": planner.cfg.name, "threads": args.threads, "calibration_frames": args.calib,
              "ops": args.ops, "latency_ms": latency, "quality": quality, "l2_cost": cost, "faster": faster,
              "kept": kept}  # fmt: skip
    (args.model / "quantize.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"{planner.cfg.name}: batch-1 ORT {latency['float']:.1f} ms float, {latency['int8']:.1f} ms int8 "
          f"({latency['float'] / latency['int8']:.2f}x); L2 Ave_all over {quality['frames']} val frames "
          f"{quality['float']['l2_ave_all']:.3f} -> {quality['int8']['l2_ave_all']:.3f} m, largest waypoint "
          f"change {quality['max_waypoint_change_m']:.3f} m; "
          f"{'kept as ' + INT8 if kept else 'not kept' + ('' if faster else ': not faster')}")  # fmt: skip
    if cost > L2_BUDGET:
        print(f"int8 costs {100 * cost:.0f}% of L2 Ave_all, over the {100 * L2_BUDGET:.0f}% budget")
    return 0


if __name__ == "__main__":
    sys.exit(main())
