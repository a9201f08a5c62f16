"""A stage-2 checkpoint is scored by model.evaluate as three planners: the vision planner, the
MLLM's planning head and dual mode, each named for its branch, each plan its own."""

import json

import numpy as np

from model.evaluate import main


def test_evaluate_scores_each_branch_of_a_dima_checkpoint(tmp_path, dima_run, mllm_world):
    plans = {}
    for branch, name in (
        ("vision", "dima_tiny"),
        ("mllm", "dima_tiny (MLLM branch)"),
        ("dual", "dima_tiny (dual)"),
    ):
        out = tmp_path / f"{branch}.json"
        args = ["--checkpoint", str(dima_run), "--data", str(mllm_world), "--split", "train",
                "--branch", branch, "--json", str(out)]  # fmt: skip
        assert main(args) == 0
        report = json.loads(out.read_text())
        assert name in report["results"]["train"]["standard"]
        plans[branch] = np.asarray(report["per_frame"]["methods"][name]["l2"], dtype=float)
    assert not np.allclose(plans["vision"], plans["mllm"]) and not np.allclose(plans["vision"], plans["dual"])
