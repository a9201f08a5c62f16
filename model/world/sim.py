"""The simulation loop: agents and the ego stepped together at 10 Hz, logged for labelling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.world.classes import EGO_LENGTH, EGO_WIDTH
from model.world.expert import FRONT, Ego, route_step, turn_step
from model.world.geometry import ego_box_center
from model.world.layouts import Layout
from model.world.traffic import DT, Agent, Snapshot, is_walker, leader, walker_may_step

QUEUE = 12.0  # m before a junction where a vehicle joins its queue


@dataclass(frozen=True)
class Log:
    """The simulated run. Times [T]; ego pose [T, 3] (rear axle x, y, yaw), speed [T], accel [T];
    agent pose [T, N, 3] (box centre x, y, yaw) and velocity [T, N, 2]; ego events name ->
    (t_start, t_end)."""

    t: np.ndarray
    ego: np.ndarray
    ego_v: np.ndarray
    ego_a: np.ndarray
    agents: np.ndarray
    agents_vel: np.ndarray
    ego_s: np.ndarray  # arc length on the route being followed [T]
    ego_turning: np.ndarray  # True while in the three-point-turn manoeuvre [T]
    events: dict


def _route_pose(a: Agent):
    (x, y), yaw = a.route.path.offset_pose(a.s, a.lateral)
    return float(x), float(y), float(yaw)


class Simulation:
    def __init__(self, layout: Layout, agents: list[Agent], ego: Ego):
        self.layout, self.agents, self.ego = layout, agents, ego
        for a in agents:
            if a.route is not None:
                a.pose = _route_pose(a)
            elif a.walk is not None:
                (x, y), yaw = a.walk.pose(a.s)
                a.pose = (float(x), float(y), float(yaw))
        if ego.phase < 0:
            ego.pose = ego.route_pose()

    def _rank(self, who) -> int:
        """A stable order among participants for ties at a junction (never ``id``: it differs
        between processes, and the data must not)."""
        return len(self.agents) if who is self.ego else next(i for i, a in enumerate(self.agents) if a is who)

    # -- the shared picture of the road ---------------------------------------------------------
    def snapshot(self) -> Snapshot:
        xy, yaw, vel, length, width, walker = [], [], [], [], [], []
        for a in self.agents:
            x, y, h = a.pose
            xy.append((x, y))
            yaw.append(h)
            vel.append((a.v * np.cos(h), a.v * np.sin(h)))
            length.append(a.size[0])
            width.append(a.size[1])
            walker.append(is_walker(a))
        ex, ey, eh = self.ego.pose
        cx, cy = ego_box_center(ex, ey, eh)
        xy.append((float(cx), float(cy)))
        yaw.append(eh)
        vel.append((self.ego.v * np.cos(eh), self.ego.v * np.sin(eh)))
        length.append(EGO_LENGTH)
        width.append(EGO_WIDTH)
        walker.append(False)
        return Snapshot(
            np.array(xy), np.array(yaw), np.array(vel), np.array(length), np.array(width), np.array(walker)
        )

    def _junction_gap(self, who, t: float) -> float:
        """Gap to the stop line if ``who`` (an Agent or the Ego) must yield, else inf.

        First come, first served, one arm at a time: a vehicle enters only when nobody from another
        arm is inside the junction or queued before it.
        """

        def state(p):
            j = p.route.junction
            front, back = (
                (p.s + FRONT, p.s - 1.0) if p is self.ego else (p.s + p.half_length, p.s - p.half_length)
            )
            if back > j[1]:
                return "done", front
            if front >= j[0]:
                return "inside", front
            if front >= j[0] - QUEUE:
                return "queued", front
            return "before", front

        if who.route is None or who.route.junction is None or (who is self.ego and self.ego.phase >= 0):
            return np.inf
        st, front = state(who)
        if st in ("done", "inside", "before"):
            return np.inf
        if who.arrived is None:
            who.arrived = t
        others = [a for a in self.agents if a.route is not None and a.route.junction is not None]
        if self.ego.phase < 0 and self.ego.route.junction is not None:
            others.append(self.ego)
        for q in others:
            if q is who or q.route.arm == who.route.arm:
                continue
            st_q, _ = state(q)
            if st_q == "inside" or (
                st_q == "queued"
                and q.arrived is not None
                and (q.arrived, self._rank(q)) < (who.arrived, self._rank(who))
            ):
                return who.route.junction[0] - front - 0.5
        return np.inf

    # -- stepping ---------------------------------------------------------------------------------
    def _step_agent(self, i: int, a: Agent, snap: Snapshot, t: float) -> None:
        if a.walk is not None:
            if t < a.start_at:
                return
            on_road = self.layout.road_map.drivable(a.walk.pose(a.s + 0.6)[0][None], margin=0.2)[0]
            at_kerb = on_road and not self.layout.road_map.drivable(a.walk.pose(a.s)[0][None], 0.2)[0]
            drivers = [k for k, b in enumerate(self.agents) if b.route is not None] + [len(self.agents)]
            if at_kerb and not a.reckless and not walker_may_step(a, snap.xy[drivers], snap.vel[drivers]):
                a.v = 0.0
            else:
                a.v = a.idm.v0
                a.s = min(a.s + a.v * DT, a.walk.length)
                if a.s >= a.walk.length:
                    a.v = 0.0
            (x, y), yaw = a.walk.pose(a.s)
            a.pose = (float(x), float(y), float(yaw))
            return
        if a.route is None or a.hazard:
            return
        path = a.route.path
        gap, v_lead = leader(
            path,
            a.s + a.half_length,
            a.s - a.half_length,
            a.size[1],
            snap,
            exclude=i,
            lateral_at=lambda s: np.full(np.shape(s), a.lateral),
        )
        gj = self._junction_gap(a, t)
        if gj < gap:
            gap, v_lead = gj, 0.0
        cap = float(np.interp(a.s, path.s, a.v_cap))
        acc = float(a.idm.accel(a.v, cap, gap, a.v - v_lead))
        braking = a.brake_at is not None and t >= a.brake_at and (a.resume_at is None or t < a.resume_at)
        if t < a.start_at or braking:  # scheduled stop: brake at the scheduled rate, or harder
            decel = a.brake_decel if braking else 8.0
            acc = min(acc, -min(decel, a.v / DT))
        v_new = max(0.0, a.v + acc * DT)
        a.s += 0.5 * (a.v + v_new) * DT
        a.v = v_new
        a.pose = _route_pose(a)

    def _step_ego(self, snap: Snapshot, t: float, hazards: list[int]) -> None:
        ego = self.ego
        if ego.phase >= 0 and ego.phase != 99:
            turn_step(ego, self.layout.road_map, t)
            return
        gap_stop = self._junction_gap(ego, t)
        if ego.turn_at_dead_end and ego.phase < 0:
            x_end = self.layout.dead_end_x
            gap_stop = min(gap_stop, (x_end - 7.0) - (ego.pose[0] + FRONT))
            if ego.v < 0.05 and gap_stop < ego.idm.s0 + 1.0:
                ego.phase, ego.pause = 0, 0.6
                ego.mark("three_point_turn", t)
                return
        route_step(ego, snap, gap_stop, t, hazards)

    def run(self, duration: float) -> Log:
        steps = int(round(duration / DT)) + 1
        n = len(self.agents)
        ego_log, ego_v, ego_a = np.zeros((steps, 3)), np.zeros(steps), np.zeros(steps)
        ego_s, ego_turning = np.zeros(steps), np.zeros(steps, dtype=bool)
        ag, ag_vel = np.zeros((steps, n, 3)), np.zeros((steps, n, 2))
        hazards = [i for i, a in enumerate(self.agents) if a.hazard]
        for k in range(steps):
            t = k * DT
            snap = self.snapshot()
            ego_log[k], ego_v[k], ego_a[k] = self.ego.pose, self.ego.v, self.ego.accel
            ego_s[k], ego_turning[k] = self.ego.s, 0 <= self.ego.phase < 99
            if n:
                ag[k] = np.array([a.pose for a in self.agents])
                ag_vel[k] = snap.vel[:n]
            if k == steps - 1:
                break
            for i, a in enumerate(self.agents):
                self._step_agent(i, a, snap, t)
            self._step_ego(snap, t, hazards)
        # signed speed: negative while reversing in the turn manoeuvre
        return Log(
            np.arange(steps) * DT,
            ego_log,
            ego_v,
            ego_a,
            ag,
            ag_vel,
            ego_s,
            ego_turning,
            {k: tuple(v) for k, v in self.ego.events.items()},
        )
