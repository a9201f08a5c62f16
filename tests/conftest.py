"""Shared fixtures, made once per test session: small generated world splits, a model repository
of two small exported planners (service, load-test and monitoring tests use it), and a small MLLM
trained for a few steps, shipped and exported (model, export and service tests)."""

from dataclasses import replace

import pytest
import torch

from export.__main__ import main as export
from export.mllm import main as export_mllm
from model.checkpoint import save_checkpoint
from model.config import TINY
from model.mllm.ship import main as ship_mllm
from model.planner import Planner
from model.world.__main__ import main as world_cli


@pytest.fixture(scope="session")
def make_world(tmp_path_factory):
    """``make_world(split, num, seed=0, size="32x48")`` -> dataset folder holding that split."""
    made = {}

    def make(split: str, num: int, seed: int = 0, size: str = "32x48"):
        key = (split, num, seed, size)
        if key not in made:
            out = tmp_path_factory.mktemp("world")
            args = ["generate", "--split", split, "--out", str(out), "--num", str(num), "--image-size", size,
                    "--workers", "1", "--seed", str(seed)]  # fmt: skip
            assert world_cli(args) == 0
            made[key] = out
        return made[key]

    return make


@pytest.fixture(scope="session")
def model_repo(tmp_path_factory):
    """``tiny`` (temporal, vision only, with the visual odometry) and ``base`` (the "+" variant:
    it needs the ego status), both at 32x48, exported with ``python -m export``."""
    root = tmp_path_factory.mktemp("artifacts")
    small = replace(TINY, image_size=(32, 48))
    tiny, base = replace(small, odometry=True), replace(small, name="base", use_ego_status=True)
    for name, cfg in (("tiny", tiny), ("base", base)):
        torch.manual_seed(0)
        ckpt = root / f"{name}.pt"
        save_checkpoint(ckpt, cfg, Planner(cfg), step=1)
        assert export(["--checkpoint", str(ckpt), "--out", str(root / name)]) == 0
    return root


SMALL_LM = [
    "--lm-hidden",
    "64",
    "--lm-layers",
    "2",
    "--lm-heads",
    "2",
    "--lm-ffn",
    "128",
    "--vocab-size",
    "400",
]


@pytest.fixture(scope="session")
def mllm_world(make_world):
    return make_world("train", 16)


@pytest.fixture(scope="session")
def encoder_ckpt(tmp_path_factory):
    cfg = replace(TINY, image_size=(32, 48))
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("encoder") / "tiny.pt"
    save_checkpoint(path, cfg, Planner(cfg), step=1)
    return path


@pytest.fixture(scope="session")
def mllm_run(mllm_world, encoder_ckpt, tmp_path_factory):
    """An MLLM trained for a few steps over the random encoder: its checkpoint.pt."""
    from model.train_mllm import main

    out = tmp_path_factory.mktemp("mllm")
    args = ["--init-from", str(encoder_ckpt), "--data", str(mllm_world), "--out", str(out),
            "--batch-size", "4", "--workers", "0", "--steps", "3", *SMALL_LM]  # fmt: skip
    assert main(args) == 0
    return out / "checkpoint.pt"


@pytest.fixture(scope="session")
def dima_run(mllm_world, encoder_ckpt, mllm_run, tmp_path_factory):
    """Stage 2 trained for two steps with every task, from the random encoder and the few-step
    MLLM: its checkpoint.pt."""
    from model.train_dima import main

    out = tmp_path_factory.mktemp("dima")
    args = ["--init-from", str(encoder_ckpt), "--init-mllm", str(mllm_run), "--data", str(mllm_world),
            "--out", str(out), "--batch-size", "2", "--workers", "0", "--steps", "2"]  # fmt: skip
    assert main(args) == 0
    return out / "checkpoint.pt"


@pytest.fixture(scope="session")
def dual_repo(dima_run, tmp_path_factory):
    """A model repository serving the two-step DiMA model as ``dima_tiny``: its planner exported with
    ``python -m export``, then ``dual.onnx`` added with ``python -m export.dual``."""
    from export.dual import main as export_dual
    from model.dima.checkpoint import load_dima, save_parts

    root = tmp_path_factory.mktemp("dual_repo")
    model, tokenizer, state = load_dima(dima_run)
    save_parts(model, tokenizer, state["step"], root / "dima_tiny.pt", None)
    assert export(["--checkpoint", str(root / "dima_tiny.pt"), "--out", str(root / "dima_tiny")]) == 0
    assert export_dual(["--checkpoint", str(dima_run), "--out", str(root / "dima_tiny")]) == 0
    return root


@pytest.fixture(scope="session")
def mllm_repo(mllm_run, encoder_ckpt, tmp_path_factory):
    """A model repository serving the few-step MLLM: ``tiny`` (its encoder, exported with
    ``python -m export``) and ``mllm`` (shipped, then exported with ``python -m export.mllm``)."""
    root = tmp_path_factory.mktemp("mllm_repo")
    assert export(["--checkpoint", str(encoder_ckpt), "--out", str(root / "tiny")]) == 0
    assert ship_mllm(["--checkpoint", str(mllm_run), "--out", str(root / "mllm")]) == 0
    assert export_mllm(["--model", str(root / "mllm")]) == 0
    return root
