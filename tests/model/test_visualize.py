"""Pictures of a plan, and the post-processing they share with the service."""

import numpy as np

from model.postprocess import decode_agents, decode_map
from model.visualize import main


def test_writes_a_png(small_world, checkpoints, tmp_path):
    out = tmp_path / "plan.png"
    args = ["--checkpoint", str(checkpoints["tiny"]), "--data", str(small_world), "--index", "3",
            "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000


def test_refuses_bad_input(small_world, checkpoints, tmp_path, capsys):
    base = ["--data", str(small_world), "--out", str(tmp_path / "x.png")]
    assert main(["--checkpoint", str(checkpoints["tiny"]), "--index", "999", *base]) == 2
    assert main(["--checkpoint", str(checkpoints["ad_mlp"]), "--index", "0", *base]) == 2
    assert "--index must be in [0, 30)" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_decoding_keeps_confident_queries_best_first():
    logits = np.full((4, 6), -10.0)
    logits[1, 2], logits[3, 0], logits[0, 5] = 3.0, 1.0, -0.5  # scores .95, .73, .38
    boxes = np.zeros((4, 8))
    boxes[:, 3:6] = np.log([4.0, 2.0, 1.5])
    boxes[:, 6], boxes[:, 7] = np.sin(0.3), np.cos(0.3)
    agents = decode_agents(logits, boxes, np.zeros((4, 2)), np.zeros((4, 6, 2)), threshold=0.5)
    assert [a["cls"] for a in agents] == [2, 0]
    assert agents[0]["score"] > agents[1]["score"]
    np.testing.assert_allclose(agents[0]["box"][3:], [4.0, 2.0, 1.5, 0.3])
    maps = decode_map(np.array([[0.0, 2.0, -5.0], [-5.0, -5.0, -5.0]]), np.zeros((2, 20, 2)), 0.5)
    assert len(maps) == 1 and maps[0]["cls"] == 1
