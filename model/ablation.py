"""The ablation table (the paper's Table 4, on the world): ``python -m model.ablation --control
runs/tiny_control --row "VQA + LLM planning=runs/dima_tiny_id2" --row ... [--markdown out.md]``.

Each row is a stage-2 run folder (``model.train_dima``) holding its ``eval.json``
(``model.evaluate``) and ``metrics.jsonl``. The table gives, on the headline split and the
zero-shot split beside it, L2 Ave_all and the exact collision rate of each row as its relative
change against the control, with a 95% interval over scenes (``model.compare``), and each row's
budget: steps, batch, and the training time its log holds. Rows must share the control's init,
steps and batches for the comparison to mean anything; the table says when they do not.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from model.compare import compare, verdict


def budget(run: Path) -> dict:
    """Steps, batch size and logged minutes of a run folder (minutes None for a log without times)."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    state = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False, mmap=True)
    args = state.get("args", {})
    seconds = rows[-1].get("elapsed_s") if rows else None
    return {"steps": rows[-1]["step"] if rows else 0, "batch": args.get("batch_size"),
            "init": (args.get("init_from"), args.get("seed"), args.get("lr")),
            "minutes": None if seconds is None else seconds / 60}  # fmt: skip


def ablation(control: Path, rows: list[tuple[str, Path]]) -> dict:
    """{"subsets": [headline, zero-shot...], "rows": [{name, budget, subset: compare row}]} with the
    control as the first row (its own values, no change)."""
    base = json.loads((control / "eval.json").read_text())
    out, ref = {"rows": []}, budget(control)
    for name, run in [("control (stage 1 continued)", control), *rows]:
        c = compare(base, json.loads((run / "eval.json").read_text()))
        subsets = [k for k, v in c.items() if isinstance(v, dict)][:-1]  # less the whole split
        out["subsets"] = subsets
        b = budget(run)
        b["same_budget"] = (b["steps"], b["batch"], b["init"]) == (ref["steps"], ref["batch"], ref["init"])
        out["rows"].append({"name": name, "run": str(run), "budget": b} | {s: c[s] for s in subsets})
    return out


def markdown(t: dict) -> str:
    head = " | ".join(f"{s}: L2 Ave_all (m) | {s}: exact col. (%)" for s in t["subsets"])
    lines = [f"| ID | Row | Steps x batch | Minutes | {head} |",
             "|---|---|---|---:|" + "---|---|" * len(t["subsets"])]  # fmt: skip

    def cell(d: dict, scale: float, first: bool) -> str:
        if first:
            return f"{d['a'] * scale:.2f}"
        return f"{d['b'] * scale:.2f}, {d['rel']:+.0f}% [{d['low']:+.0f}, {d['high']:+.0f}] {verdict(d)}"

    for i, row in enumerate(t["rows"]):
        b = row["budget"]
        steps = f"{b['steps']} x {b['batch']}" + ("" if b["same_budget"] else " (not the control's)")
        minutes = "n/a" if b["minutes"] is None else f"{b['minutes']:.0f}"
        cells = " | ".join(f"{cell(row[s]['l2'], 1, i == 0)} | {cell(row[s]['exact'], 100, i == 0)}"
                           for s in t["subsets"])  # fmt: skip
        lines.append(f"| {i + 1} | {row['name']} | {steps} | {minutes} | {cells} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.ablation", description=__doc__.split("\n")[0])
    p.add_argument("--control", required=True, type=Path, help="the control's run folder")
    p.add_argument("--row", action="append", default=[], metavar="NAME=RUN",
                   help="a row: its name and run folder (repeat, in the table's order)")  # fmt: skip
    p.add_argument("--markdown", type=Path)
    args = p.parse_args(argv)
    rows = []
    for spec in args.row:
        name, sep, run = spec.partition("=")
        if not sep or not name or not run:
            print(f"--row takes NAME=RUN, got {spec!r}", file=sys.stderr)
            return 2
        rows.append((name, Path(run)))
    try:
        text = markdown(ablation(args.control, rows))
    except (FileNotFoundError, KeyError, ValueError) as err:
        print(f"cannot build the table: {err} (each run folder needs eval.json, metrics.jsonl, "
              "checkpoint.pt)", file=sys.stderr)  # fmt: skip
        return 2
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
