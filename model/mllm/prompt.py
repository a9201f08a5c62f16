"""What the MLLM reads around a question, torch-free (the service builds its prompts from this):
the prompt template, the special tokens, and the question's first DriveLM object tag, which the
tag pointer (``pointer.py``) turns into a scene token."""

from __future__ import annotations

import re

from model.world.camera import CAMERAS
from model.world.qa import REF_H, REF_W

PAD, BOS, EOS = "<pad>", "<bos>", "<eos>"
QUESTION, ANSWER = "Question: ", "\nAnswer:"  # the prompt around a question; the answer follows
TAG = re.compile(r"<c(\d+),(CAM_[A-Z_]+),(-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?)>")
TAG_FEATURES = 4  # camera index, u / width, v / height, present


def prompt_text(question: str) -> str:
    return f"{QUESTION}{question}{ANSWER}"


def answer_text(answer: str) -> str:
    return f" {answer}"


def question_tag(question: str) -> list[float]:
    """The first tag of a question as [camera index, u / W, v / H, 1], or zeros when it has none
    (or names a camera the rig does not have)."""
    for m in TAG.finditer(question):
        if m.group(2) in CAMERAS:
            u, v = float(m.group(3)) / REF_W, float(m.group(4)) / REF_H
            return [float(CAMERAS.index(m.group(2))), u, v, 1.0]
    return [0.0] * TAG_FEATURES


def question_row(question: str) -> int:
    """The agent row that ``question_tag``'s tag names (``<cK,...>`` is row K - 1), or -1."""
    for m in TAG.finditer(question):
        if m.group(2) in CAMERAS:
            return int(m.group(1)) - 1
    return -1
