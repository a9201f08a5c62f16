"""The results tables of README.md and docs/results.md, generated from the shipped evaluation
JSON files, never typed: ``python -m model.results [--artifacts artifacts] [--headline]
[--write FILE]``.

Reads ``<artifacts>/<model>/eval.json`` and ``eval_blank.json`` (written by ``model.evaluate``),
prints the tables, and with ``--write`` replaces the block between the two RESULTS markers of
the given file. ``--check`` exits 1 when that block is stale. The full tables (both protocols
and the tagged splits) go to docs/results.md; ``--headline`` gives the README's view, the
standardized protocol and the tagged splits (the zero-shot one beside the headline, DESIGN §5).
Each view has its own BEGIN marker, naming the command that writes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from model.evaluate import CV
from model.metrics import PROTOCOLS, metric_table

BEGIN = "<!-- RESULTS:BEGIN (python -m model.results --write docs/results.md) -->"  # the full tables
HEADLINE_BEGIN = "<!-- RESULTS:BEGIN (python -m model.results --headline --write README.md) -->"
END = "<!-- RESULTS:END -->"
EVAL_FILES = ("eval.json", "eval_blank.json")
VQA_FILE = "eval_vqa.json"  # model.evaluate_vqa's report of an MLLM


def load_reports(artifacts: Path) -> list[dict]:
    """Every evaluation report under ``artifacts``, in a stable order (folder, then file)."""
    reports = []
    for folder in sorted(p for p in artifacts.iterdir() if p.is_dir()):
        for name in EVAL_FILES:
            if (folder / name).is_file():
                reports.append(json.loads((folder / name).read_text()) | {"_file": f"{folder.name}/{name}"})
    return reports


def merged_rows(reports: list[dict], subset: str, protocol: str) -> dict[str, dict]:
    """One row per method over all reports: the baselines once (they are the same in every
    report of a split), then each model as evaluated."""
    rows: dict[str, dict] = {}
    for report in reports:
        row = report["results"].get(subset)
        if row is None:
            continue
        for method, metrics in row[protocol].items():
            rows.setdefault(method, metrics)
    baselines = [m for m in (CV, "AD-MLP") if m in rows]
    return {m: rows[m] for m in baselines} | {m: v for m, v in rows.items() if m not in baselines}


def subset_table(reports: list[dict], subsets: list[str]) -> str:
    """L2 Ave_all and collision Ave_all (standardized) per subset: the paper's Table 3 view."""
    head = "| Method | " + " | ".join(f"{s} L2 / Col. (n={n})" for s, n in subsets) + " |"
    lines = [head, "|---" + "|---:" * len(subsets) + "|"]
    per = {s: merged_rows(reports, s, "standard") for s, _ in subsets}
    for method in per[subsets[0][0]]:
        cells = []
        for s, _ in subsets:
            m = per[s].get(method)
            cells.append("n/a" if m is None else f"{m['L2_all']:.2f} / {m['col_all']:.2f}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render(artifacts: Path, headline: bool = False) -> str:
    """The tables; ``headline`` leaves out the VAD protocol's."""
    reports = load_reports(artifacts)
    if not reports:
        raise FileNotFoundError(f"no {' or '.join(EVAL_FILES)} under {artifacts}/*/")
    split = reports[0]["split"]
    first = reports[0]["results"]
    parts = [f"Split `{split}` ({first[split]['samples']} samples); from "
             + ", ".join(f"`artifacts/{r['_file']}`" for r in reports) + ".\n"]  # fmt: skip
    for protocol in reversed(PROTOCOLS):  # the standardized protocol first: it is the bar
        if headline and protocol != "standard":
            continue
        parts.append(f"\n{split}, {protocol} protocol:\n\n")
        parts.append(metric_table(merged_rows(reports, split, protocol), protocol))
    subsets = [(s, row["samples"]) for s, row in first.items() if s != split]
    if subsets:
        parts.append(f"\nTargeted and long-tail splits (and {split} less the zero-shot ones, where it has "
                     "them), standardized L2 Ave_all (m) / Col. Ave_all (%):\n\n")  # fmt: skip
        parts.append(subset_table(reports, subsets))
    for path in sorted(artifacts.glob(f"*/{VQA_FILE}")):  # the MLLMs: VQA and their planning head
        from model.mllm.report import vqa_section  # only where an MLLM has been evaluated

        source = f"artifacts/{path.parent.name}/{VQA_FILE}"
        parts.append("\nMLLM, VQA: " + vqa_section(json.loads(path.read_text()), source, headline))
    return "".join(parts)


def replace_block(text: str, block: str, begin: str = BEGIN) -> str:
    if begin not in text or END not in text:
        raise ValueError(f"the file has no {begin} ... {END} block")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{begin}\n{block}{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.results", description=__doc__.split("\n")[0])
    p.add_argument("--artifacts", default="artifacts", type=Path)
    p.add_argument("--write", type=Path, help="replace the RESULTS block of this file")
    p.add_argument("--check", type=Path, help="exit 1 if this file's RESULTS block is stale")
    p.add_argument("--headline", action="store_true", help="the README's view: no VAD-protocol table")
    args = p.parse_args(argv)
    begin = HEADLINE_BEGIN if args.headline else BEGIN
    try:
        block = render(args.artifacts, headline=args.headline)
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    print(block)
    for path, write in ((args.write, True), (args.check, False)):
        if path is None:
            continue
        text = path.read_text()
        try:
            new = replace_block(text, block, begin)
        except ValueError as err:
            print(f"{path}: {err}", file=sys.stderr)
            return 2
        if write:
            path.write_text(new)
        elif new != text:
            flag = " --headline" if args.headline else ""
            print(f"{path}: the results block is stale; run python -m model.results{flag} --write {path}",
                  file=sys.stderr)  # fmt: skip
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
