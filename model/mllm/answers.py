"""Which QA templates have a closed answer, and how to read that answer out of a sentence.

The world phrases each fact with randomly drawn paraphrases (``model.world.qa_phrases``), so two
correct answers rarely match as strings. A closed template's answer is one value from a small
set (yes/no, a class, a count, a region, a direction, a trend, a risk level, a manoeuvre): exact
match compares those values, read by the rules below, after the object tags are removed (their
camera names would otherwise read as regions).
"""

from __future__ import annotations

import re
from collections.abc import Callable

from model.world.classes import AGENT_CLASSES

TAG = re.compile(r"<c\d+,[A-Z_]+,-?[\d.]+,-?[\d.]+>")
NUMBERS = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
REGIONS = ("front left", "front right", "back left", "back right", "front", "back")
DIRECTIONS = ("moving toward", "moving away", "keeping about the same distance", "neither", "not moving")
TRENDS = ("not be moving", "constant speed", "speed up", "come to a stop", "slow down", "start moving")
RISKS = ("low", "medium", "high")
STEERING = (
    "going straight",
    "turning left",
    "turning right",
    "steering to the left",
    "steering to the right",
)
EGO_SPEED = ("reversing", "not moving", "accelerating", "decelerating", "driving fast", "driving slowly",
             "driving at a moderate speed")  # fmt: skip


def _clean(answer: str) -> str:
    return TAG.sub(" ", answer).lower()


def _first_of(options: tuple[str, ...]) -> Callable[[str], str | None]:
    """The option that occurs first in the answer (longer options win a tie at the same place)."""
    pattern = re.compile(
        r"\b(" + "|".join(re.escape(o) for o in sorted(options, key=len, reverse=True)) + r")\b"
    )

    def read(answer: str) -> str | None:
        m = pattern.search(_clean(answer))
        return m.group(1) if m else None

    return read


def _yes_no(answer: str) -> str | None:
    m = re.match(r"\W*(yes|no|neither)\b", _clean(answer))
    return m.group(1) if m else None


def _count(answer: str) -> str | None:
    m = re.search(r"\b(" + "|".join(NUMBERS) + r"|\d+)\b", _clean(answer))
    if not m:
        return None
    word = m.group(1)
    return str(NUMBERS.index(word)) if word in NUMBERS else word


def _moving(answer: str) -> str | None:
    a = _clean(answer)
    if re.search(r"\b(stationary|standing still)\b", a):
        return "no"
    return "yes" if re.search(r"\bmoving\b", a) else None


# template -> how its closed value is read; the other templates are open (scored by text metrics)
CLOSED: dict[str, Callable[[str], str | None]] = {
    "class_of_tag": _first_of(AGENT_CLASSES),
    "either_or": _first_of(AGENT_CLASSES),
    "count_within": _count,
    "location_of_tag": _first_of(REGIONS),
    "is_moving": _moving,
    "moving_in_region": _yes_no,
    "crosses_path": _yes_no,
    "toward_or_away": _first_of(DIRECTIONS),
    "future_speed": _first_of(TRENDS),
    "risk_keep_speed": _first_of(RISKS),
    "risk_brake": _first_of(RISKS),
    "speed_up_safe": _yes_no,
    "steering": _first_of(STEERING),
    "ego_speed": _first_of(EGO_SPEED),
    "reversing": _yes_no,
}


def closed_value(template: str, answer: str) -> str | None:
    """The closed answer's value, or None (an open template, or nothing readable in the answer)."""
    read = CLOSED.get(template)
    return read(answer) if read else None
