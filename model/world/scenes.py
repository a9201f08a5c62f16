"""Scenes: a scenario simulated, checked and cut into a window of labelled keyframes.

A scene keeps ``FRAMES`` keyframes at 2 Hz; each has 2 s of history and 3 s of future inside the
simulated run, and the frames at t+1 and t+2 are the scene's next keyframes. A run is kept only if
the ego never touches an agent and its box stays on the road over the whole window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.world.expert import free_future
from model.world.geometry import box_corners, ego_corners, polygons_overlap
from model.world.layouts import Route
from model.world.scenarios import Setup, build_setup
from model.world.sim import Log, Simulation
from model.world.traffic import DT, Agent, speed_cap

FRAMES = 10  # keyframes per scene
KEY_STEP = 5  # simulation steps between keyframes (0.5 s)
KEYFRAME_S = KEY_STEP * DT  # s between keyframes
HISTORY = 4  # keyframes of history (2 s)
FUTURE = 6  # keyframes of future (3 s)
WARMUP = 1.0  # s simulated before the window may start
ATTEMPTS = 12


class SceneRejected(RuntimeError):
    """The expert's drive was unsafe or left the road: the run is not a demonstration."""


@dataclass(frozen=True)
class Scene:
    setup: Setup
    log: Log
    start: int  # simulation step of the first history keyframe
    seed: int
    route0: Route  # the ego's route at the start (a three-point turn switches it)
    cap0: np.ndarray
    rejected: tuple[str, ...] = ()  # why earlier attempts at this seed were thrown away

    @property
    def frame_steps(self) -> np.ndarray:
        """Simulation step of each labelled keyframe [FRAMES]."""
        first = self.start + HISTORY * KEY_STEP
        return first + KEY_STEP * np.arange(FRAMES)

    @property
    def agents(self) -> list[Agent]:
        return self.setup.agents


def _key_time(setup: Setup, log: Log) -> float | None:
    if setup.key is not None:
        return setup.key
    if setup.key_event == "walker":  # the first pedestrian to step onto the road
        rm = setup.layout.road_map
        times = []
        for i, a in enumerate(setup.agents):
            if a.crossing:
                on = rm.drivable(log.agents[:, i, :2])
                if on.any():
                    times.append(log.t[np.argmax(on)])
        return min(times) if times else None
    if setup.key_event == "junction":
        j = setup.ego.route.junction
        inside = log.ego_s + 3.2 >= j[0]
        return float(log.t[np.argmax(inside)]) if inside.any() else None
    if setup.key_event in log.events:
        a, b = log.events[setup.key_event]
        return float(np.random.default_rng(int(a * 1000)).uniform(a, max(a, b - 2.0)))
    return None


def check_drive(setup: Setup, log: Log, lo: int, hi: int) -> None:
    """Raise SceneRejected if the ego collides or leaves the road between steps lo and hi."""
    ego = log.ego[lo:hi]
    ec = ego_corners(ego[:, 0], ego[:, 1], ego[:, 2])  # [T, 4, 2]
    if not setup.layout.road_map.drivable(ec, margin=0.05).all():
        raise SceneRejected("ego left the road")
    if setup.agents:
        size = np.array([a.size for a in setup.agents])  # [N, 3]
        ag = log.agents[lo:hi]  # [T, N, 3]
        ac = box_corners(ag[..., 0], ag[..., 1], size[None, :, 0], size[None, :, 1], ag[..., 2])
        hit = polygons_overlap(ec[:, None], ac)  # [T, N]
        if hit.any():
            t, n = np.argwhere(hit)[0]
            raise SceneRejected(f"ego touches agent {n} ({setup.agents[n].cls}) at t={log.t[lo + t]:.1f}")


def simulate_scene(scenario: str, seed: int) -> Scene:
    """The scene of this scenario and seed: deterministic, retried on a rejected run."""
    last: Exception | None = None
    reasons: list[str] = []
    for attempt in range(ATTEMPTS):
        if last is not None:
            reasons.append(str(last))
        last = None
        rng = np.random.default_rng([seed, attempt])
        setup = build_setup(scenario, rng)
        route0, cap0 = setup.ego.route, setup.ego.v_cap
        try:
            log = Simulation(setup.layout, setup.agents, setup.ego).run(setup.duration)
        except RuntimeError as err:  # a manoeuvre that did not converge
            last = err
            continue
        span = (HISTORY + FRAMES - 1 + FUTURE) * KEY_STEP  # steps from first history to last future
        latest = len(log.t) - 1 - span
        earliest = int(WARMUP / DT)
        if latest < earliest:
            last = SceneRejected("run too short")
            continue
        key = _key_time(setup, log)
        if key is None and (setup.key is not None or setup.key_event is not None):
            last = SceneRejected(f"the {scenario} event did not happen")
            continue
        if key is None:
            start = int(rng.integers(earliest, latest + 1))
        else:  # put the event among the labelled frames or their near future
            k = int(round(key / DT))
            lo = k - (HISTORY + FRAMES - 2) * KEY_STEP
            hi = k - (HISTORY + 1) * KEY_STEP
            lo, hi = max(lo, earliest), min(hi, latest)
            if lo > hi:
                last = SceneRejected("event too close to the run's ends")
                continue
            start = int(rng.integers(lo, hi + 1))
        try:
            check_drive(setup, log, start, start + span + 1)
        except SceneRejected as err:
            last = err
            continue
        return Scene(setup, log, start, seed, route0, cap0, tuple(reasons))
    raise SceneRejected(f"{scenario} seed {seed}: no valid run in {ATTEMPTS} attempts ({last})")


def critical(scene: Scene, step: int) -> bool:
    """Perception-critical: the expert's next 3 s differ by > 1 m from its drive on an empty road
    (something only the cameras show changed it), or it is turning round at a dead end."""
    log, ego = scene.log, scene.setup.ego
    if log.ego_turning[step : step + FUTURE * KEY_STEP + 1].any():
        return True
    done = log.events.get("three_point_turn", (np.inf, np.inf))[1]
    if ego.return_route is not None and step * DT > done:
        route, cap = ego.return_route, speed_cap(ego.return_route, ego.idm.v0)
    else:
        route, cap = scene.route0, scene.cap0
    s_free = free_future(route.path, log.ego_s[step], log.ego_v[step], ego.idm, cap, FUTURE * KEY_STEP)
    xy_free = route.path.pose(s_free[KEY_STEP - 1 :: KEY_STEP])[0]  # [6, 2]
    xy_true = log.ego[step + KEY_STEP : step + (FUTURE + 1) * KEY_STEP : KEY_STEP, :2]
    return bool(np.linalg.norm(xy_free - xy_true, axis=1).max() > 1.0)
