"""What one comparison loads: a served model in one of ``/plan``'s modes.

``--models tiny,dima_tiny,dima_tiny:dual`` names three targets: ``tiny`` and ``dima_tiny`` planned
by their vision planner (``/plan?model=NAME``), and ``dima_tiny`` in dual mode
(``/plan?model=dima_tiny&mode=dual``, served from its ``dual.onnx``), so a report can set a
model's dual latency beside its own vision latency.
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass
from enum import StrEnum

_NAME = re.compile(r"[A-Za-z0-9_.-]+")


class Mode(StrEnum):
    VISION = "vision"
    DUAL = "dual"


@dataclass(frozen=True)
class Target:
    model: str  # the served model's name (its folder under the model directory)
    mode: Mode = Mode.VISION

    @property
    def label(self) -> str:
        """How reports and file names call it: the model's name, ``NAME:dual`` for dual mode."""
        return self.model if self.mode is Mode.VISION else f"{self.model}:{self.mode}"

    @property
    def path(self) -> str:
        """The request path, query included."""
        return f"/plan?model={self.model}" + ("" if self.mode is Mode.VISION else f"&mode={self.mode}")

    @property
    def slug(self) -> str:
        """The label as a file name part (no colon)."""
        return self.label.replace(":", "-")


def target(text: str) -> Target:
    """'tiny' or 'dima_tiny:dual' -> a Target; anything else raises ValueError."""
    name, _, mode = text.strip().partition(":")
    if not _NAME.fullmatch(name) or mode not in ("", *Mode):
        raise ValueError(text)
    return Target(name, Mode(mode or Mode.VISION))


def targets(text: str) -> list[Target]:
    """The ``--models`` flag: comma-separated, distinct."""
    try:
        found = [target(v) for v in text.split(",")]
    except ValueError:
        found = []
    if not found or len(set(found)) != len(found):
        raise argparse.ArgumentTypeError(
            f"--models takes distinct model names like tiny,base (NAME:dual for dual mode), got {text!r}"
        )
    return found


def served(found: list[Target]) -> list[str]:
    """The models a server must load for these targets, each once, in order."""
    return list(dict.fromkeys(t.model for t in found))
