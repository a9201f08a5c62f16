"""Phrase tables of the QA pairs: key -> paraphrases. One is drawn per use; all paraphrases of a
key state the same facts, so the answer's content never depends on the draw."""

from __future__ import annotations

import numpy as np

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


def say(rng: np.random.Generator, key: str, **kw) -> str:
    """One paraphrase of ``key``, drawn by ``rng``, filled with ``kw`` and capitalised."""
    options = P[key]
    text = options[int(rng.integers(len(options)))].format(**kw)
    return text[:1].upper() + text[1:]
