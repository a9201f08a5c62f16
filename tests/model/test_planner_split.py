"""The planner split into SceneEncoder + PlanningHead: today's shipped checkpoints (written before
the split) load into it and plan what their shipped ONNX graphs (exported before it) plan."""

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from export.graph import example_inputs
from model.checkpoint import load_model

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"


# every shipped planner: each folder with a checkpoint beside its planner.onnx
SHIPPED = sorted(
    p.parent.name for p in ARTIFACTS.glob("*/planner.onnx") if (p.parent / "checkpoint.pt").is_file()
)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoints_plan_as_their_shipped_graphs(name):
    model, _ = load_model(ARTIFACTS / name / "checkpoint.pt")
    inputs = example_inputs(model, batch=3, seed=1)
    sess = ort.InferenceSession(str(ARTIFACTS / name / "planner.onnx"), providers=["CPUExecutionProvider"])
    feed = {i.name: inputs[i.name].numpy() for i in sess.get_inputs()}
    (onnx_traj,) = sess.run(["trajectory"], feed)
    with torch.no_grad():
        out = model(
            **{
                k: inputs.get(k)
                for k in ("images", "ego2img", "command", "ego_status", "prev_bev", "has_prev")
            }
        )
    np.testing.assert_allclose(out["trajectory"].numpy(), onnx_traj, atol=1e-4)


def test_encoder_then_head_is_the_planner_and_plan_from_replans():
    model, _ = load_model(ARTIFACTS / "tiny" / "checkpoint.pt")
    inputs = example_inputs(model, batch=2, seed=2)
    with torch.no_grad():
        whole = model(
            inputs["images"],
            inputs["ego2img"],
            inputs["command"],
            None,
            inputs["prev_bev"],
            inputs["has_prev"],
        )
        enc = model.encoder(inputs["images"], inputs["ego2img"], inputs["prev_bev"], inputs["has_prev"])
        plan = model.head(enc, inputs["command"])
        again = model.head.plan_from(whole["p_vis"], inputs["command"])
    torch.testing.assert_close(plan["trajectory"], whole["trajectory"])
    torch.testing.assert_close(again["trajectories"], whole["trajectories"])
    assert set(whole) >= {"bev_tokens", "ego_tokens", "agent_tokens", "map_tokens", "p_vis"}
