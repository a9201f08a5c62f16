"""Paired comparison of two evaluations on the same frames (DESIGN §5): ``python -m model.compare
--base CONTROL/eval.json --model DIMA/eval.json [--markdown out.md] [--json out.json]``.

For the headline split (val less zero-shot), the zero-shot split beside it and the whole split:
L2 Ave_all (standardized), the exact and VAD collision rates, each as the model's relative change
against the base with a 95% interval resampling scenes (both methods on the same draw, so that
the scenes they share cancel out); and on the reaction split, the share of plans that slow with
the expert, with how often each plan slows where the expert does not. A change whose interval
holds zero is marked as no claim. Each report names one method: its model (not the baselines).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.bootstrap import paired_mean, paired_rate, paired_ratio
from model.evaluate import headline_name
from model.frame_values import unpack


def model_record(report: dict, name: str | None = None) -> tuple[str, dict[str, np.ndarray]]:
    """(method name, its per-frame values): the report's own model unless ``name`` says otherwise."""
    methods = report["per_frame"]["methods"]
    name = name or next(m for m in methods if m.startswith(report["model"]))
    return name, unpack(methods[name])


def shares(reacts_a, reacts_b, on: np.ndarray, scenes: np.ndarray) -> dict:
    """The share of frames ``on`` [n] where each plan shortens, and b's relative change."""
    ones = np.ones(len(on))
    return paired_ratio((reacts_a[on], ones), (reacts_b[on], ones), scenes[on]) | {"frames": int(len(on))}


def compare(base: dict, model: dict, base_name: str | None = None, model_name: str | None = None) -> dict:
    """{subset: {"l2", "exact", "vad": paired_ratio dicts, "reaction", "false_slowing": shares}}."""
    fb, fm = base["per_frame"], model["per_frame"]
    if fb["scene"] != fm["scene"]:
        raise ValueError("the two reports score different frames")
    scenes = np.asarray(fb["scene"])
    reaction = np.asarray(fb["reaction_split"], bool)
    a_name, a = model_record(base, base_name)
    b_name, b = model_record(model, model_name)
    split = base["split"]
    headline, beside = headline_name(base["results"])
    out = {"base": a_name, "model": b_name}
    for subset in dict.fromkeys([headline, *beside, split]):
        idx = np.arange(len(scenes)) if subset == split else np.asarray(fb["subsets"][subset])
        row = {"frames": int(len(idx)), "l2": paired_mean(a["l2"][idx], b["l2"][idx], scenes[idx])}
        for c in ("exact", "vad"):
            hits = (a[f"{c}_hits"][idx], a[f"{c}_steps"][idx], b[f"{c}_hits"][idx], b[f"{c}_steps"][idx])
            row[c] = paired_rate(*hits, scenes[idx])
        slow, steady = idx[reaction[idx]], idx[~reaction[idx]]
        if len(slow):
            row["reaction"] = shares(a["reacts"], b["reacts"], slow, scenes)
        row["false_slowing"] = shares(a["reacts"], b["reacts"], steady, scenes)
        out[subset] = row
    return out


def verdict(d: dict) -> str:
    low, high = d["low"], d["high"]
    if np.isnan(low) or np.isnan(high):
        return "n/a"
    return "no claim (holds 0)" if low <= 0 <= high else ("lower" if high < 0 else "higher")


def markdown(c: dict) -> str:
    lines = [f"{c['model']} against {c['base']}: relative change, 95% interval over scenes\n",
             "| Subset | Frames | L2 Ave_all (m) | Exact col. (%) | VAD col. (%) | Slows with the expert (%) "
             "| Slows when it should not (%) |", "|---|---:|---|---|---|---|---|"]  # fmt: skip

    def cell(d: dict | None, scale: float = 1.0, digits: int = 2) -> str:
        if d is None:
            return "n/a"
        return (f"{d['a'] * scale:.{digits}f} -> {d['b'] * scale:.{digits}f}, {d['rel']:+.0f}% "
                f"[{d['low']:+.0f}, {d['high']:+.0f}] {verdict(d)}")  # fmt: skip

    for subset, row in c.items():
        if not isinstance(row, dict):
            continue
        r = row.get("reaction")
        lines.append(f"| {subset} | {row['frames']} | {cell(row['l2'])} | {cell(row['exact'], 100)} | "
                     f"{cell(row['vad'], 100)} | {cell(r, 100, 1)} (n={r['frames'] if r else 0}) | "
                     f"{cell(row['false_slowing'], 100, 1)} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.compare", description=__doc__.split("\n")[0])
    p.add_argument("--base", required=True, help="the control's eval.json (model.evaluate)")
    p.add_argument("--model", required=True, help="the model's eval.json, on the same split")
    p.add_argument("--base-method", help="the base report's method to compare (default: its model)")
    p.add_argument("--model-method", help="the model report's method (default: its model)")
    p.add_argument("--markdown", type=Path)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    try:
        base, model = (json.loads(Path(f).read_text()) for f in (args.base, args.model))
        c = compare(base, model, args.base_method, args.model_method)
    except (FileNotFoundError, KeyError, StopIteration, ValueError) as err:
        print(f"cannot compare: {err!r} (both must be model.evaluate reports with per-frame values)",
              file=sys.stderr)  # fmt: skip
        return 2
    text = markdown(c)
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if args.json:
        args.json.write_text(json.dumps(c, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
