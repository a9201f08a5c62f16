"""The simulation and the expert: deterministic, collision-free, on the road, well labelled."""

import numpy as np
import pytest

from model.world.classes import EGO_LENGTH, EGO_WIDTH, SCENARIOS
from model.world.dataset import scene_plan
from model.world.geometry import box_corners, ego_corners, polygons_overlap
from model.world.labels import MAX_AGENTS, RANGE_X, RANGE_Y, SceneLabeller
from model.world.scenes import FRAMES, FUTURE, HISTORY, KEY_STEP, simulate_scene

SAFETY_SEEDS = 12  # per scenario: 96 simulated scenes in all (simulate_scene rejects unsafe runs itself)


def test_same_seed_same_scene():
    a, b = simulate_scene("overtake", 11), simulate_scene("overtake", 11)
    np.testing.assert_array_equal(a.log.ego, b.log.ego)
    np.testing.assert_array_equal(a.log.agents, b.log.agents)
    c = simulate_scene("overtake", 12)
    assert not np.array_equal(a.log.ego, c.log.ego)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_expert_future_is_safe_and_on_road(scenario):
    """Every labelled future: the ego box against every agent box at each future keyframe and at
    each 0.1 s step between them, and its corners inside the road."""
    for seed in range(SAFETY_SEEDS):
        scene = simulate_scene(scenario, 1000 + seed)
        log, rm = scene.log, scene.setup.layout.road_map
        size = np.array([a.size for a in scene.agents]).reshape(-1, 3)
        lo = int(scene.frame_steps[0])
        hi = int(scene.frame_steps[-1]) + FUTURE * KEY_STEP
        ec = ego_corners(log.ego[lo : hi + 1, 0], log.ego[lo : hi + 1, 1], log.ego[lo : hi + 1, 2])
        assert rm.drivable(ec, margin=0.05).all(), f"{scenario} seed {seed}: ego off the road"
        if len(size):
            ag = log.agents[lo : hi + 1]
            ac = box_corners(ag[..., 0], ag[..., 1], size[:, 0], size[:, 1], ag[..., 2])
            assert not polygons_overlap(ec[:, None], ac).any(), f"{scenario} seed {seed}: collision"


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_labels_shapes_and_range(scenario):
    scene = simulate_scene(scenario, 5)
    lab = SceneLabeller(scene)
    for k in range(FRAMES):
        d = lab.labels(k)
        assert d["ego_history"].shape == (HISTORY, 2) and d["ego_future"].shape == (FUTURE, 2)
        assert d["agent_boxes"].shape == (MAX_AGENTS, 7)
        m = d["agent_mask"]
        assert (np.abs(d["agent_boxes"][m, 0]) <= RANGE_X).all() and (
            np.abs(d["agent_boxes"][m, 1]) <= RANGE_Y
        ).all()
        mp = d["map_points"][d["map_mask"]]
        assert (np.abs(mp[..., 0]) <= RANGE_X + 1e-4).all() and (np.abs(mp[..., 1]) <= RANGE_Y + 1e-4).all()
        assert not d["agent_boxes"][~m].any()
        # the future at 0.5 s starts where the ego is heading, the history lies behind it
        step = int(scene.frame_steps[k])
        np.testing.assert_allclose(
            np.linalg.norm(d["ego_future"][0]),
            np.linalg.norm(scene.log.ego[step + KEY_STEP, :2] - scene.log.ego[step, :2]),
            atol=1e-4,
        )
        assert d["command"] in (0, 1, 2)


def test_scenario_tags_show_up():
    tags = {
        "turning": simulate_scene("turning", 2),
        "overtake": simulate_scene("overtake", 2),
        "three_point_turn": simulate_scene("three_point_turn", 2),
        "resume_from_stop": simulate_scene("resume_from_stop", 2),
    }
    for tag, scene in tags.items():
        lab = SceneLabeller(scene)
        assert any(tag in lab.labels(k)["tags"] for k in range(FRAMES)), tag


def test_three_point_turn_reverses_and_comes_back():
    scene = simulate_scene("three_point_turn", 4)
    v = scene.log.ego_v
    assert v.min() < -0.5, "the manoeuvre has a reversing phase"
    a, b = scene.log.events["three_point_turn"]
    end_yaw = scene.log.ego[int(round(b / 0.1)) + 5, 2]
    assert abs(np.angle(np.exp(1j * (end_yaw - np.pi)))) < np.deg2rad(15)


def test_no_three_point_turn_in_training_plan():
    plans = [scene_plan("train", i, 0)[0] for i in range(3000)]
    assert "three_point_turn" not in plans
    assert {p for p in plans} == set(SCENARIOS) - {"three_point_turn"}


def test_split_seeds_disjoint():
    train = {scene_plan("train", i, s)[1] for s in range(3) for i in range(5000)}
    val = {scene_plan("val", i, s)[1] for s in range(3) for i in range(5000)}
    assert not train & val


def test_ego_dimensions_match_design():
    assert (EGO_LENGTH, EGO_WIDTH) == (4.084, 1.85)


def _digest(cases) -> str:
    import hashlib

    h = hashlib.sha256()
    for scenario, seed in cases:
        scene = simulate_scene(scenario, seed)
        h.update(scene.log.ego.tobytes() + scene.log.agents.tobytes())
    return h.hexdigest()


def test_same_scene_in_another_process():
    """Nothing may depend on the process (object ids, hash seeds): the data must reproduce."""
    import subprocess
    import sys

    cases = [(scenario, 3) for scenario in SCENARIOS]  # one scene of each: every scenario's builder
    code = f"from tests.world.test_scenes import _digest; print(_digest({cases}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _digest(cases)
