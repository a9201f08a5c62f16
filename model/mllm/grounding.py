"""Tag grounding: the tagged object's class, place and motion, as supervised targets for the LM's
state at the tag pointer's token (an auxiliary loss, off unless ``--tag-grounding``).

Trained through the answers alone, the MLLM learns slowly what an attention probe of the same
encoder tokens learns from labels: the class of a tagged object gained +10.8 points over the blind
MLLM, where such a probe gained +28 (docs/mllm.md). So, as DiMA's surrogate tasks give its MLLM
dense targets beside the text, a head of 3 Linear layers reads the LM's penultimate hidden state
at the pointer's token (where every answer token can attend) and predicts the object the tag names
(``<cK,...>`` is agent row K - 1 of the frame's labels): its class and its state below. The head is
used in training only; answering never runs it. A first version read the pointer's token itself,
before the LM: the pointer then named the class (cross-entropy about 0.25) but the answers did
not gain (docs/mllm.md), so the target now reaches into the LM.
"""

from __future__ import annotations

import numpy as np

from model.world.classes import AGENT_CLASSES

# the state's parts and the scale each is divided by: position now (m), velocity (m/s), and the
# displacement to the last future waypoint (m, 3 s ahead)
STATE_SCALE = np.array([50.0, 50.0, 10.0, 10.0, 30.0, 30.0], np.float32)
NUM_CLASSES = len(AGENT_CLASSES)
IGNORE = -100  # class target of a question without a tag (cross-entropy's ignore_index)


def tag_targets(labels: dict, row: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(class index, state [6], state mask [6]) of agent ``row`` in a frame's ``labels``; a row of
    -1 (no tag) or one the labels do not hold gives (``IGNORE``, zeros, zeros). The displacement is
    masked where the object's last future waypoint is unknown."""
    mask = np.asarray(labels["agent_mask"], bool)
    if row < 0 or row >= len(mask) or not mask[row]:
        return IGNORE, np.zeros(6, np.float32), np.zeros(6, np.float32)
    xy = np.asarray(labels["agent_boxes"], np.float32)[row, :2]
    vel = np.asarray(labels["agent_vel"], np.float32)[row, :2]
    last = np.asarray(labels["agent_future"], np.float32)[row, -1]
    known = bool(np.asarray(labels["agent_future_mask"], bool)[row, -1])
    state = np.concatenate([xy, vel, last - xy if known else np.zeros(2, np.float32)]) / STATE_SCALE
    state_mask = np.array([1, 1, 1, 1, known, known], np.float32)
    return int(np.asarray(labels["agent_cls"])[row]), state.astype(np.float32), state_mask
