"""The fuzz command's short run (``make fuzz`` runs the long one): schemathesis from the service's
OpenAPI, bodies included, and the corpus of bad requests against a live server; no 5xx."""

import argparse

from loadtest import fuzz


def test_fuzzing_reaches_no_5xx(model_repo, capsys):
    args = argparse.Namespace(examples=12, seed=1, workers=1, url=None, model_dir=str(model_repo))
    assert fuzz.main(args) == 0
    out = capsys.readouterr().out
    assert " 0 answered 5xx" in out and "corpus: 50 requests" in out
    # the fuzzer got past the front door: frames and tensors were refused for what they are
    schemathesis = next(line for line in out.splitlines() if line.startswith("schemathesis:"))
    assert "'422'" in schemathesis and "'200'" in schemathesis


def test_fuzzing_the_mllm_routes_reaches_no_5xx(mllm_repo, capsys):
    args = argparse.Namespace(examples=6, seed=2, workers=1, url=None, model_dir=str(mllm_repo),
                              models="tiny", ask_model="mllm")  # fmt: skip
    assert fuzz.main(args) == 0
    assert " 0 answered 5xx" in capsys.readouterr().out
