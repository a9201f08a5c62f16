"""``loadtest compare`` in dual mode: ``NAME:dual`` targets against a real dima-serve that serves a
model's ``dual.onnx``, the report's dual/vision ratio, and the refusals."""

import json

import pytest

from loadtest.__main__ import main
from loadtest.cli import parser
from loadtest.targets import Mode, Target, served, targets
from tests.loadtest.conftest import smoke_compare


def test_targets_parse_models_and_modes():
    found = targets("tiny, dima_tiny,dima_tiny:dual")
    assert found == [Target("tiny"), Target("dima_tiny"), Target("dima_tiny", Mode.DUAL)]
    assert [t.label for t in found] == ["tiny", "dima_tiny", "dima_tiny:dual"]
    assert found[2].path == "/plan?model=dima_tiny&mode=dual" and found[0].path == "/plan?model=tiny"
    assert found[2].slug == "dima_tiny-dual"
    assert served(found) == ["tiny", "dima_tiny"]


@pytest.mark.parametrize("text", ["tiny,tiny", "tiny:fast", "", "ti ny", "tiny:dual,tiny:dual", ":dual"])
def test_bad_targets_exit_2_with_a_message(text, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        parser().parse_args(["compare", "--out", str(tmp_path), "--models", text])
    assert exc.value.code == 2 and "NAME:dual for dual mode" in capsys.readouterr().err


def test_dual_of_a_model_without_dual_onnx_is_refused(model_repo, tmp_path, capsys):
    args = ["compare", "--models", "tiny,tiny:dual", "--model-dir", str(model_repo), "--out", str(tmp_path)]
    assert main(args) == 2
    assert "tiny cannot plan in dual mode: no dual.onnx" in capsys.readouterr().err


@pytest.fixture(scope="module")
def dual_smoke(dual_repo, frame_cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("dual_report")
    smoke_compare("dima_tiny,dima_tiny:dual", dual_repo, frame_cache, out)
    return out


def test_dual_runs_are_served_and_counted_as_dual(dual_smoke):
    results = json.loads((dual_smoke / "results.json").read_text())
    assert list(results["models"]) == ["dima_tiny", "dima_tiny:dual"]
    assert [m["mode"] for m in results["models"].values()] == ["vision", "dual"]
    for label, m in results["models"].items():
        for r in m["runs"]:
            assert r["ok"] > 0 and r["errors"] == {}, (label, r)
            # the server's own counters of this mode saw the run's plans (runs never overlap)
            assert r["server"]["plans"] >= r["ok"] and r["server"]["inference_ms"] > 0, (label, r)
    cost = results["comparison"]["dual"]["dima_tiny"]
    assert cost["dual_over_vision_p50"] > 0 and cost["dual_best_fps"] > 0
    report = (dual_smoke / "report.md").read_text()
    assert "| dima_tiny:dual | 1 user(s) |" in report and "Dual mode of dima_tiny:" in report
    assert (dual_smoke / "locust" / "dima_tiny-dual-u1.log").is_file()
