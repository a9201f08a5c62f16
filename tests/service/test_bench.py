"""The service benchmark runs end to end against a real dima-serve process (figures printed only)."""

import json

from service.bench import main


def test_bench_compares_ort_and_http_for_both_frame_kinds(model_repo, tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["--model_dir", str(model_repo), "--models", "tiny", "base", "--runs", "3", "--threads", "1",
                 "--json", str(out)]) == 0  # fmt: skip
    rows = json.loads(out.read_text())["rows"]
    assert {(r["model"], r["frames"]) for r in rows} == {
        (m, k)
        for m in ("tiny", "base")
        for k in (
            "png model-size",
            "jpeg 1600x900",
            *(f"tensors, /v2 infer ({c})" for c in ("tritonclient", "httpx")),
        )
    }
    for r in rows:
        assert r["http_p50_ms"] > 0 and r["ort_p50_ms"] > 0
        tensors = r["frames"].startswith("tensors")  # V2 answers carry no timing breakdown
        assert r["server_ms"] is None if tensors else r["server_ms"]["inference_ms"] > 0
    assert "| tiny | jpeg 1600x900 |" in capsys.readouterr().out


def test_refuses_a_repository_without_the_models(tmp_path, capsys):
    assert main(["--model_dir", str(tmp_path), "--models", "tiny"]) == 2
    assert "run python -m export" in capsys.readouterr().err
