"""Wording of the rule-based QA pairs: the perception and prediction templates (what is around
the ego vehicle and what it will do), one generator each, and the ``GENERATORS`` table of every
category; the planning and behaviour templates live in ``qa_planning``.

Generators take the facts of ``qa.Scene`` and return ``(question, answer)``, or None when the
template does not apply (e.g. no agent is tagged). They only *choose* with ``rng`` (paraphrase,
region, object); every stated fact is read off the scene, so all paraphrases of an answer agree.
``qa`` imports this module, so ``Scene`` is imported for type checking only.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from model.world.classes import AGENT_CLASSES
from model.world.qa_phrases import say
from model.world.qa_planning import (
    VULNERABLE,
    collision_actions,
    ego_speed,
    predict_behavior,
    reversing,
    risk_brake,
    risk_keep_speed,
    safe_actions,
    speed_up_safe,
    steering,
    where_later,
)
from model.world.qa_planning import safe_action as safe_action  # re-exported: tests call tpl.safe_action

if TYPE_CHECKING:
    from model.world.qa import Scene

REGIONS = ("front", "front left", "front right", "back", "back left", "back right")
_NUM = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
_PLURAL = {"bus": "buses"}
QA = tuple[str, str] | None


def _num(n: int) -> str:
    return _NUM[n] if n < len(_NUM) else str(n)


def _noun(cls: str, n: int) -> str:
    return cls if n == 1 else _PLURAL.get(cls, cls + "s")


def _join(items: Sequence[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _cap(s: str) -> str:
    return s[:1].upper() + s[1:]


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
    q = say(rng, "region_objects.q", r=r)
    rows = [x for x in sc.rows if sc.region[x] == r]
    if not rows:
        return q, say(rng, "region_objects.none", r=r)
    items, be = _counted(sc, rows)
    return q, say(rng, "region_objects.a", be=be, items=items, r=r)


_GROUPS = (("pedestrians", ("pedestrian",)), ("vehicles", ("car", "truck", "bus")), ("agents", AGENT_CLASSES))


def moving_in_region(sc: Scene, rng: np.random.Generator) -> QA:
    r = _pick_region(sc, rng)
    group, members = _GROUPS[int(rng.integers(len(_GROUPS)))]
    q = say(rng, "moving.q", g=group, r=r)
    rows = [x for x in sc.rows if sc.region[x] == r and sc.cls[x] in members and sc.motion[x].moving]
    if not rows:
        return q, say(rng, "moving.no", g=group, r=r)
    items, be = _counted(sc, rows, "moving ")
    return q, say(rng, "moving.yes", be=be, items=items, r=r)


def class_of_tag(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    kw = {"t": sc.tags[row], "c": sc.cls[row]}
    return say(rng, "class.q", **kw), say(rng, "class.a", **kw)


def count_within(sc: Scene, rng: np.random.Generator) -> QA:
    radius = (10, 15, 20, 30)[int(rng.integers(4))]
    present = sorted({sc.cls[r] for r in sc.rows}, key=AGENT_CLASSES.index)
    pool = present if present and rng.random() < 0.7 else list(AGENT_CLASSES)
    c = pool[int(rng.integers(len(pool)))]
    n = sum(sc.cls[r] == c and sc.dist[r] <= radius for r in sc.rows)
    q = say(rng, "count.q", cs=_noun(c, 2), n=radius)
    return q, say(rng, "count.a", be="is" if n == 1 else "are", k=f"{_num(n)} {_noun(c, n)}", n=radius)


def either_or(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, c = sc.tags[row], sc.cls[row]
    others = [x for x in (*AGENT_CLASSES, "traffic sign") if x != c]
    pair = [others[i] for i in rng.choice(len(others), 2, replace=False)]
    if rng.random() < 0.6:  # usually offer the right class, sometimes two wrong ones (DriveLM's "No")
        pair[int(rng.integers(2))] = c
    q = say(rng, "either.q", t=t, a=pair[0], b=pair[1])
    return q, say(rng, "either.yes" if c in pair else "either.no", t=t, c=c)


def location_of_tag(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    kw = {"t": sc.tags[row], "r": sc.region[row], "d": f"{sc.dist[row]:.0f}"}
    return say(rng, "location.q", **kw), say(rng, "location.a", **kw)


def is_moving(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, m = sc.tags[row], sc.motion[row]
    a = say(rng, "is_moving.yes", t=t, v=f"{m.speed:.0f}") if m.moving else say(rng, "is_moving.no", t=t)
    return say(rng, "is_moving.q", t=t), a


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
    q = say(rng, "notice.q")
    picks = [
        (row, "crossing_vru" if kind == "crossing" and sc.cls[row] in VULNERABLE else kind)
        for _, row, kind in sc.corridor[:2]
    ]
    if not picks:
        ahead = [r for r in sc.rows if sc.region[r] == "front"]
        if not ahead:
            return q, say(rng, "notice.none")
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
        return say(rng, "state.q", t=t), say(rng, "state.stopped", t=t)
    kw = {"t": t, "mv": m.movement, "tr": _TREND[m.trend], "d": _DIRECTION[m.direction]}
    return say(rng, "state.q", t=t), say(rng, "state.a", **kw)


def crosses_path(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t = sc.tags[row]
    return say(rng, "cross.q", t=t), say(rng, "cross.yes" if sc.crosses[row] else "cross.no", t=t)


def toward_or_away(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t, m = sc.tags[row], sc.motion[row]
    if m.stopped:
        return say(rng, "direction.q", t=t), say(rng, "direction.stopped", t=t)
    return say(rng, "direction.q", t=t), say(rng, "direction.a", t=t, d=_DIRECTION[m.direction])


def region_movements(sc: Scene, rng: np.random.Generator) -> QA:
    if not sc.rows:
        return None
    r = _pick_region(sc, rng)
    q = say(rng, "movements.q", r=r)
    rows = [x for x in sc.rows if sc.region[x] == r][:3]  # the three nearest keep the answer short
    if not rows:
        return q, say(rng, "movements.none", r=r)
    return q, _cap(_join([f"{_named(sc, x)} will {sc.motion[x].movement}" for x in rows])) + "."


def future_speed(sc: Scene, rng: np.random.Generator) -> QA:
    row = sc.pick_tagged(rng)
    if row is None:
        return None
    t = sc.tags[row]
    return say(rng, "speed.q", t=t), say(rng, "speed.a", t=t, tr=_TREND[sc.motion[row].trend])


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
