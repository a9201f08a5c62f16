"""The latency benchmark's graph matches PyTorch (its figures are only printed, never asserted)."""

from dataclasses import replace

import torch

from model.config import TINY
from model.latency import main, measure
from model.planner import Planner


def test_onnx_graph_matches_torch():
    torch.manual_seed(0)
    r = measure(Planner(replace(TINY, image_size=(32, 48))), threads=1, runs=2)
    assert r["max_abs_diff"] < 1e-4 and r["ort_ms"] > 0 and r["torch_ms"] > 0


def test_refuses_a_missing_checkpoint(tmp_path, capsys):
    assert main(["--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
