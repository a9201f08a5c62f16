"""The results tables of README.md and docs/results.md, generated from the shipped evaluation
JSON files, never typed: ``python -m model.results [--artifacts artifacts] [--headline]
[--write FILE]``.

Reads ``<artifacts>/<model>/eval.json`` and ``eval_blank.json`` (written by ``model.evaluate``;
a stage-2 model adds ``eval_dual.json``, ``eval_mllm.json`` and its control's ``eval_control.json``),
prints the tables, and with ``--write`` replaces the block between the two RESULTS markers of
the given file. ``--check`` exits 1 when that block is stale. Both views lead with the headline
split, val less zero-shot, with the zero-shot split beside it (DESIGN §5): standardized L2 and
exact collision with 95% intervals over scenes, the reaction-split share, the split's scenario
mix and each method's paired L2 change against constant velocity. ``--headline`` (the README's
view) then gives the standardized table and the tagged splits; the full view (docs/results.md)
both protocols on every subset, the VAD-protocol table with VAD's collision, and the reaction
split on every subset. A report written before a field existed shows n/a for it. Each view has
its own BEGIN marker, naming the command that writes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from model.evaluate import CV, headline_name
from model.frame_values import unpack
from model.metrics import COLLISION_NAMES, PROTOCOL_COLLISION, PROTOCOLS, metric_table
from model.report_tables import headline_table, paired_lines, perception_table, reaction_table, scenario_mix

BEGIN = "<!-- RESULTS:BEGIN (python -m model.results --write docs/results.md) -->"  # the full tables
HEADLINE_BEGIN = "<!-- RESULTS:BEGIN (python -m model.results --headline --write README.md) -->"
END = "<!-- RESULTS:END -->"
# a stage-2 model's folder also holds its other branches' reports and its control's (model.evaluate)
EVAL_FILES = ("eval.json", "eval_dual.json", "eval_mllm.json", "eval_control.json", "eval_blank.json")
VQA_FILE = "eval_vqa.json"  # model.evaluate_vqa's report of an MLLM
PERCEPTION_FILES = ("eval.json", "eval_control.json")  # a planner's own heads: its other branches share them


def load_reports(artifacts: Path) -> list[dict]:
    """Every evaluation report under ``artifacts``, in a stable order (folder, then file)."""
    reports = []
    for folder in sorted(p for p in artifacts.iterdir() if p.is_dir()):
        for name in EVAL_FILES:
            if (folder / name).is_file():
                reports.append(json.loads((folder / name).read_text()) | {"_file": f"{folder.name}/{name}"})
    return reports


def _baselines_first(rows: dict) -> dict:
    baselines = [m for m in (CV, "AD-MLP") if m in rows]
    return {m: rows[m] for m in baselines} | {m: v for m, v in rows.items() if m not in baselines}


def merged_rows(reports: list[dict], subset: str, key: str) -> dict[str, dict]:
    """One entry per method over all reports of ``results[subset][key]`` (a protocol, or
    "intervals", "reaction"): the baselines once (they are the same in every report of a split),
    then each model as evaluated. A report without ``key`` adds nothing."""
    rows: dict[str, dict] = {}
    for report in reports:
        for method, metrics in report["results"].get(subset, {}).get(key, {}).items():
            rows.setdefault(method, metrics)
    return _baselines_first(rows)


def methods(reports: list[dict], split: str) -> list[str]:
    return list(merged_rows(reports, split, "standard"))


def merged_frames(reports: list[dict]) -> tuple[np.ndarray, dict, dict[str, np.ndarray]] | None:
    """(scenes [N], subsets {name: idx}, {method: per-frame values}) merged over the reports that
    hold per-frame values of the same frames as the first such report; None if none does."""
    held = [r["per_frame"] for r in reports if "per_frame" in r]
    if not held:
        return None
    first, records = held[0], {}
    for pf in held:
        if pf["scene"] != first["scene"] or pf["subsets"] != first["subsets"]:
            continue  # another split or another world: not paired with the first
        for method, rec in pf["methods"].items():
            records.setdefault(method, rec)
    scenes = np.asarray(first["scene"])
    return scenes, first["subsets"], {m: unpack(r) for m, r in _baselines_first(records).items()}


def headline_block(reports: list[dict], split: str) -> str:
    """The headline table, the headline split's scenario mix and the paired L2 changes."""
    first = reports[0]["results"]
    headline, beside = headline_name(first)
    subsets = [headline, *beside]
    per = {s: {k: merged_rows(reports, s, k) for k in ("intervals", "reaction")} for s in subsets}
    rows = {m: {s: {k: per[s][k].get(m) for k in per[s]} for s in subsets} for m in methods(reports, split)}
    samples = {s: first[s]["samples"] for s in subsets if s in first}
    mix = next((r["results"][headline]["scenarios"] for r in reports
                if "scenarios" in r["results"].get(headline, {})), None)  # fmt: skip
    text = (f"\nHeadline: {headline}, {', '.join(beside) or 'no zero-shot split'} beside it; standardized "
            "L2 and exact collision (Ave_all) with 95% intervals over scenes, and the share of the "
            "reaction split (the expert slows at least 1 m against constant velocity over 3 s) where "
            "the plan slows as much:\n\n")  # fmt: skip
    text += headline_table(rows, headline, beside, samples)
    text += f"\nScenario mix of {headline}: {scenario_mix(mix)}\n"
    text += f"\nL2 Ave_all against {CV} on {headline} (paired over the same scenes, 95% interval):\n\n"
    frames = merged_frames(reports)
    if frames is None or CV not in frames[2]:
        return text + "n/a (the reports hold no per-frame values)\n"
    scenes, groups, records = frames
    idx = np.asarray(groups[headline]) if headline in groups else np.arange(len(scenes))
    return text + paired_lines(records, scenes, idx, CV)


def protocol_table(reports: list[dict], subset: str, protocol: str) -> str:
    n, collision = reports[0]["results"][subset]["samples"], COLLISION_NAMES[PROTOCOL_COLLISION[protocol]]
    title = f"\n{subset} ({n} samples), {protocol} protocol, {collision}:\n\n"
    return title + metric_table(merged_rows(reports, subset, protocol), protocol)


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
    """The tables; ``headline`` gives the README's view (no VAD-protocol table, the whole split's
    standardized table alone)."""
    reports = load_reports(artifacts)
    if not reports:
        raise FileNotFoundError(f"no {' or '.join(EVAL_FILES)} under {artifacts}/*/")
    split = reports[0]["split"]
    first = reports[0]["results"]
    parts = [f"Split `{split}` ({first[split]['samples']} samples); from "
             + ", ".join(f"`artifacts/{r['_file']}`" for r in reports) + ".\n"]  # fmt: skip
    parts.append(headline_block(reports, split))
    lead, _ = headline_name(first)
    order = [split] if headline else list(dict.fromkeys([lead, split, *first]))
    for subset in order:
        for protocol in reversed(PROTOCOLS):  # the standardized protocol first: it is the bar
            if not (headline and protocol != "standard"):
                parts.append(protocol_table(reports, subset, protocol))
    subsets = [(s, row["samples"]) for s, row in first.items() if s != split]
    if subsets:
        parts.append(f"\nTargeted and long-tail splits (and {split} less the zero-shot ones, where "
                     "it has them), standardized L2 Ave_all (m) / Col. Ave_all (%, exact "
                     "collision):\n\n")  # fmt: skip
        parts.append(subset_table(reports, subsets))
    if not headline:
        names = list(first)
        per = {s: merged_rows(reports, s, "reaction") for s in names}
        rows = {m: {s: per[s].get(m) for s in names} for m in methods(reports, split)}
        parts.append("\nReaction split on every subset: share (%) of the frames where the expert slows at "
                     "least 1 m against constant velocity over 3 s where the plan slows as much, 95% "
                     "interval over scenes:\n\n")  # fmt: skip
        parts.append(reaction_table(rows, names))
        seen = {r["model"]: r["perception"] for r in reports
                if r["_file"].endswith(PERCEPTION_FILES) and r.get("perception")}  # fmt: skip
        if seen:
            parts.append(f"\nPerception heads on {split} (score >= 0.3; agents within 2 m and of the same "
                         "class, map polylines within 1.5 m), precision / recall:\n\n")  # fmt: skip
            parts.append(perception_table(seen))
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
