"""py-spy's samples of a running server, charged to the stages of a ``/plan`` request.

py-spy (``record --format raw --threads``) samples each thread's Python stack from outside the
process; each thread's exact CPU comes from ``/proc``. A thread's CPU is split over the stages
its samples fall in, so the stages add up to the process's CPU; a thread the sampler never sees
has no Python frames (ONNX Runtime's intra-op pool).
"""

from __future__ import annotations

import os
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

# (stage, test on one sampled frame "func (file:line)"). A sample is charged to the stage of the
# innermost frame that passes a test before the last; only a stack with none is the framework's
# (so starlette reading the body inside read_multipart is the multipart stage's)
RULES = (
    ("inference (ORT)", lambda fn, f: "onnxruntime" in f),
    ("resize", lambda fn, f: fn == "resize" and "PIL" in f),
    ("decode (JPEG)", lambda fn, f: "simplejpeg" in f or "PIL" in f or "service/decode.py" in f
     or fn in ("decode_in_pool", "open_frames", "decode_opened", "decode_taking",
               "decode_frames")),  # fmt: skip
    ("multipart", lambda fn, f: "multipart" in f or "formparsers" in f or fn == "read_multipart"),
    ("stream state", lambda fn, f: "service/streams.py" in f),
    ("feed", lambda fn, f: fn == "feed" and "service/models.py" in f),
    ("batcher", lambda fn, f: "service/batcher.py" in f or fn == "_decode_and_run"),  # the glue to it
    ("metrics", lambda fn, f: "prometheus_client" in f or "service/metrics.py" in f),
    ("response (build, JSON)", lambda fn, f: "pydantic" in f or "json" in f or "responses.py" in f
     or "model/postprocess" in f or fn in ("serialize_response", "jsonable_encoder", "plan")),  # fmt: skip
    ("HTTP + framework", lambda fn, f: any(k in f for k in ("uvicorn", "httptools", "starlette", "fastapi",
                                                            "asyncio", "uvloop", "anyio", "service/"))),
)  # fmt: skip
OTHER, NATIVE = "other Python", "native threads (ORT's pool)"


def stage_of(stack: list[str]) -> str:
    """The stage a sampled stack (root first, frames as py-spy writes them) is charged to."""
    # py-spy names methods Class.method: the tests look at the function's own name
    frames = [(fn.rpartition(".")[2], where) for fn, _, where in (f.partition(" (") for f in reversed(stack))]
    for rules in (RULES[:-1], RULES[-1:]):
        for fn, where in frames:
            for stage, test in rules:
                if test(fn, where):
                    return stage
    return OTHER


THREAD = re.compile(r"^thread \((\d+)\)(?:: (.*))?$")  # py-spy --threads: "thread (TID): name"


@dataclass
class Sampled:
    """One thread's samples: its Python name, samples per stage, per (stage, innermost frame)."""

    name: str
    stages: Counter = field(default_factory=Counter)
    leaves: Counter = field(default_factory=Counter)


def read_raw(text: str) -> dict[int, Sampled]:
    """py-spy's ``--format raw --threads`` (``thread (TID): name;frame;... count``, a line a
    stack) -> the sampled threads by OS thread id."""
    threads: dict[int, Sampled] = {}
    for line in text.splitlines():
        stack, _, count = line.rpartition(" ")
        frames = stack.split(";")
        head = THREAD.match(frames[0])
        if head is None or not count.isdigit() or len(frames) < 2:
            continue
        t = threads.setdefault(int(head[1]), Sampled(head[2] or "?"))
        stage = stage_of(frames[1:])
        t.stages[stage] += int(count)
        t.leaves[stage, frames[-1]] += int(count)
    return threads


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process, all its threads, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int) -> dict[int, float]:
    """CPU seconds (user + system) of each thread of a process, by OS thread id, from /proc."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            fields = (task / "stat").read_text().rpartition(")")[2].split()
        except OSError:  # it ended between the listing and the read
            continue
        out[int(task.name)] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return out


def charge(cpu_ms: dict[int, float], sampled: dict[int, Sampled]) -> dict:
    """Each thread's CPU (exact, from /proc) split over stages in proportion to its samples; a
    thread the sampler never saw is native (ONNX Runtime's pool: no Python frames to sample).
    -> {"stages_ms", "threads_ms" (by role: the Python name less its pool index), "top_frames"
    (overall), "thread_frames" (role -> its top frames)}."""
    stages, roles, leaves, by_role = Counter(), Counter(), Counter(), {}
    for tid, ms in cpu_ms.items():
        t = sampled.get(tid)
        total = sum(t.stages.values()) if t else 0
        if not total:
            stages[NATIVE] += ms
            roles[NATIVE] += ms
            continue
        role = re.sub(r"_\d+$", "", t.name)
        roles[role] += ms
        for stage, n in t.stages.items():
            stages[stage] += ms * n / total
        for key, n in t.leaves.items():
            leaves[key] += ms * n / total
            by_role.setdefault(role, Counter())[key] += ms * n / total

    def top(c: Counter, k: int) -> list[dict]:
        return [{"stage": st, "frame": fr, "ms": ms} for (st, fr), ms in c.most_common(k)]

    return {"stages_ms": dict(stages), "threads_ms": dict(roles), "top_frames": top(leaves, 12),
            "thread_frames": {role: top(c, 6) for role, c in by_role.items()}}  # fmt: skip
