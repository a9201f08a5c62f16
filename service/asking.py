"""The MLLM behind /ask and /v1/chat/completions, kept apart from /plan.

``AskEngine`` owns the torch-free MLLM (``service.mllm``), a thread pool of its own (its frames
are decoded there too, never in /plan's decode pool), its own admission (``AskSlots``: at most
``ask_queue`` requests running or waiting, refused at the door beyond that), and the recent /plan
frames a ``frame_ref`` names (``RecentFrames``). A question runs in two steps, both in that pool:
``prepare`` (decode or look up the frames, the scene graph), whose failures are still plain 4xx
answers, then ``generate`` (the token loop), which can stream and stops when the client leaves.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from model.mllm.sampling import Sampling
from service.admission import Overloaded
from service.mllm.generation import Answer, Generation
from service.mllm.runtime import MLLMRuntime, Scene
from service.state import ApiError


@dataclass
class Frame:
    """One /plan frame as its model saw it: images uint8 [6, H, W, 3], ego2img [6, 4, 4], the
    command, and the stream state it was fused with (None: none, or not the MLLM's encoder)."""

    images: np.ndarray
    ego2img: np.ndarray
    command: int
    prev_bev: np.ndarray | None


class RecentFrames:
    """The last ``size`` /plan frames by request_id (least recently used dropped first), so memory
    stays at ``size`` frames at the model's input size (Tiny: 276 KB each)."""

    def __init__(self, size: int):
        self.size = size
        self._frames: OrderedDict[str, Frame] = OrderedDict()
        self._lock = threading.Lock()  # the event loop writes, the ask pool reads

    def put(self, request_id: str, frame: Frame) -> None:
        if self.size <= 0:
            return
        with self._lock:
            self._frames[request_id] = frame
            while len(self._frames) > self.size:
                self._frames.popitem(last=False)

    def get(self, request_id: str) -> Frame | None:
        with self._lock:
            frame = self._frames.get(request_id)
            if frame is not None:
                self._frames.move_to_end(request_id)
            return frame

    def __len__(self) -> int:
        return len(self._frames)


class AskSlots:
    """/ask's admission: ``capacity`` requests in at once (running or waiting for the pool)."""

    def __init__(self, capacity: int):
        self.capacity, self.inside, self.running = capacity, 0, 0
        self._lock = threading.Lock()  # admitted on the event loop, started in the pool

    def admit(self) -> None:
        if self.inside >= self.capacity:
            raise Overloaded("ask_queue_full", f"{self.inside} questions in (capacity {self.capacity}); "
                             "retry shortly", 1)  # fmt: skip
        self.inside += 1

    def release(self) -> None:
        self.inside -= 1

    def started(self, delta: int) -> None:
        with self._lock:
            self.running += delta

    @property
    def waiting(self) -> int:
        return max(0, self.inside - self.running)


@dataclass
class Prepared:
    """A question ready to generate: the scene tokens, the sampling, and how long each step took."""

    scene: Scene
    question: str
    sampling: Sampling
    decode_s: float
    queue_s: float
    scene_s: float


class AskEngine:
    def __init__(self, runtime: MLLMRuntime, threads: int, queue: int, recent: int, max_wait_s: float):
        self.runtime = runtime
        self.pool = ThreadPoolExecutor(threads, thread_name_prefix="ask")
        self.slots = AskSlots(queue)
        self.recent = RecentFrames(recent)
        self.max_wait_s = max_wait_s

    async def prepare(self, question: str, sampling: Sampling, t0: float,
                      decode: Callable[[], tuple[np.ndarray, np.ndarray]] | None, command: int,
                      frame_ref: str | None) -> Prepared:  # fmt: skip
        """The scene tokens of the sent frames (``decode`` gives images and ego2img, in the pool)
        or of the /plan frame ``frame_ref`` names. 404 for an unknown frame_ref, 504 when the
        question waited longer than ``max_wait_s`` for the pool."""
        frame = None
        if frame_ref is not None:
            frame = self.recent.get(frame_ref)
            if frame is None:
                raise ApiError(404, "unknown_frame_ref", f"no recent /plan frame {frame_ref!r}: it is "
                               f"unknown or no longer kept (the last {self.recent.size} are)")  # fmt: skip

        def work() -> Prepared:
            start = time.perf_counter()
            queue_s = start - t0
            if queue_s > self.max_wait_s:
                raise ApiError(504, "deadline", f"waited {queue_s * 1e3:.0f} ms for the MLLM (the most "
                               f"is {self.max_wait_s * 1e3:.0f} ms)")  # fmt: skip
            self.slots.started(1)
            try:
                if frame is None:
                    images, ego2img = decode()
                    f = Frame(images, ego2img, command, None)
                else:
                    f = frame
                t = time.perf_counter()
                scene, _ = self.runtime.scene(f.images, f.ego2img, f.command, f.prev_bev)
                done = time.perf_counter()
                return Prepared(scene, question, sampling, t - start, queue_s, done - t)
            finally:
                self.slots.started(-1)

        return await asyncio.get_running_loop().run_in_executor(self.pool, work)

    async def generate(self, job: Prepared, emit: Callable[[str], None] | None = None,
                       stop: threading.Event | None = None) -> Answer:  # fmt: skip
        """Run the token loop in the pool; ``emit`` gets each released piece (from the pool's
        thread: it must be thread-safe); ``stop`` set ends it early (the answer says cancelled)."""
        stop = stop or threading.Event()

        def work() -> Answer:
            self.slots.started(1)
            try:
                gen = Generation(self.runtime, job.scene, job.question, job.sampling, stop.is_set)
                for piece in gen:
                    if emit is not None:
                        emit(piece)
                return gen.answer
            finally:
                self.slots.started(-1)

        return await asyncio.get_running_loop().run_in_executor(self.pool, work)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
