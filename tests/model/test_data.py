"""World samples as torch batches."""

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from model.data import INPUT_KEYS, TARGET_KEYS, WorldDataset, collate
from model.world.scenes import FRAMES


@pytest.fixture(scope="module")
def world(make_world):
    return make_world("val", 12)


def test_sample_layout_and_previous_frame(world):
    ds = WorldDataset(str(world), "val")
    s = ds[3]
    assert s["images"].shape == (6, 3, 32, 48) and s["images"].dtype == torch.uint8
    np.testing.assert_array_equal(s["images"].numpy(), ds.reader[3]["images"].transpose(0, 3, 1, 2))
    # the previous keyframe of the same scene, and none for a scene's first frame
    assert s["has_prev"] == 1
    torch.testing.assert_close(s["prev_images"], ds[2]["images"])
    assert ds[0]["has_prev"] == 0 and not ds[0]["prev_images"].any()
    assert ds[FRAMES]["has_prev"] == 0


def test_loader_batches(world):
    loader = DataLoader(WorldDataset(str(world), "val"), batch_size=4, shuffle=True, collate_fn=collate)
    batch = next(iter(loader))
    for k in INPUT_KEYS + TARGET_KEYS + ("has_prev", "prev_images", "index"):
        assert batch[k].shape[0] == 4, k
    assert batch["ego2img"].dtype == torch.float32 and batch["command"].dtype == torch.int64
