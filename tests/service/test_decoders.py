"""The JPEG decoder comparison runs on real camera JPEGs and plans them with the exported graph."""

import json

from model.world.camera import CAMERAS
from service.decoders import main


def test_decoders_compare_speed_pixels_and_plans(model_repo, scene_jpegs, tmp_path, capsys):
    root = tmp_path / "frames"
    for k, frame in enumerate(scene_jpegs[:2]):
        (root / f"frame{k}").mkdir(parents=True)
        for cam in CAMERAS:
            (root / f"frame{k}" / f"{cam}.jpg").write_bytes(frame[cam])
    out = tmp_path / "decoders.json"
    assert main(["--frames", str(root), "--model_dir", str(model_repo), "--runs", "3", "--threads", "1",
                 "--json", str(out)]) == 0  # fmt: skip
    rows = {r["decoder"]: r for r in json.loads(out.read_text())["rows"]}
    assert json.loads(out.read_text())["frames"] == 2
    served = rows["simplejpeg (service)"]  # the service's decoder: PIL's scaled pixels, to the bit
    assert served["px_max"] == 0 and served["plan_max_m"] == 0.0
    assert all(r["one_thread_ms"] > 0 and r["two_threads_ms"] > 0 for r in rows.values())
    assert rows["PIL full + resize"]["px_max"] > 0  # no DCT scaling: other pixels, so the check can fail
    assert "| PyTurboJPEG |" in capsys.readouterr().out  # measured, or why it is not available


def test_refuses_an_empty_frames_folder(model_repo, tmp_path, capsys):
    assert main(["--frames", str(tmp_path), "--model_dir", str(model_repo)]) == 2
    assert "no frame*/CAM_*.jpg sets" in capsys.readouterr().err
