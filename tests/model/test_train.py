"""Training: it learns (overfits a handful of samples), and a resumed run continues exactly."""

import json

import pytest
import torch

from model.train import load_model, main


@pytest.fixture(scope="module")
def data(make_world):
    return make_world("train", 16)


def _args(data, out, *extra):
    return ["--config", "tiny", "--data", str(data), "--out", str(out), "--batch-size", "4", "--workers", "0",
            *extra]  # fmt: skip


def test_overfits_a_handful_of_samples(data, tmp_path):
    assert main(_args(data, tmp_path, "--steps", "120", "--lr", "2e-3")) == 0
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    first, last = rows[0], rows[-1]
    assert first["step"] == 1 and last["step"] == 120
    assert last["plan_l1"] < 0.5 * first["plan_l1"], (first["plan_l1"], last["plan_l1"])
    assert last["loss"] < first["loss"]
    model, state = load_model(tmp_path / "checkpoint.pt")
    assert state["step"] == 120 and model.cfg.name == "tiny"


def test_resume_continues_exactly(data, tmp_path):
    torch.set_num_threads(1)  # same kernels in both runs
    assert main(_args(data, tmp_path / "whole", "--steps", "6")) == 0
    assert main(_args(data, tmp_path / "split", "--steps", "6", "--stop-at", "3")) == 0
    assert load_model(tmp_path / "split" / "checkpoint.pt")[1]["step"] == 3
    assert main(_args(data, tmp_path / "split", "--steps", "6", "--resume")) == 0
    a, _ = load_model(tmp_path / "whole" / "checkpoint.pt")
    b, state = load_model(tmp_path / "split" / "checkpoint.pt")
    assert state["step"] == 6
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=1e-5, atol=1e-6, msg=name)


def test_refuses_to_overwrite_and_missing_data(data, tmp_path, capsys):
    assert main(_args(data, tmp_path, "--steps", "1")) == 0
    assert main(_args(data, tmp_path, "--steps", "1")) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(_args(tmp_path / "nowhere", tmp_path / "x", "--steps", "1")) == 2
