"""Shared fixtures: small generated world splits, made once per test session and parameters."""

import pytest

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
