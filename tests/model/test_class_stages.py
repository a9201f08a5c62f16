"""The class-stage probes: a stage that carries the class scores high and one that does not scores
chance, on agents of scenes the probe was not fitted on; the command runs on a real world."""

from dataclasses import replace

import numpy as np
import torch

from model.checkpoint import save_checkpoint
from model.class_stages import main, probe
from model.config import TINY
from model.planner import Planner
from model.world.classes import AGENT_CLASSES


def test_a_stage_that_carries_the_class_is_told_from_one_that_does_not():
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(len(AGENT_CLASSES)), 100)
    informative = np.eye(len(AGENT_CLASSES))[labels] * 3 + rng.normal(size=(len(labels), 6))
    noise = rng.normal(size=(len(labels), 6))
    train = rng.random(len(labels)) < 0.5
    dist = rng.uniform(0, 30, len(labels))
    got = probe({"informative": informative, "noise": noise}, labels, dist, train)
    assert got["informative"]["balanced_accuracy"] > 0.8
    assert got["noise"]["balanced_accuracy"] < 0.35  # chance is 1/6
    assert set(got["informative"]["recall"]) == set(AGENT_CLASSES)


def test_the_command_probes_a_planner_on_a_world(make_world, tmp_path, capsys):
    data = make_world("val", 30)  # three scenes, two with agents in view: one fits, one scores
    torch.manual_seed(0)
    cfg = replace(TINY, image_size=(32, 48))
    ckpt = tmp_path / "tiny.pt"
    save_checkpoint(ckpt, cfg, Planner(cfg), step=1)
    code = main(
        ["--checkpoint", str(ckpt), "--data", str(data), "--frames", "30", "--json", str(tmp_path / "s.json")]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "| agent token |" in out.out and (tmp_path / "s.json").is_file()
    assert main(["--checkpoint", str(tmp_path / "none.pt"), "--data", str(data)]) == 2
