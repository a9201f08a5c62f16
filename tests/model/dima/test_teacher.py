"""``python -m model.dima.teacher`` on a small run: the trained student's KL beside a constant
student's, and a refusal for a run that did not distil."""

import re

import pytest

from model.dima.teacher import main
from tests.model.dima.test_train_dima import run


def test_the_teacher_report_compares_the_student_with_a_constant(tmp_path, mllm_world, encoder_ckpt, mllm_run,
                                                                  capsys):  # fmt: skip
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "dima", "--no-edit", "--no-recon")
    assert main(["--checkpoint", str(out / "checkpoint.pt"), "--data", str(mllm_world), "--split", "train",
                 "--frames", "6"]) == 0  # fmt: skip
    line = capsys.readouterr().out
    kl = re.search(r"trained student ([\d.]+), of one distribution for every frame ([\d.]+)", line)
    assert line.startswith("6 train frames") and kl and all(float(k) >= 0 for k in kl.groups())
    assert "varies from frame to frame" in line


def test_a_run_without_distillation_is_refused(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "control", "--control")
    assert main(["--checkpoint", str(out / "checkpoint.pt"), "--data", str(mllm_world)]) == 2
    with pytest.raises(SystemExit):
        main([])
