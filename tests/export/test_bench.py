"""The benchmark runs end to end on a small model (its figures are printed, never asserted)."""

from dataclasses import replace

import torch

from export.bench import bench_levels, bench_model, main, matmul_peak
from export.exporter import OPT_LEVELS, export_onnx
from model.config import TINY
from model.planner import Planner


def test_bench_rows_are_complete(tmp_path):
    torch.manual_seed(0)
    planner = Planner(replace(TINY, image_size=(32, 48))).eval()
    path = export_onnx(planner, tmp_path / "p.onnx")
    r = bench_model(planner, path, batch=2, runs=3, threads=1)
    assert r["gflop"] > 0 and r["ort_ms"] > 0 and r["eager_ms"] > 0 and r["ort_fps"] > 0
    assert matmul_peak(1, n=256) > 0


def test_refuses_a_folder_without_a_graph(tmp_path, capsys):
    assert main(["--models", str(tmp_path)]) == 2
    assert "run python -m export first" in capsys.readouterr().err


def test_every_optimisation_level_is_timed():
    torch.manual_seed(0)
    planner = Planner(replace(TINY, image_size=(32, 48))).eval()
    ms = bench_levels(planner, runs=2, threads=1)
    assert set(ms) == {*OPT_LEVELS, "served"} and all(v > 0 for v in ms.values())
