"""The dataset on disk: generate -> shards -> reader, determinism, and import hygiene."""

import json
import subprocess
import sys

import numpy as np
import pytest

from model.world.__main__ import main
from model.world.classes import ZERO_SHOT
from model.world.dataset import ARRAY_KEYS, WEIGHTS, SceneRenderer, make_scene
from model.world.reader import WorldReader
from model.world.scenes import FRAMES


@pytest.fixture(scope="module")
def small_world(tmp_path_factory):
    out = tmp_path_factory.mktemp("world")
    for split, num in (("train", 30), ("val", 25)):
        assert (
            main(
                [
                    "generate",
                    "--split",
                    split,
                    "--out",
                    str(out),
                    "--num",
                    str(num),
                    "--image-size",
                    "48x80",
                    "--workers",
                    "1",
                    "--seed",
                    "3",
                ]
            )
            == 0
        )
    return out


def test_generate_round_trips_through_reader(small_world):
    reader = WorldReader(small_world, "val")
    assert len(reader) == 25
    index = json.loads((small_world / "val" / "index.json").read_text())
    assert index["samples"] == 25 and index["image_size"] == [48, 80]
    s = reader[7]
    assert s["images"].shape == (6, 48, 80, 3) and s["images"].dtype == np.uint8
    for k in ARRAY_KEYS:
        assert k in s
    # the reader returns exactly what the generator rendered for that scene and frame
    scene = make_scene("val", s["scene"], 3)
    direct = SceneRenderer((48, 80)).samples(scene)[s["frame"]]
    np.testing.assert_array_equal(direct["images"], s["images"])
    np.testing.assert_array_equal(direct["ego_future"], s["ego_future"])
    assert direct["qa"] == s["qa"] and direct["tags"] == s["tags"]


def test_stats_command(small_world, capsys):
    assert main(["stats", "--data", str(small_world)]) == 0
    out = capsys.readouterr().out
    assert "train: 30 samples" in out and "val: 25 samples" in out and "perception-critical" in out


def test_neighbours_and_batches(small_world):
    reader = WorldReader(small_world, "train")
    assert reader.prev_index[0] == -1 and reader.next_index[0] == 1
    assert reader.next_index[FRAMES - 1] == -1 and reader.prev_index[FRAMES] == -1
    seen = []
    for batch in reader.iter_batches(8, seed=0):
        assert batch["images"].shape[1:] == (6, 48, 80, 3)
        seen += batch["index"].tolist()
    assert sorted(seen) == list(range(len(reader)))


def test_splits_disjoint_and_tags_findable(small_world):
    train, val = WorldReader(small_world, "train"), WorldReader(small_world, "val")
    seeds_t = {m["scene_seed"] for m in train.meta}
    seeds_v = {m["scene_seed"] for m in val.meta}
    assert not seeds_t & seeds_v
    assert all(not set(ZERO_SHOT) & {*m["tags"], m["scenario"]} for m in train.meta)
    assert all(WEIGHTS["train"][tag] == 0 < WEIGHTS["val"][tag] for tag in ZERO_SHOT)
    for tag in ("turning", "overtake"):
        idx = val.indices(tag=tag)
        assert all(tag in val.meta[i]["tags"] for i in idx)


def test_generate_is_deterministic(tmp_path):
    for name in ("a", "b"):
        assert (
            main(
                [
                    "generate",
                    "--split",
                    "val",
                    "--out",
                    str(tmp_path / name),
                    "--num",
                    "10",
                    "--image-size",
                    "32x48",
                    "--workers",
                    "1",
                ]
            )
            == 0
        )
    a = np.load(tmp_path / "a" / "val" / "shard-00000.images.npy")
    b = np.load(tmp_path / "b" / "val" / "shard-00000.images.npy")
    np.testing.assert_array_equal(a, b)


def test_generate_grows_a_split_and_keeps_its_complete_shards(tmp_path, monkeypatch, capsys):
    from model.world import dataset

    args = ["generate", "--split", "val", "--out", str(tmp_path), "--image-size", "32x48", "--workers", "1"]
    assert main([*args, "--num", "4"]) == 0
    first = np.load(tmp_path / "val" / "shard-00000.images.npy")
    # grown: the short shard is remade with the samples it now holds, the same frames first
    assert main([*args, "--num", "6"]) == 0
    grown = np.load(tmp_path / "val" / "shard-00000.images.npy")
    assert grown.shape[0] == 6 and len(WorldReader(tmp_path, "val")) == 6
    np.testing.assert_array_equal(grown[:4], first)

    # asked again for what is there: nothing is rendered
    def refuse(*a, **k):
        raise AssertionError("a complete shard was rendered again")

    monkeypatch.setattr(dataset, "SceneRenderer", refuse)
    assert main([*args, "--num", "6"]) == 0
    # another world into the same split is refused, and the split is left as it was
    assert main([*args, "--num", "6", "--seed", "1"]) == 2
    assert "holds seed 0" in capsys.readouterr().err
    np.testing.assert_array_equal(np.load(tmp_path / "val" / "shard-00000.images.npy"), grown)


def test_bad_arguments_exit_cleanly(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        main(["generate", "--split", "val", "--out", str(tmp_path), "--image-size", "huge"])
    assert err.value.code == 2
    assert "image size must look like" in capsys.readouterr().err
    assert main(["generate", "--split", "val", "--out", str(tmp_path), "--num", "0"]) == 2
    with pytest.raises(FileNotFoundError, match="generate --split val"):
        WorldReader(tmp_path / "nothing", "val")


def test_world_imports_no_torch_and_no_matplotlib():
    code = (
        "import sys, model.world.dataset, model.world.reader, model.world.__main__; "
        "bad = [m for m in ('torch', 'matplotlib', 'PIL', 'scipy') if m in sys.modules]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_frames_command_writes_camera_jpegs(tmp_path, capsys):
    from PIL import Image

    from model.world.camera import CAMERAS

    args = ["frames", "--scene", "2", "--frames", "2", "--image-size", "45x80", "--out", str(tmp_path)]
    assert main(args) == 0
    for k in range(2):
        folder = tmp_path / f"frame{k}"
        assert sorted(p.stem for p in folder.glob("*.jpg")) == sorted(CAMERAS)
        with Image.open(folder / "CAM_FRONT.jpg") as img:
            assert img.format == "JPEG" and img.size == (80, 45)
        meta = json.loads((folder / "meta.json").read_text())
        assert meta["command"] in ("right", "left", "straight") and len(meta["ego_status"]) == 3
        assert meta["stream_id"] == "val-scene2"
    capsys.readouterr()
