"""Wording of the rule-based QA pairs: paraphrase tables and one generator per question template.

Generators take the facts of ``qa.Scene`` and return ``(question, answer)``, or None when the
template does not apply (e.g. no agent is tagged). They only *choose* with ``rng`` (paraphrase,
region, object); every stated fact is read off the scene, so all paraphrases of an answer agree.
``qa`` imports this module, so ``Scene`` is imported for type checking only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from model.world.classes import AGENT_CLASSES, COMMANDS, EGO_LENGTH, LEFT, RIGHT
from model.world.qa_phrases import P

if TYPE_CHECKING:
    from model.world.qa import Scene

REGIONS = ("front", "front left", "front right", "back", "back left", "back right")
_NUM = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
_PLURAL = {"bus": "buses"}
VULNERABLE = ("pedestrian", "cyclist")
QA = tuple[str, str] | None


def _num(n: int) -> str:
    return _NUM[n] if n < len(_NUM) else str(n)


def _noun(cls: str, n: int) -> str:
    return cls if n == 1 else _PLURAL.get(cls, cls + "s")


def _join(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _cap(s: str) -> str:
    return s[:1].upper() + s[1:]


def _say(rng: np.random.Generator, key: str, **kw) -> str:
    options = P[key]
    return _cap(options[int(rng.integers(len(options)))].format(**kw))


def _counted(sc: Scene, rows: Sequence[int], adj: str = "") -> tuple[str, str]:
    """("one truck and two cars", verb), the verb agreeing with the first item as in DriveLM."""
    counts = {c: sum(sc.cls[r] == c for r in rows) for c in AGENT_CLASSES}
    order = sorted(
        (c for c in AGENT_CLASSES if counts[c]), key=lambda c: (-counts[c], AGENT_CLASSES.index(c))
    )
    items = [f"{_num(counts[c])} {adj}{_noun(c, counts[c])}" for c in order]
    return _join(items), "is" if counts[order[0]] == 1 else "are"


def _pick_region(sc: Scene, rng: np.random.Generator) -> str:
    occupied = sorted({sc.region[r] for r in sc.rows}, key=REGIONS.index)
    if occupied and rng.random() < 0.75:  # mostly ask where something is, sometimes about empty space
        return occupied[int(rng.integers(len(occupied)))]
    return REGIONS[int(rng.integers(len(REGIONS)))]


def _named(sc: Scene, row: int) -> str:
    return f"the {sc.cls[row]} {sc.tags[row]}" if row in sc.tags else sc.ref(row)


# ---------------------------------------------------------------- perception


def region_objects(sc: Scene, rng: np.random.Generator) -> QA:
    r = _pick_region(sc, rng)
    q = _say(rng, "region_objects.q", r=r)
    rows = [x for x in sc.rows if sc.region[x] == r]
    if not rows:
        return q, _say(rng, "region_objects.none", r=r)
    items, be = _counted(sc, rows)
    return q, _say(rng, "region_objects.a", be=be, items=items, r=r)


_GROUPS = (("pedestrians", ("pedestrian",)), ("vehicles", ("car", "truck", "bus")), ("agents", AGENT_CLASSES))


def moving_in_region(sc: Scene, rng: np.random.Generator) -> QA:
    r = _pick_region(sc, rng)
    group, members = _GROUPS[int(rng.integers(len(_GROUPS)))]
    q = _say(rng, "moving.q", g=group, r=r)
    rows = [x for x in sc.rows if sc.region[x] == r and sc.cls[x] in members and sc.motion[x].moving]
    if not rows:
        return q, _say(rng, "moving.no", g=group, r=r)
    items, be = _counted(sc, rows, "moving ")
    return q, _say(rng, "moving.yes", be=be, items=items, r=r)


def class_of_tag(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    kw = {"t": sc.tags[row], "c": sc.cls[row]}
    return _say(rng, "class.q", **kw), _say(rng, "class.a", **kw)


def count_within(sc: Scene, rng: np.random.Generator) -> QA:
    radius = (10, 15, 20, 30)[int(rng.integers(4))]
    present = sorted({sc.cls[r] for r in sc.rows}, key=AGENT_CLASSES.index)
    pool = present if present and rng.random() < 0.7 else list(AGENT_CLASSES)
    c = pool[int(rng.integers(len(pool)))]
    n = sum(sc.cls[r] == c and sc.dist[r] <= radius for r in sc.rows)
    q = _say(rng, "count.q", cs=_noun(c, 2), n=radius)
    return q, _say(rng, "count.a", be="is" if n == 1 else "are", k=f"{_num(n)} {_noun(c, n)}", n=radius)


def either_or(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, c = sc.tags[row], sc.cls[row]
    others = [x for x in (*AGENT_CLASSES, "traffic sign") if x != c]
    pair = [others[i] for i in rng.choice(len(others), 2, replace=False)]
    if rng.random() < 0.6:  # usually offer the right class, sometimes two wrong ones (DriveLM's "No")
        pair[int(rng.integers(2))] = c
    q = _say(rng, "either.q", t=t, a=pair[0], b=pair[1])
    return q, _say(rng, "either.yes" if c in pair else "either.no", t=t, c=c)


def location_of_tag(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    kw = {"t": sc.tags[row], "r": sc.region[row], "d": f"{sc.dist[row]:.0f}"}
    return _say(rng, "location.q", **kw), _say(rng, "location.a", **kw)


def is_moving(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, m = sc.tags[row], sc.motion[row]
    a = _say(rng, "is_moving.yes", t=t, v=f"{m.speed:.0f}") if m.moving else _say(rng, "is_moving.no", t=t)
    return _say(rng, "is_moving.q", t=t), a


# ---------------------------------------------------------------- prediction

_REASONS = {
    "crossing_vru": "It is a {c} crossing the ego vehicle's path, so the ego vehicle should slow down and "
    "yield to it.",
    "crossing": "It will cross the ego vehicle's path, so the ego vehicle should yield to it.",
    "stationary": "It is a stationary {c} in the ego vehicle's path, so the ego vehicle should slow down and "
    "stop behind it or go around it.",
    "ahead": "It is a {c} moving in the ego vehicle's path, so the ego vehicle should keep a safe distance.",
    "aside": "It is a {c} ahead of the ego vehicle but not in its path, so the ego vehicle can keep driving "
    "with caution.",
}


def notice_first(sc: Scene, rng: np.random.Generator) -> QA:
    """The first (up to two) agents in the ego corridor by arc length, else the nearest one ahead."""
    q = _say(rng, "notice.q")
    picks = [
        (row, "crossing_vru" if kind == "crossing" and sc.cls[row] in VULNERABLE else kind)
        for _, row, kind in sc.corridor[:2]
    ]
    if not picks:
        ahead = [r for r in sc.rows if sc.region[r] == "front"]
        if not ahead:
            return q, _say(rng, "notice.none")
        picks = [(ahead[0], "aside")]
    ords = (("Firstly", "Secondly"), ("First", "Then"))[int(rng.integers(2))]
    parts = [
        f"{o}, notice {sc.ref(row)}. " + _REASONS[why].format(c=sc.cls[row])
        for o, (row, why) in zip(ords, picks, strict=False)
    ]
    return q, " ".join(parts)


_TREND = {
    "not move": "not be moving",
    "keep a constant speed": "keep a constant speed",
    "speed up": "speed up",
    "slow down": "slow down",
    "come to a stop": "slow down and come to a stop",
    "start moving": "start moving",
}
_DIRECTION = {
    "toward": "moving toward the ego vehicle",
    "away from": "moving away from the ego vehicle",
    "alongside": "keeping about the same distance from the ego vehicle",
}


def future_state(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, m = sc.tags[row], sc.motion[row]
    if m.stopped:
        return _say(rng, "state.q", t=t), _say(rng, "state.stopped", t=t)
    kw = {"t": t, "mv": m.movement, "tr": _TREND[m.trend], "d": _DIRECTION[m.direction]}
    return _say(rng, "state.q", t=t), _say(rng, "state.a", **kw)


def crosses_path(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t = sc.tags[row]
    return _say(rng, "cross.q", t=t), _say(rng, "cross.yes" if sc.crosses[row] else "cross.no", t=t)


def toward_or_away(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, m = sc.tags[row], sc.motion[row]
    if m.stopped:
        return _say(rng, "direction.q", t=t), _say(rng, "direction.stopped", t=t)
    return _say(rng, "direction.q", t=t), _say(rng, "direction.a", t=t, d=_DIRECTION[m.direction])


def region_movements(sc: Scene, rng: np.random.Generator) -> QA:
    if not sc.rows:
        return None
    r = _pick_region(sc, rng)
    q = _say(rng, "movements.q", r=r)
    rows = [x for x in sc.rows if sc.region[x] == r][:3]  # the three nearest keep the answer short
    if not rows:
        return q, _say(rng, "movements.none", r=r)
    return q, _cap(_join([f"{_named(sc, x)} will {sc.motion[x].movement}" for x in rows])) + "."


def future_speed(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t = sc.tags[row]
    return _say(rng, "speed.q", t=t), _say(rng, "speed.a", t=t, tr=_TREND[sc.motion[row].trend])


# ---------------------------------------------------------------- planning


def safe_action(sc: Scene) -> str:
    """The rule-based safe action: speed from the ego future vs now and the first obstacle, then steering."""
    e = sc.ego
    first = sc.corridor[0] if sc.corridor else None
    ref = sc.ref(first[1]) if first else ""
    vru = first is not None and sc.cls[first[1]] in VULNERABLE
    turning = e.steering.startswith("turning")
    pre = ""
    if "three_point_turn" in sc.sample_tags and (e.reversing or turning):
        pre = (
            "Perform a three-point turn: the road ends ahead. "
            if sc.layout == "dead_end"
            else "Perform a three-point turn to face the other way. "
        )
    if e.reversing:
        return pre + "Reverse slowly and check behind the ego vehicle."
    if e.speed_phrase == "not moving":
        if first and first[0] < 15:
            if vru and first[2] == "crossing":
                return f"Remain stopped and let the {sc.cls[first[1]]} {ref} cross."
            return f"Remain stopped behind {ref}."
        return "Remain stopped."
    ahead = [r for r in sc.rows if 0 < sc.xy[r][0] < 40 and abs(sc.xy[r][1]) < 1.5]
    lateral = e.path[:, 1]
    if ahead and not turning and (lateral.max() > 2.0 or lateral.min() < -2.0):
        # Leaving the lane past a slower agent in it, without turning: an overtake (left = oncoming lane).
        speed = (
            f"Overtake {sc.ref(ahead[0])} through the oncoming lane when it is clear."
            if lateral.max() > 2.0
            else f"Pass {sc.ref(ahead[0])} on the right when it is clear."
        )
    elif e.speed < 1.0 and e.end_speed > e.speed + 1.5:
        speed = "Start moving again and accelerate gently."
    elif e.end_speed < 0.5 or e.speed_phrase == "decelerating":
        stops = e.end_speed < 0.5
        if vru:
            speed = f"Slow down and yield to the {sc.cls[first[1]]} {ref}."
        elif first:
            speed = (
                f"Brake gently to a stop behind {ref}."
                if stops
                else f"Slow down to keep a safe distance from {ref}."
            )
        else:
            speed = (
                "Brake gently to a stop." if stops else "Slow down for the turn." if turning else "Slow down."
            )
    elif e.speed_phrase == "accelerating":
        speed = "Accelerate gently."
    elif first and first[2] == "ahead":
        speed = f"Keep going at the current speed, keeping a safe distance from {ref}."
    else:
        speed = "Keep going at the current speed."
    side = "left" if e.steering.endswith("left") else "right"
    if turning:
        at_junction = sc.layout in ("cross", "tee")
        turn = (
            f" Turn {side} at the intersection." if at_junction else f" Follow the road as it turns {side}."
        )
    elif e.steering.startswith("slightly"):
        turn = f" Steer slightly to the {side}."
    elif sc.command in (LEFT, RIGHT) and sc.layout in ("cross", "tee"):
        # The turn lies beyond the 3 s horizon: the command says which way it will go.
        turn = f" Prepare to turn {COMMANDS[sc.command]} at the intersection ahead."
    else:
        turn = ""
    return pre + speed + turn


def safe_actions(sc: Scene, rng: np.random.Generator) -> QA:
    a = safe_action(sc)
    return _say(rng, "safe.q"), _say(rng, "safe.a", a=a, b=a[:1].lower() + a[1:])


def _risk_qa(name: str, key: str, attr: str) -> Callable[[Scene, np.random.Generator], QA]:
    def gen(sc: Scene, rng: np.random.Generator) -> QA:
        row = sc.pick_tagged(rng)
        if row is None:
            return None
        t = sc.tags[row]
        return _say(rng, key, t=t), _say(rng, "risk.a", t=t, p=getattr(sc, attr)[row])

    gen.__name__ = name  # QA pairs name their template by it
    return gen


risk_keep_speed = _risk_qa("risk_keep_speed", "risk_keep.q", "risk_keep")
risk_brake = _risk_qa("risk_brake", "risk_brake.q", "risk_brake")


def collision_actions(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, (x, y) = sc.tags[row], sc.xy[row]
    side = "left" if y > 0 else "right"
    if sc.risk_keep[row] != "low":
        key = "actions.keep"
    elif x > 0 and abs(y) < 2.5:
        key = "actions.ahead"
    elif abs(x) < EGO_LENGTH / 2 + 6.0 and 1.0 < abs(y) < 6.0:  # level with the ego: a lane change hits it
        key = "actions.beside"
    elif x < 0 and abs(y) < 2.5:
        key = "actions.behind_moving" if sc.motion[row].moving else "actions.behind_stopped"
    else:
        key = "actions.none"
    return _say(rng, "actions.q", t=t), _say(rng, key, t=t, side=side)


def speed_up_safe(sc: Scene, rng: np.random.Generator) -> QA:
    if sc.ego.reversing:
        return None
    reach = 2.0 * sc.ego.speed + 15.0  # m: about what a few seconds of accelerating would cover
    q = _say(rng, "speed_up.q")
    block = [(s, r) for s, r, _ in sc.corridor if s < reach]
    if block:
        return q, _say(rng, "speed_up.blocked", o=sc.ref(block[0][1]), s=f"{block[0][0]:.0f}")
    risky = [r for r in sc.rows if sc.risk_keep[r] != "low"]
    if risky:
        return q, _say(rng, "speed_up.risky", o=sc.ref(risky[0]))
    return q, _say(rng, "speed_up.yes", d=f"{reach:.0f}")


# ---------------------------------------------------------------- behavior


def predict_behavior(sc: Scene, rng: np.random.Generator) -> QA:
    return _say(rng, "behavior.q"), _say(rng, "behavior.a", st=sc.ego.steering, sp=sc.ego.speed_phrase)


def steering(sc: Scene, rng: np.random.Generator) -> QA:
    return _say(rng, "steering.q"), _say(rng, "steering.a", st=sc.ego.steering)


def ego_speed(sc: Scene, rng: np.random.Generator) -> QA:
    return _say(rng, "ego_speed.q"), _say(rng, "ego_speed.a", sp=sc.ego.speed_phrase, v=f"{sc.ego.speed:.0f}")


def where_later(sc: Scene, rng: np.random.Generator) -> QA:
    path = sc.ego.path
    if len(path) < 2:
        return None
    q = _say(rng, "where.q", T=0.5 * (len(path) - 1))
    if sc.ego.path_len < 1.0:
        return q, _say(rng, "where.still")
    x, y = path[-1]
    pos = f"about {abs(x):.0f} m {'ahead' if x >= 0 else 'behind'}"
    if abs(y) >= 0.5:
        pos += f" and {abs(y):.1f} m to the {'left' if y > 0 else 'right'}"
    return q, _say(rng, "where.a", p=pos)


def reversing(sc: Scene, rng: np.random.Generator) -> QA:
    q = _say(rng, "reverse.q")
    if sc.ego.reversing:
        return q, _say(rng, "reverse.yes")
    return q, _say(rng, "reverse.no", sp=sc.ego.speed_phrase)


# The first generator of each category is DriveLM's canonical question and is always asked.
GENERATORS: dict[str, tuple[Callable[[Scene, np.random.Generator], QA], ...]] = {
    "perception": (
        region_objects,
        moving_in_region,
        class_of_tag,
        count_within,
        either_or,
        location_of_tag,
        is_moving,
    ),
    "prediction": (notice_first, future_state, crosses_path, toward_or_away, region_movements, future_speed),
    "planning": (safe_actions, risk_keep_speed, risk_brake, collision_actions, speed_up_safe),
    "behavior": (predict_behavior, steering, ego_speed, where_later, reversing),
}
