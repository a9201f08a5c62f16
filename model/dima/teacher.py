"""What the distillation can teach: ``python -m model.dima.teacher --checkpoint RUN/checkpoint.pt
--data DIR``.

On frames of a split, the distillation term as trained (the student ``distill_proj(p_vis)``
against the LLM's ego features), beside the term a student would score by predicting one
distribution for every frame (the frames' mean teacher logits). When the two are close, the
teacher's features barely differ from frame to frame, and matching them teaches the planner
nothing about the scene; the gap is what the term can carry.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from tqdm import tqdm

from model.dima.checkpoint import load_dima
from model.dima.criterion import distill_kl
from model.dima.data import DiMADataset, make_collate
from model.families import planner_forward


@torch.no_grad()
def teacher_spread(model, loader, frames: int) -> dict[str, float]:
    """Over up to ``frames`` frames: the trained student's KL, a constant student's KL and the
    share of the teacher's (standardised) features that varies from frame to frame."""
    students, teachers = [], []
    gen, cfg = torch.Generator().manual_seed(0), replace(model.planner.cfg, prev_bev_drop=0.0)  # as served
    with tqdm(total=frames, unit="frame", desc="teacher") as bar:
        for batch in loader:
            out, _ = planner_forward(model.planner, batch, cfg, gen)
            beam = model.beam(out)  # a privileged teacher reads its labels, as it was taught
            qa = model.read(beam, batch["input_ids"], batch["attention_mask"], batch["tag"], labels=batch)
            students.append(model.distill_proj(out["p_vis"]))
            teachers.append(qa["ego_features"])
            bar.update(len(out["p_vis"]))
            if sum(len(t) for t in teachers) >= frames:
                break
    s, t = torch.cat(students)[:frames], torch.cat(teachers)[:frames]
    z = F.layer_norm(t, t.shape[-1:])  # [N, H], as the loss sees them
    constant = z.mean(0, keepdim=True).expand_as(z)
    return {
        "frames": len(t),
        "student_kl": distill_kl(s, t, model.cfg.distill_tau).item(),
        "constant_kl": distill_kl(constant, t, model.cfg.distill_tau).item(),
        "across_frames": (z.var(0, unbiased=False).mean() / z.pow(2).mean()).item(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.dima.teacher", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a stage-2 checkpoint.pt (model.train_dima)")
    p.add_argument("--data", required=True, help="dataset folder written by `python -m model.world generate`")
    p.add_argument("--split", default="val")
    p.add_argument("--frames", type=int, default=256)
    args = p.parse_args(argv)
    try:
        model, tokenizer, _ = load_dima(args.checkpoint)
        data = DiMADataset(args.data, args.split, tokenizer, 96, None, 0, True, False)
    except (FileNotFoundError, KeyError) as err:
        print(f"{args.checkpoint}: {err}", file=sys.stderr)
        return 2
    if not model.cfg.tasks.distill:
        print(f"{args.checkpoint} was trained without distillation", file=sys.stderr)
        return 2
    # every k-th frame, so the sample spans the split's scenes rather than its first few
    every = max(1, len(data) // args.frames)
    sub = torch.utils.data.Subset(data, range(0, len(data), every))
    loader = DataLoader(sub, batch_size=8, collate_fn=make_collate(tokenizer.pad_token_id))
    r = teacher_spread(model, loader, args.frames)
    print(f"{r['frames']} {args.split} frames: distillation KL of the trained student {r['student_kl']:.4f}, "
          f"of one distribution for every frame {r['constant_kl']:.4f}; {r['across_frames']:.1%} of the "
          "teacher's features varies from frame to frame")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
