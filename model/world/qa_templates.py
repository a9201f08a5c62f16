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

if TYPE_CHECKING:
    from model.world.qa import Scene

REGIONS = ("front", "front left", "front right", "back", "back left", "back right")
_NUM = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
_PLURAL = {"bus": "buses"}
VULNERABLE = ("pedestrian", "cyclist")
QA = tuple[str, str] | None

# Phrase tables: name -> paraphrases; one is drawn per use, all state the same facts.
P: dict[str, tuple[str, ...]] = {
    # perception
    "region_objects.q": (
        "What are objects to the {r} of the ego car?",
        "Which objects are to the {r} of the ego vehicle?",
        "What objects can be seen to the {r} of the ego car?",
    ),
    "region_objects.a": (
        "There {be} {items} to the {r} of the ego car.",
        "To the {r} of the ego car there {be} {items}.",
    ),
    "region_objects.none": (
        "There are no objects to the {r} of the ego car.",
        "Nothing; the {r} of the ego car is free of objects.",
    ),
    "moving.q": (
        "Are there moving {g} to the {r} of the ego car?",
        "Are any {g} moving to the {r} of the ego vehicle?",
    ),
    "moving.yes": (
        "Yes, there {be} {items} to the {r} of the ego car.",
        "Yes. To the {r} of the ego vehicle there {be} {items}.",
    ),
    "moving.no": (
        "No, there are no moving {g} to the {r} of the ego car.",
        "No. No {g} are moving to the {r} of the ego vehicle.",
    ),
    "class.q": ("What is {t}?", "What kind of object is {t}?", "What is the category of {t}?"),
    "class.a": ("{t} is a {c}.", "It is a {c}.", "The object {t} is a {c}."),
    "count.q": (
        "How many {cs} are within {n} m of the ego vehicle?",
        "Count the {cs} within {n} metres of the ego car.",
    ),
    "count.a": (
        "There {be} {k} within {n} m of the ego vehicle.",
        "{k} {be} within {n} metres of the ego car.",
    ),
    "either.q": ("Is {t} a {a} or a {b}?", "Which is {t}, a {a} or a {b}?"),
    "either.yes": ("It is a {c}.", "{t} is a {c}."),
    "either.no": ("Neither; it is a {c}.", "No, {t} is a {c}."),
    "location.q": (
        "Where is {t} relative to the ego vehicle?",
        "In which direction from the ego car is {t}?",
    ),
    "location.a": (
        "{t} is about {d} m to the {r} of the ego vehicle.",
        "It is to the {r} of the ego car, about {d} m away.",
    ),
    "is_moving.q": ("Is {t} moving?", "Is {t} moving or standing still?"),
    "is_moving.yes": ("{t} is moving, at about {v} m/s.", "It is moving at roughly {v} m/s."),
    "is_moving.no": ("{t} is stationary.", "It is standing still."),
    # prediction
    "notice.q": (
        "What object should the ego vehicle notice first when the ego vehicle is getting to the next "
        "possible location?",
        "Which object should the ego vehicle pay attention to first?",
        "What should the ego vehicle notice first on its way?",
    ),
    "notice.none": (
        "Nothing is in or near the ego vehicle's path; it can keep driving with caution.",
        "There is no object ahead of the ego vehicle that it needs to notice.",
    ),
    "state.q": (
        "What is the future state of {t}?",
        "What will {t} do next?",
        "Predict the future movement of {t}.",
    ),
    "state.stopped": (
        "{t} is stationary and will remain stopped.",
        "{t} will not move; it stays where it is.",
    ),
    "state.a": ("{t} will {mv} and {tr}, {d}.", "In the next 3 seconds {t} will {mv} and {tr}, {d}."),
    "cross.q": (
        "Will {t} cross the path of the ego vehicle?",
        "Is {t} going to cut across the ego vehicle's future path?",
    ),
    "cross.yes": (
        "Yes, {t} will cross the ego vehicle's future path.",
        "Yes, it is going to cut across the ego vehicle's path.",
    ),
    "cross.no": (
        "No, {t} will not cross the ego vehicle's future path.",
        "No, it will not cut across the ego vehicle's path.",
    ),
    "direction.q": (
        "Is {t} moving toward or away from the ego vehicle?",
        "Will {t} get closer to the ego vehicle or farther from it?",
    ),
    "direction.stopped": ("Neither; {t} is not moving.", "{t} is stationary, so neither."),
    "direction.a": ("{t} is {d}.", "Judging by its future motion, {t} is {d}."),
    "movements.q": (
        "What are the future movements of the agents to the {r} of the ego car?",
        "How will the objects to the {r} of the ego vehicle move?",
    ),
    "movements.none": (
        "There are no agents to the {r} of the ego car.",
        "Nothing is to the {r} of the ego vehicle.",
    ),
    "speed.q": ("Will {t} speed up or slow down?", "What is the future speed of {t}?"),
    "speed.a": ("{t} will {tr}.", "Over the next 3 seconds {t} will {tr}."),
    # planning
    "safe.q": (
        "In this scenario, what are safe actions to take for the ego vehicle?",
        "What should the ego vehicle do next?",
        "What is a safe action for the ego vehicle here?",
    ),
    "safe.a": ("{a}", "The ego vehicle should {b}"),
    "risk_keep.q": (
        "What is the probability of colliding with {t} if the ego vehicle keeps its current speed?",
        "If the ego vehicle keeps driving at its current speed, how likely is a collision with {t}?",
    ),
    "risk_brake.q": (
        "What is the probability of colliding with {t} after the ego vehicle steps on the brakes?",
        "If the ego vehicle brakes now, how likely is it to collide with {t}?",
    ),
    "risk.a": ("{p}.", "The probability of colliding with {t} is {p}."),
    "actions.q": (
        "What actions taken by the ego vehicle can lead to a collision with {t}?",
        "Which actions of the ego vehicle could cause a collision with {t}?",
    ),
    "actions.keep": (
        "Keeping the current speed would lead to a collision with {t}; the ego vehicle must brake.",
        "Not braking: at the current speed the ego vehicle would collide with {t}.",
    ),
    "actions.ahead": (
        "Accelerating toward {t} without braking could lead to a collision with it.",
        "Speeding up and failing to brake behind {t} could cause a collision.",
    ),
    "actions.beside": (
        "Changing lanes to the {side} could lead to a collision with {t}.",
        "Steering into the {side} lane now could cause a collision with {t}.",
    ),
    "actions.behind_moving": (
        "Braking suddenly could lead to a collision with {t}.",
        "A sudden stop could make {t} run into the ego vehicle.",
    ),
    "actions.behind_stopped": (
        "Reversing could lead to a collision with {t}.",
        "Backing up could cause a collision with {t}.",
    ),
    "actions.none": (
        "No action taken by the ego vehicle will lead to a collision with {t}.",
        "None of the ego vehicle's likely actions would lead to a collision with {t}.",
    ),
    "speed_up.q": (
        "Is it safe for the ego vehicle to speed up now?",
        "Can the ego vehicle accelerate safely now?",
    ),
    "speed_up.blocked": (
        "No, {o} is in the ego vehicle's way about {s} m ahead.",
        "No, because of {o} about {s} m ahead in its path.",
    ),
    "speed_up.risky": ("No, it could collide with {o}.", "No, {o} is too close."),
    "speed_up.yes": (
        "Yes, nothing is in the ego vehicle's path for the next {d} m.",
        "Yes, the path ahead is clear for about {d} m.",
    ),
    # behavior
    "behavior.q": ("Predict the behavior of the ego vehicle.", "Describe the behavior of the ego vehicle."),
    "behavior.a": ("The ego vehicle is {st}. The ego vehicle is {sp}.", "The ego vehicle is {st} and {sp}."),
    "steering.q": (
        "Which way is the ego vehicle steering?",
        "Is the ego vehicle turning?",
        "In which direction is the ego vehicle heading over the next 3 seconds?",
    ),
    "steering.a": ("The ego vehicle is {st}.", "It is {st}."),
    "ego_speed.q": ("How fast is the ego vehicle driving?", "What is the speed of the ego vehicle?"),
    "ego_speed.a": (
        "The ego vehicle is {sp}, at about {v} m/s now.",
        "About {v} m/s; the ego vehicle is {sp}.",
    ),
    "where.q": (
        "Where will the ego vehicle be in {T:g} seconds?",
        "Where is the ego vehicle going to be {T:g} s from now?",
    ),
    "where.still": ("It will stay where it is.", "The ego vehicle will not have moved."),
    "where.a": ("{p} of where it is now.", "The ego vehicle will be {p} of its current position."),
    "reverse.q": ("Is the ego vehicle reversing?", "Is the ego vehicle driving backwards?"),
    "reverse.yes": ("Yes, the ego vehicle is reversing.", "Yes, it is moving backwards."),
    "reverse.no": ("No, the ego vehicle is {sp}.", "No, it is not reversing; it is {sp}."),
}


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


def _risk_qa(key: str, attr: str) -> Callable[[Scene, np.random.Generator], QA]:
    def gen(sc: Scene, rng: np.random.Generator) -> QA:
        row = sc.pick_tagged(rng)
        if row is None:
            return None
        t = sc.tags[row]
        return _say(rng, key, t=t), _say(rng, "risk.a", t=t, p=getattr(sc, attr)[row])

    return gen


risk_keep_speed = _risk_qa("risk_keep.q", "risk_keep")
risk_brake = _risk_qa("risk_brake.q", "risk_brake")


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
