"""Open-loop evaluation, as the paper's Tables 1-3: ``python -m model.evaluate --checkpoint PATH
--data DIR [--split val] [--json out.json] [--markdown out.md] [--blank-cameras]``.

Both protocols of DESIGN §5 on the whole split and on its tagged subsets (``turning``, the
targeted split, and the long-tail ones), each beside constant velocity and, given ``--ad-mlp``,
the ego-status MLP. A planner is run as it is served: each scene streamed frame by frame, every
frame fusing the previous frame's BEV (none for the first). ``--blank-cameras`` feeds black
images: the gap it opens shows how much the planner plans from what it sees.

The headline split is the split less its zero-shot frames, the zero-shot split beside it: L2 and
exact collision (standardized) with 95% intervals over scenes, the reaction split (does the plan
slow where the expert does) and each method's paired L2 change against constant velocity. The
VAD-protocol tables use VAD's collision, the standardized ones the exact one (``model.metrics``).
The JSON also holds each frame's values (``model.frame_values``), so that ``model.results`` can
pair methods of different reports over the same scenes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model.admlp import ADMLP
from model.checkpoint import load_model, model_from_state
from model.dima.branches import Branch, BranchPlanner
from model.frame_values import (
    Truth,
    frame_record,
    headline_stats,
    pack,
    reaction_stats,
    step_values,
    table_row,
    truth,
    unpack,
)
from model.metrics import PROTOCOLS, constant_velocity, metric_table
from model.motion_reader import load_reader
from model.odometry import motion_target
from model.perception_metrics import PerceptionMeter
from model.planner import Planner
from model.read_status import ReadStatusPlanner
from model.report_tables import headline_table, paired_lines, reaction_table, scenario_mix
from model.world.classes import TAGS, ZERO_SHOT
from model.world.reader import WorldReader

LABEL_KEYS = ("ego_history", "ego_status", "command", "ego2img", "ego_future", "ego_future_mask",
              "agent_boxes", "agent_cls", "agent_future", "agent_future_mask", "agent_mask",
              "map_points", "map_cls", "map_mask")  # fmt: skip
PERCEPTION_KEYS = ("agent_logits", "agent_boxes", "agent_vel", "agent_future", "map_logits", "map_points")
CV = "constant velocity"


def load_labels(reader: WorldReader) -> dict[str, np.ndarray]:
    """Every sample's label arrays, stacked: {key: [N, ...]}."""
    rows = [reader.labels(i) for i in range(len(reader))]
    return {k: np.stack([r[k] for r in rows]) for k in LABEL_KEYS}


def scene_chains(reader: WorldReader) -> list[list[int]]:
    """The split's samples as streams: each list is one scene's keyframes in time order."""
    chains = []
    for start in np.flatnonzero(reader.prev_index < 0):
        chain = [int(start)]
        while reader.next_index[chain[-1]] >= 0:
            chain.append(int(reader.next_index[chain[-1]]))
        chains.append(chain)
    return chains


@torch.no_grad()
def predict_planner(
    model: Planner,
    reader: WorldReader,
    labels: dict,
    batch_size: int = 16,
    blank: bool = False,
    meter: PerceptionMeter | None = None,
    motion: np.ndarray | None = None,
) -> np.ndarray:
    """Stream every scene through the planner, ``batch_size`` scenes at a time -> [N, 6, 2];
    ``meter`` (optional) scores the perception heads on the way; ``motion`` [N, 2] (optional,
    NaN-filled) receives the odometry's ego motion for every frame that had a previous one."""
    model.eval()
    pred = np.zeros((len(reader), 6, 2), np.float32)
    chains = scene_chains(reader)
    zeros = torch.zeros(model.state_shape)  # stands in where there is no previous frame
    bar = tqdm(total=len(reader), unit="frame", desc=f"{model.cfg.name} planner", smoothing=0.1)
    for c0 in range(0, len(chains), batch_size):
        group = chains[c0 : c0 + batch_size]
        state: dict[int, torch.Tensor] = {}  # chain -> its previous frame's bev_state [*state_shape]
        for t in range(max(len(c) for c in group)):
            live = [g for g, c in enumerate(group) if t < len(c)]
            idx = [group[g][t] for g in live]
            images = np.stack([reader[i]["images"] for i in idx]).transpose(0, 1, 4, 2, 3)  # [B, 6, 3, H, W]
            if blank:
                images = np.zeros_like(images)
            has_prev = torch.tensor([float(g in state) for g in live])
            prev = torch.stack([state.get(g, zeros) for g in live])  # [B, C, nx, ny]
            out = model(
                torch.from_numpy(np.ascontiguousarray(images)),
                torch.from_numpy(labels["ego2img"][idx]),
                torch.from_numpy(labels["command"][idx]),
                torch.from_numpy(labels["ego_status"][idx]),
                prev,
                has_prev,
            )
            pred[idx] = out["trajectory"].numpy()
            if motion is not None and "ego_motion" in out:
                seen = has_prev.numpy() > 0
                motion[np.asarray(idx)[seen]] = out["ego_motion"].numpy()[seen]
            if meter is not None:
                heads = {k: out[k].numpy() for k in PERCEPTION_KEYS}
                for k, i in enumerate(idx):
                    frame_labels = {n: v[i] for n, v in labels.items()}
                    meter.add({n: v[k] for n, v in heads.items()}, frame_labels, reader.meta[i]["scene"])
            for k, g in enumerate(live):
                state[g] = out["bev_state"][k]
            bar.update(len(idx))
    bar.close()
    return pred


@torch.no_grad()
def predict_ad_mlp(model: ADMLP, labels: dict) -> np.ndarray:
    out = model(
        torch.from_numpy(labels["ego_history"]),
        torch.from_numpy(labels["ego_status"]),
        torch.from_numpy(labels["command"]),
    )
    return out["trajectory"].numpy()


def subsets(reader: WorldReader, split: str) -> dict[str, np.ndarray]:
    """The whole split, then each tagged split that has samples (``turning`` is the targeted one),
    then, where the split holds zero-shot frames, the split without them: how a planner does on
    the scenarios it was trained for, apart from the ones it never saw."""
    out = {split: np.arange(len(reader))}
    for tag in TAGS:
        idx = reader.indices(tag=tag)
        if len(idx):
            out[tag] = idx
    unseen = np.concatenate([out.get(tag, np.zeros(0, np.int64)) for tag in ZERO_SHOT])
    if len(unseen):
        out[f"{split} less zero-shot"] = np.setdiff1d(out[split], unseen)
    return out


def score(predictions: dict[str, np.ndarray], labels: dict) -> tuple[Truth, dict[str, dict]]:
    """The ground truth and each method's per-step values (``model.frame_values``), computed once
    over the whole split: every subset and protocol is a summary of them."""
    t = truth(labels)
    return t, {method: step_values(pred, t) for method, pred in predictions.items()}


def evaluate(
    predictions: dict[str, np.ndarray],
    labels: dict,
    groups: dict[str, np.ndarray],
    scenes: np.ndarray | None = None,
    scenarios: np.ndarray | None = None,
    scored: tuple[Truth, dict[str, dict]] | None = None,
) -> dict:
    """{subset: {"samples": n, protocol: {method: planning_metrics}, "reaction": {method:
    reaction_stats}}} for every prediction set; given the frames' ``scenes`` [N], also
    "intervals" ({method: headline_stats}); given their ``scenarios`` [N], the subset's
    "scenarios" mix. ``scored`` is ``score(predictions, labels)`` where already computed."""
    t, values = scored or score(predictions, labels)
    results = {}
    for name, idx in groups.items():
        row: dict = {"samples": len(idx)}
        for protocol in PROTOCOLS:
            row[protocol] = {m: table_row(v, t, idx, protocol) for m, v in values.items()}
        row["reaction"] = {m: reaction_stats(v["reacts"], t.reaction, idx, scenes) for m, v in values.items()}
        if scenes is not None:
            row["intervals"] = {m: headline_stats(frame_record(v, t), scenes, idx) for m, v in values.items()}
        if scenarios is not None:
            names, counts = np.unique(np.asarray(scenarios)[idx], return_counts=True)
            row["scenarios"] = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
        results[name] = row
    return results


def per_frame(scored: tuple[Truth, dict[str, dict]], scenes: np.ndarray, groups: dict, split: str) -> dict:
    """The report's per-frame block: each frame's scene, whether it is on the reaction split, the
    subsets' frame indices (all but the whole split, which is every frame) and each method's
    ``frame_values.FIELDS``."""
    t, values = scored
    return {
        "scene": [int(s) for s in scenes],
        "reaction_split": [int(r) for r in t.reaction],
        "subsets": {name: [int(i) for i in idx] for name, idx in groups.items() if name != split},
        "methods": {m: pack(frame_record(v, t)) for m, v in values.items()},
    }


def dumps(obj, indent: int = 1, level: int = 0) -> str:
    """JSON as ``json.dumps(obj, indent=indent)``, but each list of plain values on one line:
    the per-frame lists would otherwise take a line per number."""
    pad, inner = " " * indent * level, " " * indent * (level + 1)
    if isinstance(obj, dict) and obj:
        items = [f"{inner}{json.dumps(str(k))}: {dumps(v, indent, level + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(obj, list | tuple) and any(isinstance(v, dict | list | tuple) for v in obj):
        return "[\n" + ",\n".join(inner + dumps(v, indent, level + 1) for v in obj) + f"\n{pad}]"
    return json.dumps(obj, separators=(",", ":")) if isinstance(obj, list | tuple) else json.dumps(obj)


def odometry_errors(motion: np.ndarray, labels: dict) -> dict | None:
    """How far the odometry's ego motion [N, 2] (NaN: not estimated) is from the ego's own track:
    arc length in m, yaw change in rad, as median, mean and 90th percentile; None if it never ran."""
    seen = ~np.isnan(motion[:, 0])
    if not seen.any():
        return None
    err = np.abs(motion[seen] - motion_target(torch.from_numpy(labels["ego_history"][seen])).numpy())

    def stats(e: np.ndarray) -> dict:
        return {"median": float(np.median(e)), "mean": float(e.mean()), "p90": float(np.percentile(e, 90))}

    return {"frames": int(seen.sum()), "arc_m": stats(err[:, 0]), "yaw_rad": stats(err[:, 1])}


def load_planner(path: str, branch: str = "vision") -> tuple[torch.nn.Module, dict]:
    """A planner checkpoint as it is, or a stage-2 (DiMA) one as the planner of ``branch``."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state.get("arch") != "dima":
        return model_from_state(state), state
    from model.dima.checkpoint import load_dima  # the MLLM's dependencies, only for DiMA

    model, _, state = load_dima(path)
    return BranchPlanner(model, Branch(branch)), state


def headline_name(results: dict) -> tuple[str, list[str]]:
    """The headline subset (the split less zero-shot where it has zero-shot frames, DESIGN §5) and
    the zero-shot subsets reported beside it."""
    split = next(iter(results))
    beside = [tag for tag in ZERO_SHOT if tag in results]
    return (f"{split} less zero-shot" if f"{split} less zero-shot" in results else split), beside


def markdown(results: dict, title: str, paired: str = "") -> str:
    """The headline (with intervals, where the results hold them) and the reaction split, then
    both protocols' tables on every subset; ``paired`` is a block of ``paired_lines``."""
    parts = [f"# {title}\n"]
    split = next(iter(results))
    headline, beside = headline_name(results)
    methods = list(results[split]["standard"])
    if any("intervals" in results[s] for s in (headline, *beside)):
        rows = {m: {s: {k: results[s].get(k, {}).get(m) for k in ("intervals", "reaction")}
                    for s in (headline, *beside)} for m in methods}  # fmt: skip
        samples = {s: results[s]["samples"] for s in (headline, *beside)}
        parts.append(f"\n## Headline: {headline}, {', '.join(beside) or 'no zero-shot split'} beside it\n\n"
                     "Standardized L2 and exact collision, 95% intervals over scenes:\n\n")  # fmt: skip
        parts.append(headline_table(rows, headline, beside, samples))
        if mix := results[headline].get("scenarios"):
            parts.append(f"\nScenario mix of {headline}: {scenario_mix(mix)}\n")
    if paired:
        parts.append(f"\nL2 Ave_all against {CV} on {headline} (relative change, 95% interval):\n\n{paired}")
    reaction_subsets = list(dict.fromkeys([split, headline]))
    if all("reaction" in results[s] for s in reaction_subsets):
        rows = {m: {s: results[s]["reaction"][m] for s in reaction_subsets} for m in methods}
        parts.append(
            "\nReaction split (the expert's 3 s distance at least 1 m shorter than constant "
            "velocity's): share (%) of plans that shorten as much, 95% interval over scenes:\n\n"
        )
        parts.append(reaction_table(rows, reaction_subsets))
    for name, row in results.items():
        for protocol in PROTOCOLS:
            parts.append(f"\n## {name} ({row['samples']} samples), {protocol} protocol\n\n")
            parts.append(metric_table(row[protocol], protocol))
    return "".join(parts)


def perception_text(p: dict) -> str:
    """The perception meter's summary as a few lines; n/a where nothing was predicted."""

    def f(v) -> str:
        return "n/a" if v is None else f"{v:.2f}"

    ci = p.get("intervals", {})

    def fi(v, name: str, score: str) -> str:  # the score and its 95% interval over scenes
        span = ci.get(name, {}).get(score)
        return f(v) if v is None or span is None else f"{v:.2f} [{span[0]:.2f}, {span[1]:.2f}]"

    chamfer = "n/a" if p["map_chamfer_m"] is None else f"{p['map_chamfer_m']:.2f} m"
    agents = [fi(p["agent_precision"], "agents", "precision"), fi(p["agent_recall"], "agents", "recall")]
    text = (f"\nPerception heads (score >= 0.3): agents precision {agents[0]}, recall {agents[1]} "
            f"(within 2 m, same class; 95% over scenes); map Chamfer {chamfer}, recall "
            f"{f(p['map_recall'])} (within 1.5 m)\n")  # fmt: skip
    if per := p.get("per_class"):
        text += ("\n| Agent class | Precision [95% over scenes] | Recall | Detections | Labelled |\n"
                 "|---|---:|---:|---:|---:|\n")  # fmt: skip
        for name, c in per.items():
            cells = [fi(c["precision"], name, "precision"), fi(c["recall"], name, "recall")]
            text += f"| {name} | {' | '.join(cells)} | {c['detections']} | {c['agents']} |\n"
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a planner's checkpoint.pt")
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--split", default="val")
    p.add_argument("--ad-mlp", help="an AD-MLP checkpoint to report beside the planner")
    p.add_argument("--blank-cameras", action="store_true", help="feed black images to the planner")
    p.add_argument("--batch-size", type=int, default=16, help="scenes streamed together")
    p.add_argument("--branch", choices=[b.value for b in Branch], default=Branch.VISION.value,
                   help="a stage-2 (DiMA) checkpoint: the branch whose plan is scored")  # fmt: skip
    p.add_argument("--read-status", metavar="READER",
                   help="a motion reader's checkpoint: a status planner plans on what it reads")  # fmt: skip
    p.add_argument("--read-accel", action="store_true", help="with --read-status: readings' difference")
    p.add_argument("--json", help="write the results here")
    p.add_argument("--markdown", help="write the tables here (they are printed either way)")
    args = p.parse_args(argv)

    for path in (args.checkpoint, args.ad_mlp):
        if path and not Path(path).is_file():
            print(f"no checkpoint at {path}", file=sys.stderr)
            return 2
    try:
        reader = WorldReader(args.data, args.split)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    try:
        model, state = load_planner(args.checkpoint, args.branch)
    except ValueError as err:  # a branch the checkpoint cannot plan with
        print(f"{args.checkpoint}: {err}", file=sys.stderr)
        return 2
    if not isinstance(model, Planner | BranchPlanner):
        print(f"{args.checkpoint} is not a planner (pass AD-MLP as --ad-mlp)", file=sys.stderr)
        return 2
    if args.read_status:
        try:
            model = ReadStatusPlanner(model, load_reader(args.read_status), accel=args.read_accel)
        except (FileNotFoundError, ValueError) as err:
            print(f"--read-status: {err}", file=sys.stderr)
            return 2
    labels = load_labels(reader)
    name = model.cfg.name + (" (blank cameras)" if args.blank_cameras else "")
    predictions = {CV: constant_velocity(labels["ego_history"], labels["ego_status"])}
    if args.ad_mlp:
        baseline, _ = load_model(args.ad_mlp)
        if not isinstance(baseline, ADMLP):
            print(f"{args.ad_mlp} is not an AD-MLP checkpoint", file=sys.stderr)
            return 2
        predictions["AD-MLP"] = predict_ad_mlp(baseline, labels)
    meter = PerceptionMeter()
    motion = np.full((len(reader), 2), np.nan, np.float32)
    predictions[name] = predict_planner(
        model, reader, labels, args.batch_size, args.blank_cameras, meter, motion
    )
    groups = subsets(reader, args.split)
    scenes = np.array([m["scene"] for m in reader.meta])
    scenarios = np.array([m["scenario"] for m in reader.meta])
    scored = score(predictions, labels)
    results = evaluate(predictions, labels, groups, scenes, scenarios, scored)
    frames = per_frame(scored, scenes, groups, args.split)
    perception = meter.summary()
    report = {
        "model": model.cfg.name, "checkpoint": str(args.checkpoint), "step": state.get("step"),
        "read_status": args.read_status and {"reader": args.read_status, "accel": args.read_accel},
        "split": args.split, "blank_cameras": args.blank_cameras, "image_size": list(reader.image_size),
        "results": results, "perception": perception, "odometry": odometry_errors(motion, labels),
        "per_frame": frames,
    }  # fmt: skip
    headline, _ = headline_name(results)
    records = {m: unpack(r) for m, r in frames["methods"].items()}
    paired = paired_lines(records, scenes, groups[headline], CV)
    text = markdown(results, f"{name}, {args.split} split, step {state.get('step')}", paired)
    text += perception_text(perception)
    if (odo := report["odometry"]) is not None:
        text += (f"Odometry ({odo['frames']} frames with a previous one): arc error median "
                 f"{odo['arc_m']['median']:.2f} m, 90th percentile {odo['arc_m']['p90']:.2f} m; "
                 f"yaw error median {odo['yaw_rad']['median']:.3f} rad\n")  # fmt: skip
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text)
    if args.json:
        Path(args.json).write_text(dumps(report) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
