"""A small world, a random small stage-1 planner over it, and MLLMs trained on it for a few steps."""

from dataclasses import replace

import pytest
import torch

from model.checkpoint import save_checkpoint
from model.config import TINY
from model.planner import Planner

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
