"""Stage 2's trainer end to end on a small world: every task runs and its losses are finite, the
control trains the planner alone, a resumed run reproduces the next step, and the parts ship."""

import json

import pytest
import torch

from model.checkpoint import load_model
from model.dima.checkpoint import load_dima, save_parts
from model.mllm.checkpoint import load_mllm
from model.planner import Planner
from model.train_dima import main

ALL = {"plan_l1", "lm_ce", "llm_plan_l1", "distill", "future", "recon", "edit_plan", "edit_ce", "dual_plan"}


def run(tmp_path, world, encoder, mllm, name, *extra):
    out = tmp_path / name
    args = ["--init-from", str(encoder), "--init-mllm", str(mllm), "--data", str(world), "--out", str(out),
            "--batch-size", "2", "--workers", "0", "--steps", "2", *extra]  # fmt: skip
    assert main(args) == 0
    return out


def logged(out) -> list[dict]:
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_every_task_trains(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "dima")
    rows = logged(out)
    assert [r["step"] for r in rows] == [1, 2]
    assert set(rows[-1]) >= ALL and all(torch.isfinite(torch.tensor(rows[-1][k])) for k in ALL)
    model, _, state = load_dima(out / "checkpoint.pt")
    assert state["step"] == 2 and model.cfg.tasks.edit and model.cfg.name == "dima_tiny"


def test_control_trains_the_planner_alone(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "control", "--control")
    row = logged(out)[-1]
    assert "plan_l1" in row and not (ALL - {"plan_l1"}) & set(row)
    model, _, _ = load_dima(out / "checkpoint.pt")
    start, _, _ = load_mllm(mllm_run)
    lm = dict(model.mllm.lm.named_parameters())
    assert all(torch.equal(p, lm[k]) for k, p in start.lm.named_parameters())  # the MLLM never moved
    planner, _ = load_model(encoder_ckpt)
    moved = [not torch.equal(p, planner.state_dict()[k]) for k, p in model.planner.state_dict().items()
             if p.dtype.is_floating_point]  # fmt: skip
    assert any(moved)
    assert model.cfg.name == "tiny_control"


def test_the_encoder_study_retrains_the_control_on_a_finer_grid(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    planner, _ = load_model(encoder_ckpt)
    nx, ny = planner.cfg.bev_size
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "fine", "--control", "--bev-size", str(2 * nx),
              str(2 * ny), "--name", "tiny_fine_control")  # fmt: skip
    model, _, _ = load_dima(out / "checkpoint.pt")
    assert model.planner.cfg.bev_size == (2 * nx, 2 * ny) and model.cfg.name == "tiny_fine_control"
    pos = model.planner.encoder.lift.pos
    assert pos.shape[1:] == (2 * nx, 2 * ny)
    # the grid's embedding started from the trained one, resampled: its mean barely moved in 2 steps
    old = planner.encoder.lift.pos
    assert torch.allclose(pos.mean((1, 2)), old.mean((1, 2)), atol=0.02)
    # every other weight started from the stage-1 checkpoint (same names, same shapes)
    assert set(model.planner.state_dict()) == set(planner.state_dict())
    # the MLLM reads one grid: the study trains the control alone
    args = ["--init-from", str(encoder_ckpt), "--init-mllm", str(mllm_run), "--data", str(mllm_world),
            "--out", str(tmp_path / "refused"), "--bev-size", str(2 * nx), str(2 * ny)]  # fmt: skip
    assert main(args) == 2


def test_the_agent_class_weight_is_the_runs_own_and_weighs_its_loss(
    tmp_path, mllm_world, encoder_ckpt, mllm_run
):
    plain = logged(run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "plain", "--control"))[0]
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "cls3", "--control", "--agent-cls-weight", "3")
    heavy = logged(out)[0]
    assert heavy["agent_cls"] == pytest.approx(plain["agent_cls"])  # the same first batch and weights
    assert heavy["loss"] - plain["loss"] == pytest.approx(2 * plain["agent_cls"], rel=1e-4)
    model, _, _ = load_dima(out / "checkpoint.pt")  # stored, so a resumed run weighs the same
    assert model.planner.cfg.weights.agent_cls == 3.0


def test_the_refinement_study_starts_from_the_trained_layer(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    study = ("--control", "--agent-refine", "2", "--agent-image-lookup")
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "refine", *study)
    assert any(k.startswith("aux1.") for k in logged(out)[-1])  # every stage is supervised
    model, _, _ = load_dima(out / "checkpoint.pt")
    enc = model.planner.encoder
    assert model.planner.cfg.agent_refine == 2 and len(enc.refine.layers) == 2
    assert model.planner.cfg.agent_image_lookup and len(enc.refine.lookups) == 2
    # the lookup runs in the refinement layers: without them, refused with a message
    args = ["--init-from", str(encoder_ckpt), "--init-mllm", str(mllm_run), "--data", str(mllm_world),
            "--out", str(tmp_path / "refused"), "--control", "--agent-image-lookup"]  # fmt: skip
    assert main(args) == 2
    planner, _ = load_model(encoder_ckpt)
    trained = planner.encoder.agents.layers[-1].state_dict()
    start = enc.refine.layers[0].state_dict()  # two small steps from the copy: still near it
    assert all(torch.allclose(start[k], v, atol=0.01) for k, v in trained.items())


def test_the_encoder_study_retrains_the_control_on_larger_cameras(
    tmp_path, make_world, encoder_ckpt, mllm_run
):
    larger = make_world("train", 16, size="48x64")
    args = ["--init-from", str(encoder_ckpt), "--init-mllm", str(mllm_run), "--data", str(larger),
            "--batch-size", "2", "--workers", "0", "--steps", "2"]  # fmt: skip
    # the data's cameras are not the planner's: refused unless asked for, and only for the control
    assert main([*args, "--control", "--out", str(tmp_path / "unasked")]) == 2
    assert main([*args, "--image-size", "48", "64", "--out", str(tmp_path / "mllm")]) == 2
    assert main([*args, "--control", "--image-size", "32", "48", "--out", str(tmp_path / "wrong")]) == 2
    out = run(tmp_path, larger, encoder_ckpt, mllm_run, "larger", "--control", "--image-size", "48", "64")
    model, _, _ = load_dima(out / "checkpoint.pt")
    assert model.planner.cfg.image_size == (48, 64)  # what the export and the service will resize to
    planner, _ = load_model(encoder_ckpt)
    assert {k: v.shape for k, v in model.planner.state_dict().items()} == {
        k: v.shape for k, v in planner.state_dict().items()
    }  # no weight depends on the image size


def test_resume_reproduces_the_next_step(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    straight = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "straight")
    stopped = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "stopped", "--stop-at", "1")
    assert load_dima(stopped / "checkpoint.pt")[2]["step"] == 1
    run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "stopped", "--resume")
    a, b = logged(straight)[-1], logged(stopped)[-1]
    assert b["step"] == 2 and b["loss"] == pytest.approx(a["loss"], rel=1e-5)
    wa = load_dima(straight / "checkpoint.pt")[0].state_dict()
    wb = load_dima(stopped / "checkpoint.pt")[0].state_dict()
    assert all(torch.allclose(wa[k], wb[k], atol=1e-6) for k in wa)


def test_the_parts_ship_as_a_planner_and_an_mllm(tmp_path, mllm_world, encoder_ckpt, mllm_run):
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "ship", "--no-edit", "--no-recon")
    model, tokenizer, state = load_dima(out / "checkpoint.pt")
    save_parts(model, tokenizer, state["step"], tmp_path / "planner.pt", tmp_path / "mllm.pt")
    planner, pstate = load_model(tmp_path / "planner.pt")
    assert isinstance(planner, Planner) and pstate["config"]["name"] == "dima_tiny"
    mllm, _, _ = load_mllm(tmp_path / "mllm.pt")
    for k, v in model.planner.state_dict().items():
        assert torch.equal(planner.state_dict()[k], v) and torch.equal(mllm.planner.state_dict()[k], v)
    assert model.mllm.cfg.name != "dima_tiny_mllm"  # shipping left the live model as it was


def test_bad_paths_exit_2(tmp_path, mllm_world, encoder_ckpt):
    args = ["--init-from", str(encoder_ckpt), "--init-mllm", str(tmp_path / "none.pt"),
            "--data", str(mllm_world), "--out", str(tmp_path / "x")]  # fmt: skip
    assert main(args) == 2


def test_the_privileged_teacher_reads_the_true_status_at_plan_and_only_there(
    tmp_path, mllm_world, encoder_ckpt, mllm_run, capsys
):
    with pytest.raises(SystemExit, match="--no-dual"):  # dual would hand the status to the vision head
        run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "dual", "--privileged-teacher")
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "priv", "--privileged-teacher", "--no-dual")
    model, _, _ = load_dima(out / "checkpoint.pt")
    assert model.cfg.privileged_teacher and model.privileged.status.weight.abs().sum() > 0  # it trained
    model.eval()
    torch.manual_seed(0)
    planner_cfg, b = model.planner.cfg, 2
    h, w = planner_cfg.image_size
    images = torch.rand(b, 6, 3, h, w)
    ego2img = torch.eye(4).expand(b, 6, 4, 4).clone()
    with torch.no_grad():
        beam = model.beam(model.planner(images, ego2img, torch.tensor([0, 2])))
        slow, fast = (model.read(beam, labels={"ego_status": torch.tensor([[v, 0.0, 0.0]] * b)})
                      for v in (1.0, 12.0))  # fmt: skip
    plan_at = 1 + model.mllm.cfg.scene_tokens
    assert torch.equal(slow["hidden"][:, :plan_at], fast["hidden"][:, :plan_at])  # causal: the scene as read
    assert not torch.allclose(slow["ego_features"], fast["ego_features"])  # the teacher knows the speed
    from model.evaluate import main as evaluate  # its MLLM branch is no camera planner: refused

    args = ["--checkpoint", str(out / "checkpoint.pt"), "--data", str(mllm_world), "--split", "train"]
    assert evaluate([*args, "--branch", "mllm"]) == 2
    assert "--branch vision" in capsys.readouterr().err


def test_the_agents_teacher_trains_its_summary_reads_no_status_and_keeps_its_weight(
    tmp_path, mllm_world, encoder_ckpt, mllm_run
):
    with pytest.raises(SystemExit, match="--no-dual"):
        run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "dual", "--privileged-agents")
    extra = ("--privileged-agents", "--no-dual", "--distill-weight", "3")
    out = run(tmp_path, mllm_world, encoder_ckpt, mllm_run, "agents", *extra)
    model, _, _ = load_dima(out / "checkpoint.pt")
    assert model.cfg.privileged_agents and not model.cfg.privileged_teacher
    assert model.cfg.weights.distill == 3.0 and model.cfg.weights.recon == 1.0  # stored, the rest as default
    assert model.privileged.status is None and model.privileged.agents.out.weight.abs().sum() > 0
