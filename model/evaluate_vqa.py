"""Evaluate an MLLM: ``python -m model.evaluate_vqa --checkpoint CKPT --data DIR``.

On the val split's QA (every pair of every ``--every``-th frame), per category: closed-answer
accuracy, BLEU-4, ROUGE-L, CIDEr and object-tag match, for the MLLM, the same MLLM with its scene
tokens zeroed ("blind") and the majority answer of each template on the training split (a
language prior); the seeing MLLM's gain over both with 95% bootstrap intervals over scenes. Then
the LLM planning head's L2 and collisions on val, val less zero-shot and each tagged split (the
planners' metrics code), beside the stage-1 planner whose encoder it reads and constant velocity.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model.bootstrap import scene_bootstrap
from model.evaluate import CV, evaluate, load_labels, markdown, subsets
from model.metrics import constant_velocity
from model.mllm.answers import closed_value
from model.mllm.cache import BeamCache, ensure_cache
from model.mllm.checkpoint import load_mllm
from model.mllm.generate import greedy_batch
from model.mllm.metrics import vqa_scores
from model.mllm.pointer import question_tags
from model.mllm.report import vqa_markdown
from model.mllm.tokenizer import prompt_text
from model.world.reader import WorldReader

SCENE_CATEGORIES = ("perception", "prediction")  # where the bar asks the scene to matter


def majority_answers(reader: WorldReader) -> dict[str, str]:
    """template -> its most common training answer; for a closed template, the most common
    sentence among those that carry the most common value."""
    by_template: dict[str, list[str]] = defaultdict(list)
    for m in reader.meta:
        for qa in m["qa"]:
            by_template[qa["template"]].append(qa["answer"])
    out = {}
    for t, answers in by_template.items():
        values = Counter(closed_value(t, a) for a in answers)
        top = values.most_common(1)[0][0]
        out[t] = Counter(a for a in answers if closed_value(t, a) == top).most_common(1)[0][0]
    return out


def answer_all(mllm, tokenizer, cache: BeamCache, pairs: list[tuple[int, dict]], blind: bool,
               batch_size: int = 32, max_new_tokens: int = 64) -> list[str]:  # fmt: skip
    """Greedy answers to every (frame, QA) pair, batched by prompt length (no padding)."""
    prompts = [tokenizer.encode(prompt_text(qa["question"]), add_special_tokens=False) for _, qa in pairs]
    groups: dict[int, list[int]] = defaultdict(list)
    for k, p in enumerate(prompts):
        groups[len(p)].append(k)
    out = [""] * len(pairs)
    bar = tqdm(total=len(pairs), unit="pair", desc="blind" if blind else "seeing", smoothing=0.1)
    for ks in groups.values():
        for c in range(0, len(ks), batch_size):
            chunk = ks[c : c + batch_size]
            frames = [cache[pairs[k][0]] for k in chunk]
            beam = {n: torch.stack([f[n] for f in frames]) for n in frames[0]}
            keep = torch.zeros(len(chunk)) if blind else None
            tags = question_tags([pairs[k][1]["question"] for k in chunk])
            ids = greedy_batch(mllm, beam, torch.tensor([prompts[k] for k in chunk]), tokenizer.eos_token_id,
                               max_new_tokens, keep, tags)  # fmt: skip
            for k, row in zip(chunk, ids, strict=True):
                out[k] = tokenizer.decode(row).strip()
            bar.update(len(chunk))
    bar.close()
    return out


@torch.no_grad()
def plan_all(mllm, cache: BeamCache, labels: dict, batch_size: int = 64) -> np.ndarray:
    pred = np.zeros((len(cache), 6, 2), np.float32)
    for c in tqdm(range(0, len(cache), batch_size), unit="batch", desc="LLM plans"):
        idx = list(range(c, min(c + batch_size, len(cache))))
        frames = [cache[i] for i in idx]
        beam = {n: torch.stack([f[n] for f in frames]) for n in frames[0]}
        pred[idx] = mllm.plan_only(beam, torch.from_numpy(labels["command"][idx]))["trajectory"].numpy()
    return pred


def closed_pairs(records: dict[str, list[dict]], pairs: list[tuple[int, dict]], scenes: np.ndarray) -> dict:
    """Every closed-answer pair, one entry each in parallel lists: frame, scene, template,
    category, and 1/0 correctness per method (``mllm``, ``blind``, ``majority``). Two reports
    over the same frames line up pair by pair (``model.mllm.compare``)."""
    see = records["mllm"]
    ks = [k for k, r in enumerate(see) if closed_value(r["template"], r["answer"]) is not None]
    out = {
        "frame": [pairs[k][0] for k in ks],
        "scene": [int(scenes[k]) for k in ks],
        "template": [see[k]["template"] for k in ks],
        "category": [see[k]["category"] for k in ks],
    }
    for m, rs in records.items():
        right = (closed_value(rs[k]["template"], rs[k]["prediction"]) == closed_value(rs[k]["template"],
                 rs[k]["answer"]) for k in ks)  # fmt: skip
        out[m] = [int(r) for r in right]
    return out


def gains(closed: dict) -> dict:
    """The seeing MLLM's closed accuracy minus each baseline's, on the perception and prediction
    pairs, with 95% bootstrap intervals over scenes; and the same per template."""
    col = {k: np.asarray(v) for k, v in closed.items()}
    out: dict = {"scene_categories": {}, "templates": {}}
    ks = np.isin(col["category"], SCENE_CATEGORIES)
    for base in ("blind", "majority"):
        d = (col["mllm"] - col[base])[ks].astype(float)
        mean, lo, hi = scene_bootstrap(d, col["scene"][ks])
        out["scene_categories"][base] = {
            "gain": 100 * mean,
            "low": 100 * lo,
            "high": 100 * hi,
            "pairs": int(ks.sum()),
        }
    for t in sorted(set(closed["template"])):
        kt = col["template"] == t
        row = {"category": str(col["category"][kt][0]), "pairs": int(kt.sum()),
               "mllm": 100 * col["mllm"][kt].mean()}  # fmt: skip
        for base in ("blind", "majority"):
            row[base] = 100 * col[base][kt].mean()
        out["templates"][t] = row
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.evaluate_vqa", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="an MLLM checkpoint (model.train_mllm)")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="val")
    p.add_argument(
        "--encoder", help="the stage-1 checkpoint the MLLM was trained over (default: as recorded)"
    )
    p.add_argument("--every", type=int, default=5, help="QA of every n-th frame (plans: every frame)")
    p.add_argument("--max-new-tokens", type=int, default=64)
    p.add_argument("--json")
    p.add_argument("--markdown")
    args = p.parse_args(argv)
    if not Path(args.checkpoint).is_file():
        print(f"no checkpoint at {args.checkpoint}", file=sys.stderr)
        return 2
    mllm, tokenizer, state = load_mllm(args.checkpoint)
    encoder = args.encoder or state.get("encoder", {}).get("path")
    if not encoder or not Path(encoder).is_file():
        print(f"the scene encoder's checkpoint is not at {encoder}: pass --encoder", file=sys.stderr)
        return 2
    try:
        reader, train = WorldReader(args.data, args.split), WorldReader(args.data, "train")
        cache = BeamCache(ensure_cache(encoder, args.data, args.split))
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    want = state.get("encoder", {}).get("sha256")
    if want and cache.meta["sha256"] != want:
        print(f"{encoder} is not the encoder this MLLM was trained over", file=sys.stderr)
        return 2
    frames = range(0, len(reader), args.every)
    pairs = [(i, qa) for i in frames for qa in reader.meta[i]["qa"]]
    scenes = np.array([reader.meta[i]["scene"] for i, _ in pairs])
    majority = majority_answers(train)
    preds = {
        "mllm": answer_all(mllm, tokenizer, cache, pairs, False, max_new_tokens=args.max_new_tokens),
        "blind": answer_all(mllm, tokenizer, cache, pairs, True, max_new_tokens=args.max_new_tokens),
        "majority": [majority.get(qa["template"], "") for _, qa in pairs],
    }
    records = {
        m: [qa | {"prediction": pr} for (_, qa), pr in zip(pairs, ps, strict=True)] for m, ps in preds.items()
    }
    scores = {m: vqa_scores(rs) for m, rs in records.items()}
    closed = closed_pairs(records, pairs, scenes)
    gain = gains(closed)

    labels = load_labels(reader)
    stage1 = cache.meta["version"].split("-")[0]
    predictions = {
        CV: constant_velocity(labels["ego_history"], labels["ego_status"]),
        f"{stage1} (stage 1)": np.asarray(cache.arrays["trajectory"], np.float32),
        f"{mllm.cfg.name} LLM head": plan_all(mllm, cache, labels),
    }
    plans = evaluate(predictions, labels, subsets(reader, args.split))
    title = f"{mllm.cfg.name}, {args.split} split, step {state.get('step')}"
    text = vqa_markdown(scores, gain, f"VQA: {title} ({len(pairs)} pairs of {len(frames)} frames)")
    text += "\n" + markdown(plans, f"LLM planning head: {title}")
    print(text)
    report = {"model": mllm.cfg.name, "checkpoint": str(args.checkpoint), "step": state.get("step"),
              "encoder": cache.meta, "split": args.split, "pairs": len(pairs), "frames": len(frames),
              "vqa": scores, "gain": gain, "closed": closed, "plans": plans,
              "samples": {m: rs[:: max(1, len(rs) // 40)] for m, rs in records.items()}}  # fmt: skip
    if args.markdown:
        Path(args.markdown).write_text(text)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
