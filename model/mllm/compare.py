"""Two MLLMs' VQA reports compared pair by pair: ``python -m model.mllm.compare --base A.json
--model B.json [--markdown]`` (reports of ``model.evaluate_vqa`` over the same frames).

On the closed perception and prediction pairs (where issue 13 asks the scene to matter), it gives
each model's seeing accuracy and gain over its own blind self, and B minus A for both, each with a
95% interval over scenes from the same resampled scenes (``model.bootstrap``); then, per template,
both models' seeing and blind accuracy. Exit 2 for a report without per-pair results (written
before ``closed`` was added) or two reports over different pairs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.bootstrap import scene_bootstrap
from model.evaluate_vqa import SCENE_CATEGORIES


class Mismatch(ValueError):
    """Reports that cannot be compared; the message is for the user."""


def columns(report: dict, name: str) -> dict[str, np.ndarray]:
    if "closed" not in report:
        raise Mismatch(f"{name} holds no per-pair results: evaluate it again with model.evaluate_vqa")
    return {k: np.asarray(v) for k, v in report["closed"].items()}


def compare(base: dict, model: dict) -> dict:
    """Figures in points: per model, seeing accuracy and gain over blind (mean, low, high); the
    paired differences B - A; and per template both models' seeing and blind accuracy."""
    a, b = columns(base, "--base"), columns(model, "--model")
    if (
        a["frame"].shape != b["frame"].shape
        or (a["frame"] != b["frame"]).any()
        or (a["template"] != b["template"]).any()
    ):
        raise Mismatch("the two reports are over different QA pairs (another split or --every?)")
    ks = np.isin(a["category"], SCENE_CATEGORIES)
    scenes = a["scene"][ks]

    def interval(values: np.ndarray) -> dict:
        mean, lo, hi = scene_bootstrap(values[ks].astype(float), scenes)
        return {"mean": 100 * mean, "low": 100 * lo, "high": 100 * hi}

    out = {"pairs": int(ks.sum()), "templates": {}}
    for key, c in (("base", a), ("model", b)):
        out[key] = {"seeing": interval(c["mllm"]), "gain_over_blind": interval(c["mllm"] - c["blind"])}
    out["difference"] = {
        "seeing": interval(b["mllm"] - a["mllm"]),
        "gain_over_blind": interval((b["mllm"] - b["blind"]) - (a["mllm"] - a["blind"])),
    }
    for t in sorted(set(a["template"][ks].tolist())):
        kt = a["template"] == t
        out["templates"][t] = {"pairs": int(kt.sum())} | {
            f"{key}_{m}": 100 * c[m][kt].mean()
            for key, c in (("base", a), ("model", b))
            for m in ("mllm", "blind")
        }
    return out


def markdown(figures: dict, base: str, model: str) -> str:
    f = lambda d: f"{d['mean']:+.1f} [{d['low']:+.1f}, {d['high']:+.1f}]"  # noqa: E731
    g = lambda d: f"{d['mean']:.1f} [{d['low']:.1f}, {d['high']:.1f}]"  # noqa: E731
    rows = [
        f"Closed perception and prediction pairs: {figures['pairs']}; A = {base}, B = {model}",
        "",
        "| | A | B | B - A |",
        "|---|---:|---:|---:|",
        f"| seeing accuracy, % | {g(figures['base']['seeing'])} | {g(figures['model']['seeing'])} | "
        f"{f(figures['difference']['seeing'])} |",
        f"| gain over the blind self, points | {f(figures['base']['gain_over_blind'])} | "
        f"{f(figures['model']['gain_over_blind'])} | {f(figures['difference']['gain_over_blind'])} |",
        "",
        "| template | pairs | A seeing / blind | B seeing / blind |",
        "|---|---:|---:|---:|",
    ]
    for t, r in figures["templates"].items():
        rows.append(f"| {t} | {r['pairs']} | {r['base_mllm']:.1f} / {r['base_blind']:.1f} | "
                    f"{r['model_mllm']:.1f} / {r['model_blind']:.1f} |")  # fmt: skip
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.mllm.compare", description=__doc__.split("\n")[0])
    p.add_argument("--base", required=True, help="model.evaluate_vqa --json of A")
    p.add_argument("--model", required=True, help="model.evaluate_vqa --json of B, over the same pairs")
    p.add_argument("--json", help="also write the figures here")
    args = p.parse_args(argv)
    try:
        reports = [json.loads(Path(path).read_text()) for path in (args.base, args.model)]
        figures = compare(*reports)
    except (OSError, json.JSONDecodeError, Mismatch) as err:
        print(f"python -m model.mllm.compare: error: {err}", file=sys.stderr)
        return 2
    print(markdown(figures, args.base, args.model))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
