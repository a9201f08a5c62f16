"""One question, after HTTP parsing, for /ask and /v1/chat/completions alike: check it against
the server's bounds, prepare its scene (``AskEngine.prepare``), then answer it whole or as a
stream of pieces, stopping when the client goes away, and record its metrics."""

from __future__ import annotations

import asyncio
import math
import threading
import time
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass

from model.mllm.sampling import Sampling
from model.world.classes import COMMANDS
from service.asking import AskEngine, Prepared
from service.mllm.generation import Answer
from service.planning import decode_frames
from service.schemas import RigMeta
from service.state import ApiError, AppState


@dataclass
class Question:
    text: str
    sampling: Sampling
    command: str = "straight"
    frames: dict[str, bytes] | None = None  # camera -> JPEG or PNG; or frame_ref
    frame_ref: str | None = None
    rig: RigMeta | None = None  # ego2img for the sent image size, if not the default rig


def engine(state: AppState) -> AskEngine:
    """The MLLM, or a clear 404 when this server does not serve one."""
    if state.ask is None:
        why = state.ask_error or "this server serves no MLLM: start it with --ask true"
        raise ApiError(404, "ask_disabled", why)
    return state.ask


def check(state: AppState, q: Question) -> None:
    """The bounds a question must keep (422 with the bound in the message)."""
    s, rt = state.settings, engine(state).runtime
    if not q.text.strip():
        raise ApiError(422, "bad_question", "the question is empty")
    if len(q.text) > s.ask_max_question_chars:
        raise ApiError(422, "question_too_long", f"the question has {len(q.text)} characters; the most is "
                       f"{s.ask_max_question_chars}")  # fmt: skip
    if q.sampling.max_new_tokens > s.ask_max_new_tokens:
        raise ApiError(422, "max_new_tokens", f"max_new_tokens {q.sampling.max_new_tokens} is over this "
                       f"server's bound, {s.ask_max_new_tokens}")  # fmt: skip
    prompt = rt.scene_len + len(rt.prompt_ids(q.text))
    if prompt + q.sampling.max_new_tokens > rt.max_len:
        raise ApiError(422, "too_long", f"{prompt} prompt positions and {q.sampling.max_new_tokens} new "
                       f"tokens exceed the MLLM's {rt.max_len} positions")  # fmt: skip
    if (q.frames is None) == (q.frame_ref is None):
        raise ApiError(422, "frames_or_frame_ref", "send the six camera frames or a frame_ref, not both")


async def prepare(state: AppState, q: Question, t0: float) -> Prepared:
    ask = engine(state)
    decode = None
    if q.frames is not None:
        rig = q.rig or RigMeta()
        budget = state.settings.decode_budget_ms / 1e3

        def decode():  # in the ask pool: /plan's decode threads stay /plan's
            return decode_frames(ask.runtime, q.frames, rig, state.decode_rate, budget, math.inf)

    return await ask.prepare(q.text, q.sampling, t0, decode, COMMANDS.index(q.command), q.frame_ref)


async def watch_disconnect(receive, stop: threading.Event) -> None:
    """Set ``stop`` when the client goes away (the body was read already: what comes is that)."""
    while not stop.is_set():
        message = await receive()
        if message["type"] == "http.disconnect":
            stop.set()


async def answer(state: AppState, job: Prepared, receive, t0: float) -> tuple[Answer, dict[str, float]]:
    """The whole answer and its timing (``record``); generation stops if the client disconnects."""
    stop = threading.Event()
    watcher = asyncio.create_task(watch_disconnect(receive, stop))
    try:
        a = await engine(state).generate(job, stop=stop)
    finally:
        stop.set()
        watcher.cancel()
    return a, record(state, job, a, t0)


async def pieces(state: AppState, job: Prepared, t0: float) -> AsyncIterator[str | tuple[Answer, dict]]:
    """The answer's pieces as they are released, then (the ``Answer``, its timing). Closing the
    iterator early (the streaming response's client went away) stops the generation at its next
    token; that answer is still recorded, as cancelled."""
    loop, queue, stop = asyncio.get_running_loop(), asyncio.Queue(), threading.Event()
    emit = lambda p: loop.call_soon_threadsafe(queue.put_nowait, p)  # noqa: E731 (the pool's thread calls it)
    task = asyncio.ensure_future(engine(state).generate(job, emit, stop))
    try:
        while True:
            getter = asyncio.ensure_future(queue.get())
            await asyncio.wait({getter, task}, return_when=asyncio.FIRST_COMPLETED)
            if getter.done():
                yield getter.result()
                continue
            getter.cancel()
            while not queue.empty():
                yield queue.get_nowait()
            a = task.result()
            yield a, record(state, job, a, t0)
            return
    finally:
        if not task.done():
            stop.set()

            def late(t: asyncio.Future) -> None:
                if not t.cancelled() and t.exception() is None:
                    record(state, job, t.result(), t0)

            task.add_done_callback(late)


def request_id() -> str:
    return uuid.uuid4().hex


def record(state: AppState, job: Prepared, a: Answer, t0: float) -> dict[str, float]:
    """Metrics of one answer; returns its timing in ms (what the response reports)."""
    total_s = time.perf_counter() - t0
    before = job.queue_s + job.decode_s + job.scene_s  # arrival to the prefill
    gen_s = a.total_s - a.ttft_s
    finish = "cancelled" if a.cancelled else a.finish_reason
    if state.metrics is not None and state.metrics.ask is not None:
        state.metrics.ask.answered(a.prompt_tokens, a.completion_tokens, before + a.ttft_s, total_s, gen_s,
                                   finish)  # fmt: skip
    rate = (a.completion_tokens - 1) / gen_s if a.completion_tokens > 1 and gen_s > 0 else 0.0
    seconds = {"decode": job.decode_s, "queue": job.queue_s, "scene": job.scene_s, "ttft": before + a.ttft_s,
               "total": total_s}  # fmt: skip
    return {f"{k}_ms": v * 1e3 for k, v in seconds.items()} | {"tokens_per_s": rate}
