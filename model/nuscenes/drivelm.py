"""DriveLM-nuScenes QA onto the world's QA records: ``{"category", "template", "question", "answer"}``.

DriveLM's JSON is ``{scene_token: {"key_frames": {sample_token: {"QA": {category: [{"Q", "A",
...}]}}}}}`` with the four categories the world uses (perception, prediction, planning,
behavior). Object tags such as ``<c1,CAM_FRONT,1088.3,497.5>`` stay in the text as DriveLM wrote
them; the tags of each pair are also listed under ``objects``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from model.world.qa import CATEGORIES

OBJECT_TAG = re.compile(r"<c\d+,CAM_[A-Z_]+,[-\d.]+,[-\d.]+>")


def load_drivelm(path: str | Path) -> dict[str, list[dict]]:
    """{sample_token: [QA record]} of a DriveLM file; categories other than the four are dropped."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"DriveLM file {path} is unreadable: {err}") from None
    out: dict[str, list[dict]] = {}
    for scene in data.values():
        for sample_token, frame in scene.get("key_frames", {}).items():
            pairs = out.setdefault(sample_token, [])
            for cat in CATEGORIES:
                for n, qa in enumerate(frame.get("QA", {}).get(cat, [])):
                    # DriveLM's question-only files have no answers: None, as model.ask reads it
                    q, a = str(qa["Q"]), (str(qa["A"]) if "A" in qa else None)
                    objects = sorted(set(OBJECT_TAG.findall(q + " " + (a or ""))))
                    pairs.append({"category": cat, "template": f"drivelm_{cat}", "question": q, "answer": a,
                                  "objects": objects, "index": n})  # fmt: skip
    return out
