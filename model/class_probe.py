"""Is a class missing from the agent head, or only from its decoding? ``python -m model.class_probe
--checkpoint CKPT --data data/world [--split val]``.

Today's decoding (``model.postprocess``) gives each query one class, its argmax, kept at a score of
0.3. A head that scores a pedestrian 0.2 beside a 0.25 for car reads as "no pedestrians" there,
though the information is in its logits. This probe decodes every class on its own instead (a query
is a class-c detection when its class-c sigmoid clears the threshold, whatever the other classes
score) and sweeps the threshold: per class, precision and recall within 2 m (greedy, best score
first, as ``model.perception_metrics``). A class whose recall stays near zero at every threshold is
not in the head (the encoder, or the head's training, loses it); one that reaches 0.5 recall at a
usable precision is there, and its decoding hides it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.world.classes import AGENT_CLASSES

THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.5)


class ClassProbe:
    """A meter for ``model.evaluate.predict_planner``: counts, per class and threshold, the
    one-class-at-a-time detections, their hits and the labelled agents."""

    def __init__(self, thresholds: tuple[float, ...] = THRESHOLDS, radius: float = 2.0):
        self.thresholds, self.radius = thresholds, radius
        shape = (len(thresholds), len(AGENT_CLASSES))  # [T, C]
        self.hits, self.dets = np.zeros(shape, np.int64), np.zeros(shape, np.int64)
        self.gts = np.zeros(len(AGENT_CLASSES), np.int64)

    def add(self, out: dict[str, np.ndarray], labels: dict[str, np.ndarray]) -> None:
        """One frame: ``out`` agent_logits [Q, C] and agent_boxes [Q, 8]; ``labels`` its labels."""
        prob = 1 / (1 + np.exp(-out["agent_logits"]))  # [Q, C]
        xy = out["agent_boxes"][:, :2]  # [Q, 2]
        m = labels["agent_mask"].astype(bool)
        gt_xy, gt_cls = labels["agent_boxes"][m][:, :2], labels["agent_cls"][m].astype(np.int64)
        np.add.at(self.gts, gt_cls, 1)
        # [Q, G] query-to-agent distances, once for every class and threshold
        dist = np.linalg.norm(xy[:, None] - gt_xy[None], axis=-1)
        for c in range(len(AGENT_CLASSES)):
            same = gt_cls == c
            order = np.argsort(-prob[:, c])
            for t, threshold in enumerate(self.thresholds):
                free = same.copy()
                for q in order:
                    if prob[q, c] < threshold:
                        break
                    self.dets[t, c] += 1
                    ok = free & (dist[q] <= self.radius)
                    if ok.any():
                        free[np.flatnonzero(ok)[np.argmin(dist[q][ok])]] = False
                        self.hits[t, c] += 1

    def summary(self) -> dict:
        """{class: [{"threshold", "precision", "recall", "detections"}, ...], "agents": {class: n}};
        None where a ratio is undefined."""
        ratio = lambda a, b: float(a / b) if b else None  # noqa: E731
        out: dict = {"agents": {n: int(g) for n, g in zip(AGENT_CLASSES, self.gts, strict=True)}}
        for c, name in enumerate(AGENT_CLASSES):
            out[name] = [{"threshold": th, "precision": ratio(self.hits[t, c], self.dets[t, c]),
                          "recall": ratio(self.hits[t, c], self.gts[c]), "detections": int(self.dets[t, c])}
                         for t, th in enumerate(self.thresholds)]  # fmt: skip
        return out


def table(summary: dict) -> str:
    """Markdown: a row per class, a precision / recall cell per threshold."""
    ths = [r["threshold"] for r in summary[AGENT_CLASSES[0]]]
    head = "| class | agents | " + " | ".join(f"P / R at {t:g}" for t in ths) + " |"
    rows = [head, "|---|---:|" + "---|" * len(ths)]
    num = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    for name in AGENT_CLASSES:
        cells = [f"{num(r['precision'])} / {num(r['recall'])}" for r in summary[name]]
        rows.append(f"| {name} | {summary['agents'][name]} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    from model.evaluate import load_labels, load_planner, predict_planner  # torch: the command only
    from model.world.reader import WorldReader

    p = argparse.ArgumentParser(prog="python -m model.class_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a planner checkpoint (stage 1 or 2)")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--split", default="val")
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    try:
        reader = WorldReader(args.data, args.split)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    model, _ = load_planner(args.checkpoint)
    probe = ClassProbe()
    predict_planner(model, reader, load_labels(reader), meter=probe)
    summary = probe.summary()
    print(f"{model.cfg.name} on {len(reader)} {args.split} frames: each class decoded on its own "
          "(precision / recall within 2 m)")  # fmt: skip
    print(table(summary))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
