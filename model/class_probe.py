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

A second table asks the question before that one: is any query there at all? Per class and
distance band, the share of labelled agents with some query (whatever its scores) within 2 m, and
with a query within 2 m that scores the agent's own class at 0.1 and at 0.3. A class the queries
do not go near is lost to localisation, not to classification.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.world.classes import AGENT_CLASSES

THRESHOLDS = (0.05, 0.1, 0.2, 0.3, 0.5)
BANDS_M = ((0.0, 10.0), (10.0, 20.0), (20.0, float("inf")))  # the agent's distance from the ego
OWN = (0.1, 0.3)  # own-class scores the localisation table counts


class ClassProbe:
    """A meter for ``model.evaluate.predict_planner``: counts, per class and threshold, the
    one-class-at-a-time detections, their hits and the labelled agents."""

    def __init__(self, thresholds: tuple[float, ...] = THRESHOLDS, radius: float = 2.0):
        self.thresholds, self.radius = thresholds, radius
        shape = (len(thresholds), len(AGENT_CLASSES))  # [T, C]
        self.hits, self.dets = np.zeros(shape, np.int64), np.zeros(shape, np.int64)
        self.gts = np.zeros(len(AGENT_CLASSES), np.int64)
        # per class and band: agents, with a query near, with a near query scoring its class at OWN[i]
        self.band = np.zeros((len(AGENT_CLASSES), len(BANDS_M), 2 + len(OWN)), np.int64)

    def add(
        self, out: dict[str, np.ndarray], labels: dict[str, np.ndarray], scene: int | None = None
    ) -> None:
        """One frame: ``out`` agent_logits [Q, C] and agent_boxes [Q, 8]; ``labels`` its labels;
        ``scene`` is the meters' common signature (``evaluate.predict_planner``), unused here."""
        prob = 1 / (1 + np.exp(-out["agent_logits"]))  # [Q, C]
        xy = out["agent_boxes"][:, :2]  # [Q, 2]
        m = labels["agent_mask"].astype(bool)
        gt_xy, gt_cls = labels["agent_boxes"][m][:, :2], labels["agent_cls"][m].astype(np.int64)
        np.add.at(self.gts, gt_cls, 1)
        # [Q, G] query-to-agent distances, once for every class and threshold
        dist = np.linalg.norm(xy[:, None] - gt_xy[None], axis=-1)
        ranges = np.linalg.norm(gt_xy, axis=-1)
        for g, (c, r) in enumerate(zip(gt_cls, ranges, strict=True)):
            near = dist[:, g] <= self.radius  # [Q]
            own = prob[near, c].max(initial=0.0)
            band = next(i for i, (lo, hi) in enumerate(BANDS_M) if lo <= r < hi)
            self.band[c, band] += [1, near.any(), *(own >= t for t in OWN)]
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

    def _band(self, c: int, i: int, ratio) -> dict:
        lo, hi = BANDS_M[i]
        n, near, *own = self.band[c, i]
        row = {
            "band_m": [lo, None if hi == float("inf") else hi],
            "agents": int(n),
            "query_near": ratio(near, n),
        }
        return row | {f"own_at_{t:g}": ratio(k, n) for t, k in zip(OWN, own, strict=True)}

    def summary(self) -> dict:
        """{class: [{"threshold", "precision", "recall", "detections"}, ...], "agents": {class: n}};
        None where a ratio is undefined."""
        ratio = lambda a, b: float(a / b) if b else None  # noqa: E731
        out: dict = {"agents": {n: int(g) for n, g in zip(AGENT_CLASSES, self.gts, strict=True)}}
        for c, name in enumerate(AGENT_CLASSES):
            out[name] = [{"threshold": th, "precision": ratio(self.hits[t, c], self.dets[t, c]),
                          "recall": ratio(self.hits[t, c], self.gts[c]), "detections": int(self.dets[t, c])}
                         for t, th in enumerate(self.thresholds)]  # fmt: skip
        out["localisation"] = {name: [self._band(c, i, ratio) for i in range(len(BANDS_M))]
                               for c, name in enumerate(AGENT_CLASSES)}  # fmt: skip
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


def localisation_table(summary: dict) -> str:
    """Markdown: a row per class, a cell per distance band (agents: near / own at 0.1 / own at 0.3)."""
    num = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    bands = [b["band_m"] for b in summary["localisation"][AGENT_CLASSES[0]]]
    heads = [f"{lo:g}+ m" if hi is None else f"{lo:g}-{hi:g} m" for lo, hi in bands]
    rows = ["| class | " + " | ".join(heads) + " |", "|---|" + "---|" * len(bands)]
    for name in AGENT_CLASSES:
        cells = []
        for b in summary["localisation"][name]:
            shares = [b["query_near"]] + [b[f"own_at_{t:g}"] for t in OWN]
            cells.append(f"{b['agents']}: " + " / ".join(num(v) for v in shares))
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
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
    print(f"\nIs a query there? Per distance band, agents: the share with a query within 2 m / with one "
          f"scoring its own class at {' / '.join(f'{t:g}' for t in OWN)}")  # fmt: skip
    print(localisation_table(summary))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
