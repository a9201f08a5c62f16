"""Per-model inference statistics in the shape of Triton's statistics extension
(``GET /v2/models/{name}/stats``), so ``tritonclient``'s ``get_inference_statistics`` works:
counts and cumulative nanoseconds of successful and failed requests, their queueing and their
inference, over every path (``/plan`` and V2 infer)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field


@dataclass
class ModelStats:
    success: int = 0
    success_ns: int = 0
    fail: int = 0
    fail_ns: int = 0
    queue_ns: int = 0
    infer_ns: int = 0
    executions: int = 0
    last_ms: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def ok(self, total_s: float, queue_s: float, infer_s: float, frames: int = 1) -> None:
        with self.lock:
            self.success += frames
            self.success_ns += int(total_s * 1e9)
            self.queue_ns += int(queue_s * 1e9)
            self.infer_ns += int(infer_s * 1e9)
            self.executions += 1
            self.last_ms = int(time.time() * 1e3)

    def failed(self, total_s: float) -> None:
        with self.lock:
            self.fail += 1
            self.fail_ns += int(total_s * 1e9)

    def as_triton(self, name: str, version: str) -> dict:
        with self.lock:
            return {
                "name": name,
                "version": version,
                "last_inference": self.last_ms,
                "inference_count": self.success,
                "execution_count": self.executions,
                "inference_stats": {
                    "success": {"count": self.success, "ns": self.success_ns},
                    "fail": {"count": self.fail, "ns": self.fail_ns},
                    "queue": {"count": self.success, "ns": self.queue_ns},
                    "compute_infer": {"count": self.success, "ns": self.infer_ns},
                },
                "batch_stats": [],
            }
