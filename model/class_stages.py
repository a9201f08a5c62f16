"""Where in the encoder is an agent's class lost? ``python -m model.class_stages --checkpoint CKPT
--data data/world [--split val] [--frames 1200]``.

For every labelled agent that some view sees, four features: the backbone's at the agent's pixel
(its box centre projected through ``ego2img`` into the first view that holds it), the lifted BEV
at its cell, the encoded BEV (after temporal fusion and the BEV encoder) at its cell, and the
agent token of the query whose centre is nearest it. A class-balanced logistic probe per stage,
fitted on the agents of half the scenes and scored on the other half, says how much of the class
each stage still carries linearly: a drop from one stage to the next is where it is lost.
Frames are read one at a time without their previous frame (the first frame of a stream).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.world.classes import AGENT_CLASSES

STAGES = ("backbone", "lifted BEV", "encoded BEV", "agent token")
NEAR_M = 15.0


def probe(features: dict[str, np.ndarray], labels: np.ndarray, dist: np.ndarray, train: np.ndarray) -> dict:
    """features {stage: [N, C]}, labels [N], dist [N] (m), train bool [N] -> per stage its balanced
    accuracy (all, within NEAR_M) and per-class recall on the held-out agents."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import balanced_accuracy_score, recall_score

    out = {}
    test, near = ~train, dist < NEAR_M
    for stage, x in features.items():
        mu, sd = x[train].mean(0), x[train].std(0) + 1e-6
        x = (x - mu) / sd  # standardised on the fitting half only
        clf = LogisticRegression(max_iter=2000, C=0.5, class_weight="balanced").fit(x[train], labels[train])
        pred = clf.predict(x)
        rec = recall_score(
            labels[test], pred[test], average=None, labels=range(len(AGENT_CLASSES)), zero_division=0
        )
        out[stage] = {
            "balanced_accuracy": float(balanced_accuracy_score(labels[test], pred[test])),
            "balanced_accuracy_near": float(balanced_accuracy_score(labels[test & near], pred[test & near])),
            "recall": {name: float(r) for name, r in zip(AGENT_CLASSES, rec, strict=True)},
        }
    return out


def collect(model, reader, frames: int, batch_size: int = 8):
    """Each visible agent's four features over ``frames`` frames spread over the split ->
    ({stage: [N, C]}, class [N], distance [N] m, scene [N])."""
    import torch
    import torch.nn.functional as F
    from tqdm import tqdm

    from model.projection import to_views

    enc, (nx, ny) = model.encoder, model.cfg.bev_size
    pick = np.linspace(0, len(reader) - 1, min(frames, len(reader))).astype(int)
    keys = ("images", "ego2img", "agent_boxes", "agent_cls", "agent_mask")
    feats: dict[str, list] = {s: [] for s in STAGES}
    cls, dist, scene = [], [], []
    with torch.no_grad():
        for start in tqdm(range(0, len(pick), batch_size), desc="class stages", unit="batch"):
            idx = [int(i) for i in pick[start : start + batch_size]]
            b = reader.batch(idx, keys)
            images = torch.as_tensor(b["images"]).permute(0, 1, 4, 2, 3).contiguous()  # [B, 6, 3, H, W]
            ego2img = torch.as_tensor(b["ego2img"]).float()
            n, hw = images.shape[0], tuple(images.shape[-2:])
            image_feats = enc.backbone(images.flatten(0, 1))  # [B*6, C, h, w]
            lifted = enc.lift(image_feats, ego2img, hw)  # [B, C, nx, ny]
            out = enc(images, ego2img, None, None)
            image_feats = image_feats.unflatten(0, (n, 6))  # [B, 6, C, h, w]
            for i in range(n):
                m = b["agent_mask"][i].astype(bool)
                boxes = torch.as_tensor(b["agent_boxes"][i][m]).float()  # [k, 7]
                if len(boxes) == 0:
                    continue
                pts = torch.cat([boxes[:, :3], torch.ones(len(boxes), 1)], 1)  # box centres [k, 4]
                grid, valid = to_views(ego2img[i : i + 1], pts, hw)  # [1, 6, k, 2], [1, 6, k]
                ix = ((boxes[:, 0] / 60 + 0.5) * nx).long().clamp(0, nx - 1)
                iy = ((boxes[:, 1] / 30 + 0.5) * ny).long().clamp(0, ny - 1)
                nearest = torch.cdist(boxes[:, :2], out["agent_boxes"][i, :, :2]).argmin(1)  # [k]
                for j in torch.nonzero(valid[0].any(0)).flatten().tolist():
                    cam = int(torch.nonzero(valid[0, :, j])[0])
                    at = grid[0, cam, j].view(1, 1, 1, 2)
                    feats["backbone"].append(
                        F.grid_sample(image_feats[i, cam : cam + 1], at, align_corners=False).flatten()
                    )
                    feats["lifted BEV"].append(lifted[i, :, ix[j], iy[j]])
                    feats["encoded BEV"].append(out["bev"][i, :, ix[j], iy[j]])
                    feats["agent token"].append(out["agent_tokens"][i, nearest[j]])
                    cls.append(int(b["agent_cls"][i][m][j]))
                    dist.append(float(boxes[j, :2].norm()))
                    scene.append(int(reader.meta[idx[i]]["scene"]))
    stacked = {s: torch.stack(v).numpy() for s, v in feats.items()}
    return stacked, np.array(cls), np.array(dist), np.array(scene)


def table(result: dict) -> str:
    head = "| stage | balanced acc. | within 15 m | " + " | ".join(AGENT_CLASSES) + " |"
    rows = [head, "|---|---:|---:|" + "---:|" * len(AGENT_CLASSES)]
    for stage, r in result.items():
        recalls = " | ".join(f"{r['recall'][c]:.2f}" for c in AGENT_CLASSES)
        rows.append(
            f"| {stage} | {r['balanced_accuracy']:.2f} | {r['balanced_accuracy_near']:.2f} | {recalls} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.class_stages", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a planner checkpoint (stage 1 or 2)")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--split", default="val")
    p.add_argument("--frames", type=int, default=1200, help="frames read, spread over the split")
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    if args.frames < 2:
        print("--frames must be at least 2", file=sys.stderr)
        return 2
    from model.evaluate import load_planner  # torch: the command only
    from model.world.reader import WorldReader

    try:
        reader = WorldReader(args.data, args.split)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    model, _ = load_planner(args.checkpoint)
    model.eval()
    features, cls, dist, scene = collect(model, reader, args.frames)
    train = np.isin(scene, np.unique(scene)[::2])  # every other scene fits the probes, the rest score them
    if train.all() or not train.any() or len(np.unique(cls[train])) < 2:
        print("too few scenes or classes to fit and score the probes: read more --frames", file=sys.stderr)
        return 2
    result = probe(features, cls, dist, train)
    fit, scored = int(train.sum()), int((~train).sum())
    scenes = len(np.unique(scene))
    print(f"{model.cfg.name}: class probes of {len(cls)} agents in {scenes} {args.split} scenes "
          f"({fit} fit, {scored} scored; balanced accuracy, per-class recall)")  # fmt: skip
    print(table(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
