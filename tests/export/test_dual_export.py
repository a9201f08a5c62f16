"""dual.onnx: both branches in one graph, within tolerance of PyTorch (the export checks it; this
test checks the check and the graph's contract), and the max-pooled plans differ from the vision
planner's own."""

import numpy as np
import onnx
import pytest

from export.dual import DUAL, OUTPUTS, main, reference
from export.exporter import PARITY_TOL_M, session
from export.graph import example_inputs
from model.dima.checkpoint import load_dima


@pytest.fixture(scope="module")
def dual_folder(dual_repo):
    """The session's ``python -m export.dual`` of the two-step DiMA run (tests/conftest.py)."""
    return dual_repo / "dima_tiny"


def test_dual_onnx_matches_pytorch_at_batch_1_and_3(dual_folder, dima_run):
    model, _, _ = load_dima(dima_run)
    graph = onnx.load(dual_folder / DUAL)
    assert [o.name for o in graph.graph.output] == list(OUTPUTS)
    assert [i.name for i in graph.graph.input] == ["images", "ego2img", "command", "prev_bev", "has_prev"]
    sess = session(dual_folder / DUAL)  # the level the service runs at
    for batch in (1, 3):
        inputs = example_inputs(model.planner, batch=batch, seed=7)
        got = dict(zip(OUTPUTS, sess.run(None, {k: v.numpy() for k, v in inputs.items()}), strict=True))
        ref = reference(model, inputs)
        for name in ("trajectory", "mllm_trajectory"):
            assert got[name].shape == (batch, 6, 2)
            assert np.abs(got[name] - ref[name].numpy()).max() <= PARITY_TOL_M
        args = (inputs[k] for k in ("images", "ego2img", "command"))
        vision = model.planner(*args, None, inputs["prev_bev"], inputs["has_prev"])["trajectory"]
        assert not np.allclose(got["trajectory"], vision.detach().numpy())  # pooled, not the vision plan


def test_a_missing_checkpoint_exits_2(tmp_path):
    assert main(["--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path)]) == 2


def test_bench_dual_times_both_graphs(dual_repo, capsys):
    from export.bench_dual import main as bench

    assert bench(["--model", str(dual_repo / "dima_tiny"), "--batch", "1", "--runs", "2"]) == 0
    out = capsys.readouterr().out
    assert "| 1 |" in out and "x |" in out
    assert bench(["--model", str(dual_repo / "none")]) == 2
