"""model.ablation on hand-made run folders: the control's row gives its own values, a row 20%
better on every frame shows -20% with an interval off zero, a row trained on another budget is
marked, and bad rows exit 2."""

import json

import numpy as np
import torch

from model.ablation import main
from tests.model.test_compare import report


def run_folder(tmp_path, name: str, rep: dict, steps: int = 1000, batch: int = 8, minutes: float | None = 30):
    run = tmp_path / name
    run.mkdir()
    (run / "eval.json").write_text(json.dumps(rep))
    row = {"step": steps, "loss": 1.0} | ({} if minutes is None else {"elapsed_s": 60 * minutes})
    (run / "metrics.jsonl").write_text(json.dumps(row) + "\n")
    args = {"batch_size": batch, "init_from": "artifacts/tiny/checkpoint.pt", "seed": 0, "lr": 2e-4}
    torch.save({"args": args, "step": steps}, run / "checkpoint.pt")
    return run


def test_the_table_pairs_each_row_with_the_control(tmp_path, capsys):
    l2 = np.random.default_rng(0).uniform(0.5, 2, 40)
    control = run_folder(tmp_path, "control", report("tiny_control", list(l2), [1] * 40))
    better = run_folder(tmp_path, "id2", report("dima_tiny_id2", list(0.8 * l2), [1] * 40), minutes=None)
    short = run_folder(tmp_path, "short", report("dima_tiny", list(l2), [1] * 40), steps=500)
    out = tmp_path / "table.md"
    assert main(["--control", str(control), "--row", f"VQA + LLM planning={better}", "--row",
                 f"all tasks={short}", "--markdown", str(out)]) == 0  # fmt: skip
    lines = out.read_text().splitlines()
    assert "val less zero-shot: L2 Ave_all (m)" in lines[0] and "three_point_turn: exact col. (%)" in lines[0]
    control_row, id2, all_tasks = lines[2:5]
    headline = l2[20:].mean()  # the hand-made report's val less zero-shot frames
    assert control_row.startswith("| 1 | control (stage 1 continued) | 1000 x 8 | 30 |")
    assert f"| {headline:.2f} |" in control_row
    assert "| 2 | VQA + LLM planning | 1000 x 8 | n/a |" in id2 and "-20% [-20, -20] lower" in id2
    assert "500 x 8 (not the control's)" in all_tasks and "no claim (holds 0)" in all_tasks
    assert capsys.readouterr().out.strip() == out.read_text().strip()


def test_bad_rows_exit_2(tmp_path):
    l2 = list(np.linspace(0.5, 2, 40))
    control = run_folder(tmp_path, "control", report("tiny_control", l2, [1] * 40))
    assert main(["--control", str(control), "--row", "no-equals-sign"]) == 2
    assert main(["--control", str(control), "--row", f"missing={tmp_path / 'none'}"]) == 2
