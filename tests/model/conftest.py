"""Checkpoints trained for a few steps on the small world, shared by the evaluation tests."""

import pytest

from model.train import main as train


@pytest.fixture(scope="session")
def small_world(make_world):
    """A folder holding small train and val splits (val: 3 scenes of 10 keyframes)."""
    train_dir = make_world("train", 16)
    val_dir = make_world("val", 30)
    (train_dir / "val").symlink_to(val_dir / "val", target_is_directory=True)
    return train_dir


@pytest.fixture(scope="session")
def checkpoints(small_world, tmp_path_factory):
    """{"tiny": path, "ad_mlp": path}, each trained for a few steps; Tiny with the visual
    odometry, so evaluation and pictures are tested with it."""
    out = {}
    for config, steps, extra in (("tiny", "3", ["--odometry"]), ("ad_mlp", "20", [])):
        run = tmp_path_factory.mktemp(config)
        args = ["--config", config, "--data", str(small_world), "--out", str(run), "--batch-size", "4",
                "--workers", "0", "--steps", steps, *extra]  # fmt: skip
        assert train(args) == 0
        out[config] = run / "checkpoint.pt"
    return out


@pytest.fixture(scope="session")
def plus_and_reader(small_world, tmp_path_factory):
    """(a Tiny "+" planner trained with the ego status, a motion reader), each for two steps."""
    from model.train_motion import main as train_motion

    run = tmp_path_factory.mktemp("plus")
    args = ["--config", "tiny", "--ego-status", "--data", str(small_world), "--out", str(run / "plus"),
            "--batch-size", "4", "--workers", "0", "--steps", "2"]  # fmt: skip
    assert train(args) == 0
    assert train_motion(["--data", str(small_world), "--out", str(run / "reader"), "--steps", "2",
                         "--batch-size", "4"]) == 0  # fmt: skip
    return run / "plus" / "checkpoint.pt", run / "reader" / "checkpoint.pt"
