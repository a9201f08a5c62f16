"""The soak command's short run (the 30-minute one is reported in docs/service.md): steady
traffic with malformed requests mixed in; no 5xx, no admitted request lost, bad ones all 4xx."""

import argparse
import json

from loadtest import soak
from tests.loadtest.conftest import FRAME_SIZE


def test_a_short_soak_loses_nothing_and_answers_bad_requests_4xx(model_repo, frame_cache, tmp_path):
    args = argparse.Namespace(duration=12.0, rate=5.0, bad_share=0.3, window=4.0, threads=1,
                              model_dir=model_repo, out=tmp_path, frame_size=FRAME_SIZE,
                              frames_root=frame_cache, frames_dir=None)  # fmt: skip
    assert soak.main(args) == 0
    result = json.loads((tmp_path / "soak.json").read_text())
    assert result["requests"] == 60 and result["five_xx"] == 0 and result["lost"] == 0
    assert result["bad_not_4xx"] == 0 and len(result["timeline"]) >= 3
    assert sum(r["codes"].get("422", 0) + r["codes"].get("415", 0) for r in result["timeline"]) > 5
    assert (tmp_path / "soak.png").stat().st_size > 10_000
