"""ONNX export: the graph matches PyTorch on every path, the manifest describes it, bad input is refused.

Tolerance: trajectories within 1e-3 m (PARITY_TOL_M); in practice float32 rounding, ~1e-6 m.
"""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from export.__main__ import main
from export.exporter import PARITY_TOL_M, export_onnx, parity, session
from export.graph import PlanGraph, example_inputs, input_names, output_names
from export.manifest import sha256
from model.checkpoint import save_checkpoint
from model.config import TINY
from model.planner import Planner

SMALL = replace(TINY, image_size=(32, 48))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """With the visual odometry, so its ops (grid_sample of the ground map, the correlation) are
    held to parity too."""
    torch.manual_seed(0)
    planner = Planner(replace(SMALL, odometry=True)).eval()
    path = export_onnx(planner, tmp_path_factory.mktemp("onnx") / "planner.onnx")
    return planner, path


def test_parity_batch_and_temporal_paths(exported):
    planner, path = exported
    diffs = parity(planner, path)
    cases = {f"batch{b}/{c}" for b in (1, 3) for c in ("first", "prev")}
    assert set(diffs) == {f"{c}/{o}" for c in cases for o in ("trajectory", "bev")}
    assert max(diffs.values()) < PARITY_TOL_M


def test_graph_has_dynamic_batch_and_uint8_images(exported):
    planner, path = exported
    sess = session(path)
    inputs = {i.name: i for i in sess.get_inputs()}
    assert tuple(inputs) == input_names(planner) == ("images", "ego2img", "command", "prev_bev", "has_prev")
    assert inputs["images"].type == "tensor(uint8)" and inputs["images"].shape[0] == "batch"
    assert tuple(o.name for o in sess.get_outputs()) == output_names(planner)
    assert output_names(planner)[-1] == "ego_motion"  # the odometry's reading is served too
    feed = {k: v.numpy() for k, v in example_inputs(planner, batch=5).items()}
    assert sess.run(["trajectory"], feed)[0].shape == (5, 6, 2)


def test_ego_status_variant_without_temporal_inputs(tmp_path):
    torch.manual_seed(0)
    planner = Planner(replace(SMALL, use_ego_status=True, temporal=False)).eval()
    path = export_onnx(planner, tmp_path / "plus.onnx")
    assert tuple(i.name for i in session(path).get_inputs()) == ("images", "ego2img", "command", "ego_status")
    assert max(parity(planner, path).values()) < PARITY_TOL_M


def test_cli_writes_graph_and_manifest(tmp_path, capsys):
    torch.manual_seed(0)
    planner = Planner(SMALL)
    ckpt = tmp_path / "ckpt.pt"
    save_checkpoint(ckpt, SMALL, planner, step=7, args={"config": "tiny"})
    out = tmp_path / "tiny"
    assert main(["--checkpoint", str(ckpt), "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"]["planner.onnx"] == sha256(out / "planner.onnx")
    assert manifest["cameras"][0] == "CAM_FRONT" and manifest["image_size"] == [32, 48]
    assert manifest["temporal"] and not manifest["uses_ego_status"]
    assert [i["name"] for i in manifest["inputs"]] == list(input_names(planner))
    assert manifest["training"]["step"] == 7 and manifest["version"].startswith("tiny-step7-")
    assert max(manifest["export"]["parity"].values()) < PARITY_TOL_M
    # the optimised graph answers as the model does
    sess = session(out / "planner.onnx")
    inputs = example_inputs(planner.eval(), batch=2)
    with torch.no_grad():
        ref = PlanGraph(planner)(**inputs)[0].numpy()
    got = sess.run(["trajectory"], {k: v.numpy() for k, v in inputs.items()})[0]
    np.testing.assert_allclose(got, ref, atol=PARITY_TOL_M)
    capsys.readouterr()


def test_cli_refuses_bad_input(tmp_path, capsys):
    assert main(["--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x")]) == 2
    from model.admlp import ADMLP, ADMLPConfig

    save_checkpoint(tmp_path / "mlp.pt", ADMLPConfig(), ADMLP(ADMLPConfig()))
    assert main(["--checkpoint", str(tmp_path / "mlp.pt"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "not a vision planner" in err


def test_seeded_agent_queries_export_with_parity(tmp_path):
    """``topk`` over the heatmap and the gathers it drives hold to parity in ONNX Runtime."""
    torch.manual_seed(0)
    planner = Planner(replace(SMALL, heatmap_queries=True)).eval()
    path = export_onnx(planner, tmp_path / "seeded.onnx")
    assert max(parity(planner, path).values()) < PARITY_TOL_M


def test_refined_agent_queries_export_with_parity(tmp_path):
    """The refinement's distance-biased cross-attention (a 3-D float mask) holds to parity."""
    torch.manual_seed(0)
    planner = Planner(replace(SMALL, agent_refine=2))
    with torch.no_grad():
        planner.encoder.refine.gates.fill_(0.5)  # open, so the biased layers count in the plans
    path = export_onnx(planner.eval(), tmp_path / "refined.onnx")
    assert max(parity(planner, path).values()) < PARITY_TOL_M


def test_agent_queries_that_look_at_the_cameras_export_with_parity(tmp_path):
    """The image lookup's per-frame projection (a batched einsum) and its grid_sample hold to parity."""
    torch.manual_seed(0)
    planner = Planner(replace(SMALL, agent_refine=1, agent_image_lookup=True))
    with torch.no_grad():
        planner.encoder.refine.gates.fill_(1.0)
        for look in planner.encoder.refine.lookups:  # non-zero, so the lookup counts in the plans
            torch.nn.init.normal_(look.proj.weight, std=0.05)
    path = export_onnx(planner.eval(), tmp_path / "looking.onnx")
    assert max(parity(planner, path).values()) < PARITY_TOL_M
