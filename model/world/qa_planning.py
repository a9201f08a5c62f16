"""Planning and behaviour QA templates: what the ego vehicle should do (the safe action, the
collision risk of keeping speed or braking, whether speeding up is safe) and what it will do
(steering, speed, where it ends up). Same contract as ``qa_templates``' generators.

``qa_templates`` builds its ``GENERATORS`` table from this module, so this one must not import it
at run time; both draw their paraphrases through ``qa_phrases.say``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from model.world.classes import COMMANDS, EGO_LENGTH, LEFT, RIGHT
from model.world.qa_phrases import say

if TYPE_CHECKING:
    from model.world.qa import Scene
    from model.world.qa_templates import QA

VULNERABLE = ("pedestrian", "cyclist")  # agents the ego yields to rather than just keeping its distance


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
    return say(rng, "safe.q"), say(rng, "safe.a", a=a, b=a[:1].lower() + a[1:])


def _risk_qa(name: str, key: str, attr: str) -> Callable[[Scene, np.random.Generator], QA]:
    def gen(sc: Scene, rng: np.random.Generator) -> QA:
        row = sc.pick_tagged(rng)
        if row is None:
            return None
        t = sc.tags[row]
        return say(rng, key, t=t), say(rng, "risk.a", t=t, p=getattr(sc, attr)[row])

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
    return say(rng, "actions.q", t=t), say(rng, key, t=t, side=side)


def speed_up_safe(sc: Scene, rng: np.random.Generator) -> QA:
    if sc.ego.reversing:
        return None
    reach = 2.0 * sc.ego.speed + 15.0  # m: about what a few seconds of accelerating would cover
    q = say(rng, "speed_up.q")
    block = [(s, r) for s, r, _ in sc.corridor if s < reach]
    if block:
        return q, say(rng, "speed_up.blocked", o=sc.ref(block[0][1]), s=f"{block[0][0]:.0f}")
    risky = [r for r in sc.rows if sc.risk_keep[r] != "low"]
    if risky:
        return q, say(rng, "speed_up.risky", o=sc.ref(risky[0]))
    return q, say(rng, "speed_up.yes", d=f"{reach:.0f}")


# ---------------------------------------------------------------- behavior


def predict_behavior(sc: Scene, rng: np.random.Generator) -> QA:
    return say(rng, "behavior.q"), say(rng, "behavior.a", st=sc.ego.steering, sp=sc.ego.speed_phrase)


def steering(sc: Scene, rng: np.random.Generator) -> QA:
    return say(rng, "steering.q"), say(rng, "steering.a", st=sc.ego.steering)


def ego_speed(sc: Scene, rng: np.random.Generator) -> QA:
    return say(rng, "ego_speed.q"), say(rng, "ego_speed.a", sp=sc.ego.speed_phrase, v=f"{sc.ego.speed:.0f}")


def where_later(sc: Scene, rng: np.random.Generator) -> QA:
    path = sc.ego.path
    if len(path) < 2:
        return None
    q = say(rng, "where.q", T=0.5 * (len(path) - 1))
    if sc.ego.path_len < 1.0:
        return q, say(rng, "where.still")
    x, y = path[-1]
    pos = f"about {abs(x):.0f} m {'ahead' if x >= 0 else 'behind'}"
    if abs(y) >= 0.5:
        pos += f" and {abs(y):.1f} m to the {'left' if y > 0 else 'right'}"
    return q, say(rng, "where.a", p=pos)


def reversing(sc: Scene, rng: np.random.Generator) -> QA:
    q = say(rng, "reverse.q")
    if sc.ego.reversing:
        return q, say(rng, "reverse.yes")
    return q, say(rng, "reverse.no", sp=sc.ego.speed_phrase)
