"""Markdown of an MLLM's evaluation (``model.evaluate_vqa``'s JSON): what ``evaluate_vqa``
prints, and the section ``model.results`` adds to the README (headline) and docs/results.md."""

from __future__ import annotations

import numpy as np

from model.metrics import metric_table


def vqa_markdown(scores: dict[str, dict], gain: dict, title: str) -> str:
    head = "| category | method | closed acc. % | BLEU-4 | ROUGE-L | CIDEr | tag P / R % |"
    lines = [f"{title}", "", head, "|---|---|---:|---:|---:|---:|---:|"]

    def f(v) -> str:
        return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.1f}"

    for cat in scores["mllm"]["categories"]:
        for method, s in scores.items():
            c = s["categories"][cat]
            lines.append(f"| {cat} | {method} | {f(c['closed_acc'])} | {f(c['bleu4'])} | {f(c['rougeL'])} | "
                         f"{f(c['cider'])} | {f(c['tag_precision'])} / {f(c['tag_recall'])} |")  # fmt: skip
    lines += ["", "Seeing MLLM's gain in closed accuracy on perception and prediction (points, 95% interval "
              "over scenes):", ""]  # fmt: skip
    for base, g in gain["scene_categories"].items():
        lines.append(
            f"- over {base}: {g['gain']:+.1f} [{g['low']:+.1f}, {g['high']:+.1f}] ({g['pairs']} pairs)"
        )
    lines += [
        "",
        "| template | category | pairs | MLLM % | blind % | majority % |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for t, r in gain["templates"].items():
        lines.append(f"| {t} | {r['category']} | {r['pairs']} | {r['mllm']:.1f} | {r['blind']:.1f} | "
                     f"{r['majority']:.1f} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def plan_table(plans: dict) -> str:
    """Standardized L2 Ave_all / Col. Ave_all of each method, per subset (as the planners' table)."""
    subsets = list(plans)
    methods = list(plans[subsets[0]]["standard"])
    head = "| Method | " + " | ".join(f"{s} (n={plans[s]['samples']})" for s in subsets) + " |"
    lines = [head, "|---" + "|---:" * len(subsets) + "|"]
    for m in methods:
        cells = [
            f"{plans[s]['standard'][m]['L2_all']:.2f} / {plans[s]['standard'][m]['col_all']:.2f}"
            for s in subsets
        ]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def vqa_section(report: dict, source: str, headline: bool = False) -> str:
    """The MLLM's VQA table (per category, with the blind and majority baselines and the seeing
    MLLM's gain), then its LLM planning head beside the stage-1 planner; the full view adds the
    per-template accuracies and the VAD-protocol table of the plans."""
    r = report
    title = (
        f"{r['model']} (step {r['step']}), {r['split']} split: {r['pairs']} QA pairs of {r['frames']} frames"
    )
    title += f"; from `{source}`"
    text = vqa_markdown(report["vqa"], report["gain"], title)
    if headline:  # the per-template table is the full view's
        text = text[: text.index("| template |")].rstrip() + "\n"
    text += ("\nLLM planning head, standardized L2 Ave_all (m) / Col. Ave_all (%), beside the stage-1 "
             "planner whose encoder it reads:\n\n") + plan_table(report["plans"])  # fmt: skip
    if not headline:
        split = report["split"]
        text += f"\n{split}, vad protocol:\n\n" + metric_table(report["plans"][split]["vad"], "vad")
    return text
