"""Per-keyframe labels (DESIGN §3): ego history, future, status and command; agents with boxes,
velocities and futures; map polylines; scenario tags. Everything in the current ego frame."""

from __future__ import annotations

import numpy as np

from model.world.classes import LEFT, STRAIGHT
from model.world.expert import FRONT
from model.world.geometry import to_frame
from model.world.roads import map_elements
from model.world.scenes import FUTURE, HISTORY, KEY_STEP, Scene
from model.world.traffic import DT

RANGE_X, RANGE_Y = 30.0, 15.0  # perception range: x in [-30, 30], y in [-15, 15] (the VAD range)
MAX_AGENTS = 48
MAX_MAP = 40
MAP_POINTS = 20  # points per map polyline, as VAD
COMMAND_LOOKAHEAD = 30.0  # m before a junction where the route's turn becomes the command


def in_range(xy: np.ndarray) -> np.ndarray:
    return (np.abs(xy[..., 0]) <= RANGE_X) & (np.abs(xy[..., 1]) <= RANGE_Y)


def resample(points: np.ndarray, n: int = MAP_POINTS) -> np.ndarray:
    """n points evenly spaced along a polyline [K, 2] -> [n, 2]."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, points[:, 0]), np.interp(u, s, points[:, 1])], axis=1)


def densify(points: np.ndarray, step: float = 0.25) -> np.ndarray:
    """A polyline [K, 2] with points at most ``step`` m apart along each segment -> [M, 2].

    Every vertex is kept, so a piece clipped from it and resampled stays on the polyline: points
    spaced evenly over the whole length would cut each corner by up to ``step`` / 2."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    counts = np.maximum(np.ceil(seg / step - 1e-6), 1).astype(int)  # a 1.0000000001 m step is one metre
    seg_of = np.repeat(np.arange(len(seg)), counts)  # the segment each new point lies on
    k = np.arange(len(seg_of)) - np.repeat(np.cumsum(counts) - counts, counts) + 1  # 1..n within it
    a, b = points[seg_of], points[seg_of + 1]
    return np.concatenate([points[:1], a + (k / counts[seg_of])[:, None] * (b - a)])


class SceneLabeller:
    """Labels every keyframe of one scene; the map elements are computed once per scene."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.elements = map_elements(scene.setup.layout.road_map)

    def pose(self, step: int) -> tuple[float, float, float]:
        x, y, yaw = self.scene.log.ego[step]
        return float(x), float(y), float(yaw)

    # -- ego -------------------------------------------------------------------------------------
    def command(self, step: int) -> int:
        scene, log = self.scene, self.scene.log
        ego = scene.setup.ego
        done = log.events.get("three_point_turn", (np.inf, np.inf))[1]
        if ego.turn_at_dead_end and step * DT <= done:
            x_end = scene.setup.layout.dead_end_x
            near_end = log.ego[step, 0] + FRONT > x_end - 7.0 - COMMAND_LOOKAHEAD / 2
            return LEFT if log.ego_turning[step] or near_end else STRAIGHT
        route = scene.route0
        if route.junction is None or route.turn == STRAIGHT:
            return STRAIGHT
        s = log.ego_s[step]
        return (
            route.turn
            if route.junction[0] - COMMAND_LOOKAHEAD <= s + FRONT and s <= route.junction[1]
            else STRAIGHT
        )

    def ego(self, step: int) -> dict:
        log = self.scene.log
        pose = self.pose(step)
        hist = log.ego[step - HISTORY * KEY_STEP : step : KEY_STEP, :2]  # [4, 2]
        fut = log.ego[step + KEY_STEP : step + (FUTURE + 1) * KEY_STEP : KEY_STEP, :2]  # [6, 2]
        dyaw = np.angle(np.exp(1j * (log.ego[step + 1, 2] - log.ego[step - 1, 2])))
        signed_v = log.ego_v[step]
        accel = (log.ego_v[step] - log.ego_v[step - 2]) / (2 * DT)
        return {
            "ego_history": to_frame(hist, pose).astype(np.float32),
            "ego_future": to_frame(fut, pose).astype(np.float32),
            "ego_future_mask": np.ones(FUTURE, dtype=bool),
            "ego_status": np.array([signed_v, accel, dyaw / (2 * DT)], dtype=np.float32),
            "command": np.int64(self.command(step)),
        }

    def tags(self, step: int) -> list[str]:
        scene, log = self.scene, self.scene.log
        t0, t1 = step * DT, (step + FUTURE * KEY_STEP) * DT
        tags = []
        route = scene.route0
        if route.junction is not None and route.turn != STRAIGHT and not scene.setup.ego.turn_at_dead_end:
            s = log.ego_s[step : step + FUTURE * KEY_STEP + 1]
            if ((s + FRONT >= route.junction[0]) & (s <= route.junction[1])).any():
                tags.append("turning")
        for name in ("three_point_turn", "overtake"):
            a, b = log.events.get(name, (np.inf, -np.inf))
            if a <= t1 and b >= t0:
                tags.append(name)
        moved = float(np.linalg.norm(log.ego[step + FUTURE * KEY_STEP, :2] - log.ego[step, :2]))
        if abs(log.ego_v[step]) < 0.5 and moved > 2.0 and "three_point_turn" not in tags:
            tags.append("resume_from_stop")
        return tags

    # -- agents and map ------------------------------------------------------------------------
    def agents(self, step: int) -> dict:
        log, agents = self.scene.log, self.scene.agents
        pose = self.pose(step)
        a_boxes = np.zeros((MAX_AGENTS, 7), np.float32)
        a_cls = np.zeros(MAX_AGENTS, np.int64)
        a_vel = np.zeros((MAX_AGENTS, 2), np.float32)
        a_fut = np.zeros((MAX_AGENTS, FUTURE, 2), np.float32)
        a_fmask = np.zeros((MAX_AGENTS, FUTURE), bool)
        a_mask = np.zeros(MAX_AGENTS, bool)
        if agents:
            xy = to_frame(log.agents[step, :, :2], pose)  # [N, 2]
            keep = np.flatnonzero(in_range(xy))
            keep = keep[np.argsort(np.hypot(*xy[keep].T))][:MAX_AGENTS]
            c, s = np.cos(pose[2]), np.sin(pose[2])
            rot = np.array([[c, s], [-s, c]])  # world -> ego for vectors
            for row, n in enumerate(keep):
                length, width, height = agents[n].size
                yaw = np.angle(np.exp(1j * (log.agents[step, n, 2] - pose[2])))
                a_boxes[row] = (*xy[n], height / 2, length, width, height, yaw)
                a_cls[row] = agents[n].cls
                a_vel[row] = rot @ log.agents_vel[step, n]
                fut = log.agents[step + KEY_STEP : step + (FUTURE + 1) * KEY_STEP : KEY_STEP, n, :2]
                a_fut[row] = to_frame(fut, pose)
                a_fmask[row] = True
                a_mask[row] = True
        return {
            "agent_boxes": a_boxes,
            "agent_cls": a_cls,
            "agent_vel": a_vel,
            "agent_future": a_fut,
            "agent_future_mask": a_fmask,
            "agent_mask": a_mask,
        }

    def map(self, step: int) -> dict:
        pose = self.pose(step)
        pieces = []
        for el in self.elements:
            pts = to_frame(el.points, pose)
            # no vertex in range can still mean an edge crosses it (crossing outlines have 4 m sides):
            # only elements entirely far away are skipped before densifying
            if not in_range(pts).any() and not (np.abs(pts).max(0) < 80).all():
                continue
            pts = densify(pts)
            inside = in_range(pts)
            edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(np.int8), [0]])))
            for a, b in zip(edges[::2], edges[1::2], strict=True):
                if b - a >= 4:  # at least a metre inside the range
                    piece = pts[a:b]
                    pieces.append((float(np.hypot(*piece.T).min()), el.cls, resample(piece)))
        pieces.sort(key=lambda p: p[0])
        m_pts = np.zeros((MAX_MAP, MAP_POINTS, 2), np.float32)
        m_cls = np.zeros(MAX_MAP, np.int64)
        m_mask = np.zeros(MAX_MAP, bool)
        for row, (_, cls, pts) in enumerate(pieces[:MAX_MAP]):
            m_pts[row], m_cls[row], m_mask[row] = pts, cls, True
        return {"map_points": m_pts, "map_cls": m_cls, "map_mask": m_mask}

    def labels(self, k: int) -> dict:
        """All labels of keyframe k (0 .. FRAMES-1) of the scene."""
        step = int(self.scene.frame_steps[k])
        return {**self.ego(step), **self.agents(step), **self.map(step), "tags": self.tags(step)}
