"""Markdown pieces shared by ``model.evaluate`` (one report) and ``model.results`` (all shipped
reports merged): the headline table with 95% scene intervals, the reaction split and the paired
differences against constant velocity. Anything a report does not hold (one written before these
fields existed) shows as n/a.
"""

from __future__ import annotations

import numpy as np

from model.bootstrap import paired_mean


def ci(d: dict | None, digits: int = 2, scale: float = 1.0) -> str:
    """'m [low, high]' of {"mean" or "share", "low", "high"}; n/a where missing."""
    if not d:
        return "n/a"
    m = d.get("mean", d.get("share"))
    if m is None or np.isnan(m):
        return "n/a"
    if d.get("low") is None:
        return f"{m * scale:.{digits}f}"
    return f"{m * scale:.{digits}f} [{d['low'] * scale:.{digits}f}, {d['high'] * scale:.{digits}f}]"


def headline_table(rows: dict[str, dict], headline: str, beside: list[str], samples: dict[str, int]) -> str:
    """rows: {method: {subset: {"intervals": headline_stats, "reaction": reaction_stats}}} ->
    one row per method: standardized L2 Ave_all and exact collision Ave_all with intervals on the
    headline split and each ``beside`` it, then the reaction-split share on the headline split."""
    subsets = [headline, *beside]
    found = [r[headline]["reaction"] for r in rows.values() if (r.get(headline) or {}).get("reaction")]
    n_react = found[0]["frames"] if found else "n/a"
    head = "| Method |"
    for s in subsets:
        head += f" {s} (n={samples.get(s, 'n/a')}) L2 Ave_all (m) | {s} Col. Ave_all (%) |"
    head += f" Reaction share (%), {headline} (n={n_react}) |"
    lines = [head, "|---" + "|---:" * (2 * len(subsets) + 1) + "|"]
    for method, r in rows.items():
        cells = []
        for s in subsets:
            iv = (r.get(s) or {}).get("intervals") or {}
            cells += [ci(iv.get("l2")), ci(iv.get("col"))]
        cells.append(ci((r.get(headline) or {}).get("reaction"), 1, 100.0))
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def reaction_table(rows: dict[str, dict], subsets: list[str]) -> str:
    """rows: {method: {subset: reaction_stats}} -> share (%) of the reaction-split frames where the
    plan shortens too, with its interval, per subset (n: the split's frames in the subset)."""

    def frames(s: str):
        return next((r[s]["frames"] for r in rows.values() if r.get(s)), "n/a")

    head = "| Method | " + " | ".join(f"{s} (n={frames(s)})" for s in subsets) + " |"
    lines = [head, "|---" + "|---:" * len(subsets) + "|"]
    for method, r in rows.items():
        lines.append(f"| {method} | " + " | ".join(ci(r.get(s), 1, 100.0) for s in subsets) + " |")
    return "\n".join(lines) + "\n"


def paired_lines(records: dict[str, dict], scenes: np.ndarray, idx: np.ndarray, base: str) -> str:
    """'- method vs base: L2 Ave_all a -> b m, rel% [low, high]' for each method but ``base``, on
    the frames ``idx``: records {method: per-frame values with "l2" [N]}, scenes [N]."""
    lines = []
    for method, rec in records.items():
        if method == base:
            continue
        d = paired_mean(records[base]["l2"][idx], rec["l2"][idx], scenes[idx])
        lines.append(f"- {method} vs {base}: {d['a']:.2f} -> {d['b']:.2f} m, {d['rel']:+.1f}% "
                     f"[{d['low']:+.1f}, {d['high']:+.1f}]")  # fmt: skip
    return "\n".join(lines) + "\n"


def scenario_mix(mix: dict[str, int] | None) -> str:
    """'cruise 400, follow 380, ...' most frequent first; n/a for a report without it."""
    if not mix:
        return "n/a"
    return ", ".join(f"{k} {v}" for k, v in sorted(mix.items(), key=lambda kv: (-kv[1], kv[0])))


def perception_table(rows: dict[str, dict]) -> str:
    """Per model, its perception heads (``PerceptionMeter.summary()``): agent precision / recall
    in all and per class (within 2 m, same class), map Chamfer and recall; n/a where a head
    predicted nothing of a class, or a report was written before the meter kept it."""

    def pr(p: float | None, r: float | None) -> str:
        return " / ".join("n/a" if v is None else f"{v:.2f}" for v in (p, r))

    classes = list(dict.fromkeys(c for p in rows.values() for c in p.get("per_class", {})))
    head = "| Model | agents P / R | " + " | ".join(f"{c} P / R" for c in classes)
    lines = [head + " | map Chamfer (m) | map recall |", "|---" + "|---:" * (len(classes) + 3) + "|"]
    for model, p in rows.items():
        per = p.get("per_class", {})
        cells = [pr(p["agent_precision"], p["agent_recall"])]
        cells += [pr(per[c]["precision"], per[c]["recall"]) if c in per else "n/a" for c in classes]
        cells += ["n/a" if p["map_chamfer_m"] is None else f"{p['map_chamfer_m']:.2f}",
                  "n/a" if p["map_recall"] is None else f"{p['map_recall']:.2f}"]  # fmt: skip
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
