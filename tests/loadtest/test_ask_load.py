"""``python -m loadtest ask``'s short run on the few-step MLLM: streamed questions on schedule
(first token, tokens/s), /plan alone and beside them, the report and its picture."""

import argparse
import json

from loadtest import ask
from tests.loadtest.conftest import FRAME_SIZE


def test_a_short_ask_run_reports_first_tokens_and_the_cost_to_plan(mllm_repo, frame_cache, tmp_path):
    args = argparse.Namespace(duration=3.0, ask_rate=1.0, plan_rate=4.0, tokens=8, vehicles=2, threads=1,
                              model_dir=mllm_repo, ask_model="mllm", out=tmp_path, frame_size=FRAME_SIZE,
                              frames_root=frame_cache, frames_dir=None)  # fmt: skip
    assert ask.main(args) == 0
    res = json.loads((tmp_path / "ask.json").read_text())
    for run in ("ask", "mixed_ask"):
        assert res[run]["requests"] == 3 and res[run]["codes"] == {"200": 3}, res[run]
        assert 0 < res[run]["ttft_ms"]["p50"] <= res[run]["total_ms"]["p50"]
    for run in ("plan_alone", "plan_mixed"):
        assert res[run]["requests"] == 12 and res[run]["ok"] == 12, res[run]
    report = (tmp_path / "ask.md").read_text()
    assert "/ask beside /plan" in report and "costs /plan" in report
    assert (tmp_path / "ask.png").stat().st_size > 10_000
