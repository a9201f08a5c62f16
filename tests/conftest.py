"""Shared fixtures, made once per test session: small generated world splits, and a model
repository of two small exported planners (service, load-test and monitoring tests use it)."""

from dataclasses import replace

import pytest
import torch

from export.__main__ import main as export
from model.checkpoint import save_checkpoint
from model.config import TINY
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
