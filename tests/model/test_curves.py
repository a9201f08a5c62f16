"""Training curves of run folders: the log reading, the smoothing, the picture and its refusals."""

import json

import numpy as np

from model.curves import main, read_log, trailing_mean


def write_log(folder, records):
    folder.mkdir(parents=True)
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def test_a_resumed_step_keeps_its_later_record(tmp_path):
    # stopped after step 40 with its last checkpoint at 20: steps 40 and 60 are logged again
    write_log(tmp_path / "run", [{"step": s, "loss": 1.0} for s in (20, 40)]
              + [{"step": s, "loss": 2.0} for s in (40, 60)])  # fmt: skip
    log = read_log(tmp_path / "run")
    assert list(log) == [20, 40, 60]
    assert [r["loss"] for r in log.values()] == [1.0, 2.0, 2.0]


def test_trailing_mean_by_hand():
    np.testing.assert_allclose(trailing_mean(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    np.testing.assert_allclose(trailing_mean(np.array([1.0, 3.0, 5.0]), 10), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(trailing_mean(np.array([4.0, 2.0]), 1), [4.0, 2.0])


def test_draws_a_run_beside_its_control(tmp_path):
    rng = np.random.default_rng(0)
    write_log(tmp_path / "control", [{"step": s, "loss": 3 - s / 100, "plan_l1": 1 + rng.random()}
                                     for s in range(20, 401, 20)])  # fmt: skip
    write_log(tmp_path / "dima", [{"step": s, "loss": 4 - s / 100, "plan_l1": 1 + rng.random(),
                                   "distill": 0.1} for s in range(20, 401, 20)])  # fmt: skip
    out = tmp_path / "curves.png"
    runs = ["--run", f"control={tmp_path / 'control'}", "--run", str(tmp_path / "dima")]
    assert main([*runs, "--key", "plan_l1", "--key", "distill", "--window", "5", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


def test_refuses_what_it_cannot_draw(tmp_path, capsys):
    write_log(tmp_path / "run", [{"step": 20, "loss": 1.0}])
    out = tmp_path / "x.png"
    assert main(["--run", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert main(["--run", str(tmp_path / "run"), "--key", "distill", "--out", str(out)]) == 2
    assert main(["--run", str(tmp_path / "run"), "--window", "0", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no training log at" in err and "no run logs distill; they log: loss, step" in err
    assert "--window must be at least 1" in err
    assert not out.exists()
