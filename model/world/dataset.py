"""Dataset splits on disk: generation into shards, and a reader that streams them.

A split is a folder ``DIR/<split>/`` holding ``index.json`` and shards of ``SCENES_PER_SHARD``
scenes each: ``shard-NNNNN.images.npy`` (uint8 [n, 6, H, W, 3], memory-mapped by the reader),
``shard-NNNNN.labels.npz`` (the fixed-size label arrays, stacked) and ``shard-NNNNN.meta.jsonl``
(one line a sample: scene, frame, scenario, layout, tags, perception-critical flag, QA).
A shard is written under a temporary name and renamed when whole, so an interrupted
``generate`` resumes where it stopped.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.world.camera import CameraRig
from model.world.classes import SCENARIOS, TAGS
from model.world.geometry import to_frame
from model.world.labels import SceneLabeller
from model.world.qa import make_qa
from model.world.render import render
from model.world.scenes import FRAMES, Scene, SceneRejected, critical, simulate_scene
from model.world.shapes import agent_parts, transform_parts
from model.world.style import sample_style

SPLITS = {"train": 0, "val": 1}
DEFAULT_NUM = {"train": 20_000, "val": 3_000}
SCENES_PER_SHARD = 25
ARRAY_KEYS = (
    "ego2img",
    "command",
    "ego_status",
    "ego_history",
    "ego_future",
    "ego_future_mask",
    "agent_boxes",
    "agent_cls",
    "agent_vel",
    "agent_future",
    "agent_future_mask",
    "agent_mask",
    "map_points",
    "map_cls",
    "map_mask",
)
RENDER_RADIUS = 110.0  # m; agents farther away are below a pixel at model sizes
# Scenario mix per split. Training never sees a three-point turn (the zero-shot case); validation
# over-samples the tagged scenarios so that every tagged split has >= 200 frames.
WEIGHTS = {
    "train": {
        "cruise": 0.10,
        "follow": 0.14,
        "lead_braking": 0.15,
        "pedestrian_crossing": 0.15,
        "turning": 0.18,
        "overtake": 0.12,
        "resume_from_stop": 0.16,
        "three_point_turn": 0.0,
    },
    "val": {
        "cruise": 0.05,
        "follow": 0.06,
        "lead_braking": 0.08,
        "pedestrian_crossing": 0.08,
        "turning": 0.17,
        "overtake": 0.12,
        "resume_from_stop": 0.27,
        "three_point_turn": 0.17,
    },
}


def scene_plan(split: str, index: int, seed: int) -> tuple[str, int]:
    """Scenario and simulation seed of scene ``index``; seeds of different splits never meet."""
    scene_seed = (seed * len(SPLITS) + SPLITS[split]) * 10_000_000 + index
    w = WEIGHTS[split]
    names = [n for n in SCENARIOS if w[n] > 0]
    p = np.array([w[n] for n in names])
    scenario = names[int(np.random.default_rng(scene_seed).choice(len(names), p=p / p.sum()))]
    return scenario, scene_seed


def make_scene(split: str, index: int, seed: int) -> Scene:
    scenario, scene_seed = scene_plan(split, index, seed)
    for retry in range(4):
        try:
            return simulate_scene(scenario, scene_seed + retry * 1_000_000_000)
        except SceneRejected:
            continue
    raise SceneRejected(f"scene {index} of {split}: {scenario} failed on every seed")


class SceneRenderer:
    """Turns a simulated scene into its keyframe samples: images, ``ego2img``, labels, QA."""

    def __init__(self, image_size: tuple[int, int]):
        self.rig = CameraRig.build(*image_size)
        self.ego2img = self.rig.ego2img

    def samples(self, scene: Scene, qa: bool = True) -> list[dict]:
        rng = np.random.default_rng([scene.seed, 1])
        style = sample_style(rng)
        labeller = SceneLabeller(scene)
        log, agents = scene.log, scene.agents
        parts = [agent_parts(a.cls, *a.size, np.random.default_rng(a.parts_seed)) for a in agents]
        out = []
        for k in range(FRAMES):
            step = int(scene.frame_steps[k])
            pose = labeller.pose(step)
            visible = []
            if agents:
                xy = to_frame(log.agents[step, :, :2], pose)
                for n in np.flatnonzero(np.hypot(*xy.T) < RENDER_RADIUS):
                    yaw = float(np.angle(np.exp(1j * (log.agents[step, n, 2] - pose[2]))))
                    visible.append(transform_parts(parts[n], float(xy[n, 0]), float(xy[n, 1]), yaw))
            ego_parts = np.concatenate(visible) if visible else np.zeros((0, 10))
            images = render(self.rig, scene.setup.layout.road_map, pose, ego_parts, style, rng)
            sample = {
                "images": images,
                "ego2img": self.ego2img,
                **labeller.labels(k),
                "scenario": scene.setup.scenario,
                "layout": scene.setup.layout.kind,
                "scene_seed": scene.seed,
                "frame": k,
                "critical": critical(scene, step),
            }
            sample["qa"] = make_qa(sample, rng) if qa else []
            out.append(sample)
        return out


@dataclass(frozen=True)
class ShardJob:
    out: str
    split: str
    shard: int
    first_scene: int
    num_samples: int
    seed: int
    image_size: tuple[int, int]


def write_shard(job: ShardJob) -> dict:
    """Simulate, render and write one shard; returns its summary (also stored in the meta file)."""
    root = Path(job.out)
    name = f"shard-{job.shard:05d}"
    meta_path = root / f"{name}.meta.jsonl"
    if meta_path.exists():  # done in an earlier run, kept if it holds as many samples as asked
        metas = [json.loads(line) for line in meta_path.read_text().splitlines()]
        if len(metas) == job.num_samples:  # a split's short last shard is remade when it grows
            return _summary(metas)
    renderer = SceneRenderer(job.image_size)
    samples: list[dict] = []
    scene = job.first_scene
    while len(samples) < job.num_samples:
        samples += renderer.samples(make_scene(job.split, scene, job.seed))[: job.num_samples - len(samples)]
        scene += 1
    images = np.stack([s["images"] for s in samples])
    np.save(root / f"{name}.images.tmp.npy", images)
    np.savez(root / f"{name}.labels.tmp.npz", **{k: np.stack([s[k] for s in samples]) for k in ARRAY_KEYS})
    metas = [
        {
            "scene": int(job.first_scene + i // FRAMES),
            "scene_seed": int(s["scene_seed"]),
            "frame": int(s["frame"]),
            "scenario": s["scenario"],
            "layout": s["layout"],
            "tags": s["tags"],
            "critical": bool(s["critical"]),
            "qa": s["qa"],
        }
        for i, s in enumerate(samples)
    ]
    os.replace(root / f"{name}.images.tmp.npy", root / f"{name}.images.npy")
    os.replace(root / f"{name}.labels.tmp.npz", root / f"{name}.labels.npz")
    tmp = root / f"{name}.meta.tmp"
    tmp.write_text("".join(json.dumps(m) + "\n" for m in metas))
    os.replace(tmp, meta_path)  # last: its presence marks the shard complete
    return _summary(metas)


def run_indexed(item: tuple[int, ShardJob]) -> tuple[int, dict]:
    """``write_shard`` for a process pool: keeps the job's position with its summary."""
    i, job = item
    return i, write_shard(job)


def _summary(metas: list[dict]) -> dict:
    return {
        "samples": len(metas),
        "critical": sum(m["critical"] for m in metas),
        "tags": {t: sum(t in m["tags"] for m in metas) for t in TAGS},
        "scenarios": {s: sum(m["scenario"] == s for m in metas) for s in SCENARIOS},
    }


def shard_jobs(out: str, split: str, num: int, seed: int, image_size: tuple[int, int]) -> list[ShardJob]:
    per = SCENES_PER_SHARD * FRAMES
    return [
        ShardJob(out, split, i, i * SCENES_PER_SHARD, min(per, num - i * per), seed, image_size)
        for i in range(-(-num // per))
    ]


def other_world(root: Path, seed: int, image_size: tuple[int, int]) -> str | None:
    """Why the split at ``root`` is not this seed's and image size, or None when it is (or is new):
    ``write_shard`` keeps the shards it finds, so they must be the same world's."""
    if not (root / "index.json").exists():
        return None
    index = json.loads((root / "index.json").read_text())
    if (index["seed"], list(index["image_size"])) == (seed, list(image_size)):
        return None
    return f"{root} holds seed {index['seed']}, image size {index['image_size']}"


def write_index(root: Path, split: str, jobs: list[ShardJob], summaries: list[dict]) -> dict:
    total = {
        "split": split,
        "seed": jobs[0].seed,
        "image_size": list(jobs[0].image_size),
        "samples": sum(s["samples"] for s in summaries),
        "shards": [
            {"name": f"shard-{j.shard:05d}", "samples": s["samples"]}
            for j, s in zip(jobs, summaries, strict=True)
        ],
        "critical": sum(s["critical"] for s in summaries),
        "tags": {t: sum(s["tags"][t] for s in summaries) for t in TAGS},
        "scenarios": {n: sum(s["scenarios"][n] for s in summaries) for n in SCENARIOS},
    }
    total["critical_share"] = total["critical"] / max(total["samples"], 1)
    (root / "index.json").write_text(json.dumps(total, indent=2))
    return total
