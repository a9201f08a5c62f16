"""Training: it learns (overfits a handful of samples), a resumed run continues exactly, and the
checkpoint names the split it trained on."""

import json
import os
import subprocess
import sys
from dataclasses import replace

import pytest
import torch

from model.admlp import ADMLP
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
    log = (tmp_path / "split" / "metrics.jsonl").read_text().splitlines()
    steps = [json.loads(line)["step"] for line in log]
    assert steps == sorted(set(steps)) and steps[-1] == 6  # one row per logged step, across the resume
    clock = [json.loads(line)["elapsed_s"] for line in log]  # the run's training time, every sitting
    assert clock == sorted(clock) and clock[0] >= 0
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
    assert main(_args(data, tmp_path / "z", "--steps", "1", "--init-from", str(tmp_path / "none.pt"))) == 2
    assert "--init-from: no checkpoint" in capsys.readouterr().err


def test_ad_mlp_trains_by_the_same_command(data, tmp_path):
    args = ["--config", "ad_mlp", "--data", str(data), "--out", str(tmp_path), "--batch-size", "4",
            "--workers", "0", "--steps", "150", "--lr", "2e-3"]  # fmt: skip
    assert main(args) == 0
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    # no perception losses: it has no eyes
    assert set(rows[0]) == {"step", "elapsed_s", "loss", "lr", "plan_l1"}
    assert rows[-1]["plan_l1"] < 0.5 * rows[0]["plan_l1"]
    model, _ = load_model(tmp_path / "checkpoint.pt")
    assert isinstance(model, ADMLP) and not model.training
    assert main([*args[:6], "--out", str(tmp_path / "y"), "--ego-status"]) == 2


def test_ddp_two_processes(data, tmp_path):
    """torchrun with 2 gloo processes: both ranks step together and stop together, even when
    only rank 0's clock decides (--minutes 0 stops after the first step)."""
    for out, extra in (("steps", ["--steps", "4"]), ("clock", ["--steps", "50", "--minutes", "0"])):
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "model.train", *_args(data, tmp_path / out, *extra)]  # fmt: skip
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
        assert run.returncode == 0, run.stderr[-3000:]
    assert load_model(tmp_path / "steps" / "checkpoint.pt")[1]["step"] == 4
    assert load_model(tmp_path / "clock" / "checkpoint.pt")[1]["step"] == 1


def test_slim_checkpoint_keeps_the_model_only(data, tmp_path):
    from model.checkpoint import main as checkpoint_cli

    assert main(_args(data, tmp_path / "run", "--steps", "2")) == 0
    src, dst = tmp_path / "run" / "checkpoint.pt", tmp_path / "ship" / "tiny.pt"
    assert checkpoint_cli([str(src), str(dst)]) == 0
    a, full = load_model(src)
    b, slim = load_model(dst)
    assert "optimizer" not in slim and slim["step"] == full["step"] == 2 and b.cfg == a.cfg
    index = json.loads((data / "train" / "index.json").read_text())  # which frames it learnt, shipped
    assert slim["args"]["train_split"] == {"split": "train", "seed": index["seed"],
                                           "image_size": index["image_size"], "samples": 16}  # fmt: skip
    assert dst.stat().st_size < 0.5 * src.stat().st_size
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        torch.testing.assert_close(pa, pb)
    assert checkpoint_cli([str(tmp_path / "none.pt"), str(dst)]) == 2
    named = tmp_path / "ship" / "renamed.pt"
    assert checkpoint_cli([str(src), str(named), "--name", "tiny_long"]) == 0
    c, _ = load_model(named)
    assert c.cfg.name == "tiny_long" and c.cfg == replace(a.cfg, name="tiny_long")


def test_a_fine_tune_on_other_frames_than_its_init_says_so(data, tmp_path, make_world, capsys):
    from model.checkpoint import save_checkpoint, split_note

    assert main(_args(data, tmp_path / "a", "--steps", "2")) == 0
    init = tmp_path / "a" / "checkpoint.pt"
    state = load_model(init)[1]
    learnt = state["args"]["train_split"]
    assert split_note(init, state, learnt) is None
    assert split_note(init, state, learnt | {"samples": 8}) == (
        f"note: {init} learnt 16 train frames of world seed {learnt['seed']} at "
        f"{learnt['image_size'][0]}x{learnt['image_size'][1]}; this run trains on 8 train frames of world "
        f"seed {learnt['seed']} at {learnt['image_size'][0]}x{learnt['image_size'][1]}"
    )
    model, _ = load_model(init)
    save_checkpoint(tmp_path / "old.pt", model.cfg, model, step=2, args={"data": "data/world"})
    old = load_model(tmp_path / "old.pt")[1]
    assert split_note(tmp_path / "old.pt", old, learnt) is None  # a checkpoint from before the record
    capsys.readouterr()
    fewer = make_world("train", 8)
    assert main(_args(fewer, tmp_path / "b", "--steps", "1", "--init-from", str(init))) == 0
    assert "this run trains on 8 train frames" in capsys.readouterr().err


def test_fine_tune_from_a_checkpoint_without_odometry(data, tmp_path, capsys):
    """Stage 1, then a fine-tune that adds the visual odometry, from the weights they share."""
    from dataclasses import replace

    from model.checkpoint import build
    from model.config import TINY
    from model.train import init_from

    assert main(_args(data, tmp_path / "plain", "--steps", "2")) == 0
    plain, _ = load_model(tmp_path / "plain" / "checkpoint.pt")
    assert plain.odometry is None
    model, _ = build(replace(TINY, odometry=True))
    init_from(model, str(tmp_path / "plain" / "checkpoint.pt"))
    err = capsys.readouterr().err
    assert "new:" in err and "head.motion_embed" in err and "encoder.odometry.log_temperature" in err
    theirs = plain.state_dict()
    for name, tensor in model.state_dict().items():
        if name in theirs:
            torch.testing.assert_close(tensor, theirs[name], msg=name)
    ckpt = str(tmp_path / "plain" / "checkpoint.pt")
    assert main(_args(data, tmp_path / "odo", "--steps", "2", "--odometry", "--init-from", ckpt)) == 0
    tuned, _ = load_model(tmp_path / "odo" / "checkpoint.pt")
    assert tuned.odometry is not None and tuned.cfg.odometry
