"""VQA scores, as DriveLM reports them: exact match on closed answers (``answers.CLOSED``),
BLEU-4 (``sacrebleu``), ROUGE-L (``rouge-score``), CIDEr (``pycocoevalcap``'s scorer) on every
answer, and object-tag match.

CIDEr runs on lower-cased word tokens split by the regex below (pycocoevalcap's own PTB
tokenizer needs Java). A predicted tag ``<cK,CAM,u,v>`` matches when a reference tag of the same
answer is in the same camera and within ``TAG_RADIUS`` pixels (on the 1600x900 reference image).
"""

from __future__ import annotations

import re

import numpy as np

from model.mllm.answers import closed_value

TAG_FIELDS = re.compile(r"<c\d+,([A-Z_]+),(-?[\d.]+),(-?[\d.]+)>")
WORD = re.compile(r"<c\d+,[A-Z_]+,-?[\d.]+,-?[\d.]+>|[a-z0-9]+(?:\.[0-9]+)?|[^\sa-z0-9]", re.IGNORECASE)
TAG_RADIUS = 50.0  # px


def tags(text: str) -> list[tuple[str, float, float]]:
    return [(cam, float(u), float(v)) for cam, u, v in TAG_FIELDS.findall(text)]


def tag_match(pred: str, ref: str, radius: float = TAG_RADIUS) -> tuple[int, int, int, int]:
    """(predicted tags matched, predicted tags, reference tags matched, reference tags)."""
    p, r = tags(pred), tags(ref)

    def near(a, b) -> bool:
        return a[0] == b[0] and np.hypot(a[1] - b[1], a[2] - b[2]) <= radius

    return (
        sum(any(near(a, b) for b in r) for a in p),
        len(p),
        sum(any(near(b, a) for a in p) for b in r),
        len(r),
    )


def _words(text: str) -> str:
    return " ".join(w.lower() for w in WORD.findall(text))


def text_scores(preds: list[str], refs: list[str]) -> dict[str, float]:
    """BLEU-4, ROUGE-L (F) and CIDEr over a set of answers, each on a 0-100 scale."""
    if not preds:
        return {"bleu4": float("nan"), "rougeL": float("nan"), "cider": float("nan")}
    import sacrebleu
    from pycocoevalcap.cider.cider import Cider
    from rouge_score import rouge_scorer

    bleu = sacrebleu.corpus_bleu(preds, [refs]).score
    scorer = rouge_scorer.RougeScorer(["rougeL"], use_stemmer=False)
    rouge = float(np.mean([scorer.score(r, p)["rougeL"].fmeasure for p, r in zip(preds, refs, strict=True)]))
    gts = {i: [_words(r)] for i, r in enumerate(refs)}
    res = {i: [_words(p)] for i, p in enumerate(preds)}
    cider, _ = Cider().compute_score(gts, res)
    return {"bleu4": float(bleu), "rougeL": 100 * rouge, "cider": 100 * float(cider)}


def exact_match(templates: list[str], preds: list[str], refs: list[str]) -> dict[str, list[bool]]:
    """template -> per-pair correctness, for the closed templates only."""
    out: dict[str, list[bool]] = {}
    for t, p, r in zip(templates, preds, refs, strict=True):
        want = closed_value(t, r)
        if want is None:
            continue
        out.setdefault(t, []).append(closed_value(t, p) == want)
    return out


def vqa_scores(records: list[dict]) -> dict:
    """records: {category, template, answer, prediction} -> per category: closed accuracy (%),
    text scores, tag precision/recall; and per template closed accuracy."""
    out: dict = {"categories": {}, "templates": {}}
    cats = sorted({r["category"] for r in records})
    for cat in [*cats, "all"]:
        rs = [r for r in records if cat in ("all", r["category"])]
        em = exact_match(
            [r["template"] for r in rs], [r["prediction"] for r in rs], [r["answer"] for r in rs]
        )
        hits = [x for v in em.values() for x in v]
        tm = np.array([tag_match(r["prediction"], r["answer"]) for r in rs]).reshape(-1, 4).sum(0)
        out["categories"][cat] = {
            "pairs": len(rs),
            "closed_pairs": len(hits),
            "closed_acc": 100 * float(np.mean(hits)) if hits else None,
            **text_scores([r["prediction"] for r in rs], [r["answer"] for r in rs]),
            "tag_precision": 100 * tm[0] / tm[1] if tm[1] else None,
            "tag_recall": 100 * tm[2] / tm[3] if tm[3] else None,
        }
        if cat == "all":
            out["templates"] = {
                t: {"pairs": len(v), "acc": 100 * float(np.mean(v))} for t, v in sorted(em.items())
            }
    return out
