"""Where a planner's error lies, by the world's scenario: ``python -m model.scenarios --eval
RUN/eval.json --data DIR``.

Each scene of the world plays one scenario (cruise, follow, lead braking, ...; DESIGN §3), and the
headline split mixes them. This table splits every method of a ``model.evaluate`` report by
scenario: standardized L2 Ave_all (m) and exact collision Ave_all (%), each with a 95% interval
over the scenario's scenes. A scenario where constant velocity is near zero and a planner is not
(cruise) says the planner misreads its own speed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.bootstrap import mean_terms, ratio_bootstrap
from model.frame_values import unpack
from model.world.reader import WorldReader


def by_scenario(report: dict, scenario: np.ndarray) -> dict:
    """{scenario: {"frames", method: {"l2": (mean, low, high), "col": (mean, low, high) in %}}}."""
    frames = report["per_frame"]
    scenes = np.asarray(frames["scene"])
    if len(scenario) != len(scenes):
        raise ValueError(f"the report scores {len(scenes)} frames, the split has {len(scenario)}")
    methods = {name: unpack(rec) for name, rec in frames["methods"].items()}
    out = {}
    for name in [*sorted(set(scenario)), "all"]:
        idx = np.flatnonzero(scenario == name) if name != "all" else np.arange(len(scenes))
        row: dict = {"frames": int(len(idx))}
        for method, rec in methods.items():
            l2 = ratio_bootstrap(*mean_terms(rec["l2"][idx]), scenes[idx])
            col = ratio_bootstrap(rec["exact_hits"][idx], rec["exact_steps"][idx], scenes[idx])
            row[method] = {"l2": l2, "col": tuple(100.0 * v for v in col)}
        out[name] = row
    return out


def markdown(table: dict) -> str:
    methods = [k for k in table["all"] if k != "frames"]
    head = ["scenario", "frames"] + [f"{m}: L2 Ave_all (m) / exact col. (%)" for m in methods]
    lines = ["| " + " | ".join(head) + " |", "|---|---:" + "|---" * len(methods) + "|"]

    def cell(v: tuple[float, float, float]) -> str:
        return f"{v[0]:.2f} [{v[1]:.2f}, {v[2]:.2f}]"

    for name, row in table.items():
        cells = [f"{cell(row[m]['l2'])} / {cell(row[m]['col'])}" for m in methods]
        lines.append(f"| {name} | {row['frames']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.scenarios", description=__doc__.split("\n")[0])
    p.add_argument("--eval", required=True, type=Path, help="a model.evaluate report (eval.json)")
    p.add_argument("--data", required=True, help="the dataset folder it was scored on")
    p.add_argument("--markdown", type=Path)
    args = p.parse_args(argv)
    try:
        report = json.loads(args.eval.read_text())
        reader = WorldReader(args.data, report["split"])
        table = by_scenario(report, np.array([m["scenario"] for m in reader.meta]))
    except (FileNotFoundError, KeyError, ValueError) as err:
        print(f"scenarios: {err!r} (needs a model.evaluate report with per-frame values and its split)",
              file=sys.stderr)  # fmt: skip
        return 2
    text = markdown(table)
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
