"""One /plan request, after HTTP parsing: decode the six frames, fetch the stream's previous
BEV, queue for a batch, keep the new BEV, and shape the response."""

from __future__ import annotations

import asyncio
import functools
import math
import time
import uuid
from collections import deque

import numpy as np

from model.postprocess import decode_agents, decode_map
from model.world.camera import CAMERAS, CameraRig
from model.world.classes import AGENT_CLASSES, MAP_CLASSES
from service.asking import Frame
from service.batcher import DeadlineExceeded
from service.decode import DecodeRate, FrameError, Opened, SlowHeader, scale_ego2img
from service.models import PlanInput, ServedModel
from service.schemas import Agent, EgoMotion, MapElement, PlanMeta, PlanResponse, Timing, Waypoint
from service.state import ApiError, AppState

INCLUDES = ("agents", "map")


def check_cameras(names: list[str]) -> None:
    seen = set()
    for name in names:
        if name not in CAMERAS:
            raise ApiError(
                422, "unknown_camera", f"unknown camera {name!r}; cameras are {', '.join(CAMERAS)}"
            )
        if name in seen:
            raise ApiError(422, "duplicate_camera", f"camera {name} sent twice")
        seen.add(name)
    missing = [c for c in CAMERAS if c not in seen]
    if missing:
        raise ApiError(422, "missing_camera", f"missing camera(s): {', '.join(missing)}")


@functools.lru_cache(maxsize=16)
def rig_ego2img(h: int, w: int) -> np.ndarray:
    """The default rig's ego2img at a frame size, built once per size (not per request)."""
    e2i = CameraRig.build(h, w).ego2img
    e2i.flags.writeable = False  # shared between requests: scale_ego2img copies it
    return e2i


def open_frames(
    model: ServedModel,
    frames: dict[str, bytes],
    meta: PlanMeta,
    rate: DecodeRate | None = None,
    budget_s: float = math.inf,
    left_s: float = math.inf,
    slow_ok: bool = True,
) -> tuple[dict[str, Opened], np.ndarray]:
    """The six frames' headers, read and checked before any pixel is decoded -> (camera -> its
    opened frame, ego2img [6, 4, 4] scaled to the model's size). Frames whose declared pixels would
    take longer than ``budget_s`` to decode are refused (422), and ones that would not decode in
    the ``left_s`` the request has left get 504. ``slow_ok=False``: SlowHeader for a header that
    may take real work to read (``Opened``)."""
    opened = {}
    for cam in CAMERAS:
        try:
            opened[cam] = Opened(frames[cam], slow_ok)
        except FrameError as err:
            raise ApiError(422, "bad_image", f"{cam}: {err}") from None
    sizes = sorted({f.hw for f in opened.values()})
    if len(sizes) != 1:
        raise ApiError(422, "mixed_sizes", f"all cameras must send one image size, got {sizes}")
    rate = rate or DecodeRate()
    est = rate.estimate_s(list(opened.values()), model.image_size)
    if est > budget_s:
        (h, w), kind = sizes[0], opened[CAMERAS[0]].kind
        raise ApiError(422, "decode_budget", f"six {w}x{h} {kind} frames would take ~{est * 1e3:.0f} ms "
                       f"to decode, over the {budget_s * 1e3:.0f} ms a request may spend on it; send "
                       "camera-size frames, or JPEG (decoded at a fraction of its size)")  # fmt: skip
    if est > left_s:
        raise ApiError(504, "deadline", f"~{est * 1e3:.3g} ms of decoding would not end in the "
                       f"{max(0.0, left_s) * 1e3:.3g} ms left before the deadline")  # fmt: skip
    src_hw = sizes[0]
    e2i = np.asarray(meta.ego2img, np.float32) if meta.ego2img is not None else rig_ego2img(*src_hw)
    return opened, scale_ego2img(e2i, src_hw, model.image_size)


def decode_opened(
    opened: dict[str, Opened], cams: tuple[str, ...], size: tuple[int, int]
) -> list[np.ndarray]:
    """``cams``' frames decoded to ``size`` = (H, W): uint8 [H, W, 3] each, in order."""
    images = []
    for cam in cams:
        try:
            images.append(opened[cam].decode(size))
        except FrameError as err:
            raise ApiError(422, "bad_image", f"{cam}: {err}") from None
    return images


def decode_taking(
    opened: dict[str, Opened], todo: deque[str], size: tuple[int, int]
) -> dict[str, np.ndarray]:
    """Cameras taken from ``todo`` one at a time and decoded to ``size``, until it is empty ->
    camera -> uint8 [H, W, 3]. ``todo`` is shared by the threads decoding one request (popleft is
    atomic); a failure empties it, so that the others stop too."""
    images = {}
    while True:
        try:
            cam = todo.popleft()
        except IndexError:
            return images
        try:
            images[cam] = decode_opened(opened, (cam,), size)[0]
        except BaseException:
            todo.clear()
            raise


def decode_frames(
    model: ServedModel,
    frames: dict[str, bytes],
    meta: PlanMeta,
    rate: DecodeRate | None = None,
    budget_s: float = math.inf,
    left_s: float = math.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """All six cameras in the calling thread -> images uint8 [6, H, W, 3] at the model's size,
    ego2img [6, 4, 4] for that size (the checks of ``open_frames`` first)."""
    opened, ego2img = open_frames(model, frames, meta, rate, budget_s, left_s)
    return np.stack(decode_opened(opened, CAMERAS, model.image_size)), ego2img


def remaining_s(state: AppState, t0: float) -> float:
    return state.settings.deadline_ms / 1e3 - (time.perf_counter() - t0)


def _deadline(state: AppState) -> ApiError:
    return ApiError(504, "deadline", f"no plan within {state.settings.deadline_ms:g} ms")


def _timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


async def decode_in_pool(state: AppState, model: ServedModel, meta: PlanMeta, frames: dict[str, bytes],
                         t0: float) -> tuple[np.ndarray, np.ndarray, float]:  # fmt: skip
    """The headers read and checked first: JPEG headers on the event loop (libjpeg-turbo reads six
    in about 30 us, less than a trip to the pool and back), others in the decode pool (a PNG's
    ancillary chunks can take real work to read: never on the loop). Then the six cameras decoded
    by as many pool tasks as it has threads, each taking the next camera left until none is:
    balanced when frames differ in size or a thread starts late, on an idle server the second
    core does its share, and no pool thread ever waits for another's task, so a busy pool cannot
    deadlock. -> (images uint8 [6, H, W, 3], ego2img [6, 4, 4], the decode work in seconds: the
    threads' time, not the wait for them)."""
    loop = asyncio.get_running_loop()
    budget, left = state.settings.decode_budget_ms / 1e3, remaining_s(state, t0)
    args = (model, frames, meta, state.decode_rate, budget, left)
    try:
        (opened, ego2img), open_s = _timed(functools.partial(open_frames, slow_ok=False), *args)
    except SlowHeader:
        (opened, ego2img), open_s = await loop.run_in_executor(state.decoding, _timed, open_frames, *args)
    todo = deque(CAMERAS)
    n = max(1, min(state.settings.decode_threads, len(CAMERAS)))
    parts = await asyncio.gather(
        *(loop.run_in_executor(state.decoding, _timed, decode_taking, opened, todo, model.image_size)
          for _ in range(n)),
        return_exceptions=True,  # every part retrieved, the first failure raised below
    )  # fmt: skip
    for part in parts:
        if isinstance(part, BaseException):
            raise part
    by_cam = {cam: img for images, _ in parts for cam, img in images.items()}
    return np.stack([by_cam[c] for c in CAMERAS]), ego2img, open_s + sum(s for _, s in parts)


async def _decode_and_run(
    state: AppState,
    model_name: str,
    meta: PlanMeta,
    frames: dict[str, bytes],
    t0: float,
    mode: str = "vision",
):
    """The admitted frame's expensive stages, the deadline checked before each: decode (sized by
    its headers first), the stream's previous state, the batch. -> (outputs, BatchInfo, decode
    seconds, the frame as planned (its prev_bev: the state fused, or None), why)."""
    model = state.models[model_name]
    td = time.perf_counter()
    images, ego2img, work_s = await decode_in_pool(state, model, meta, frames, t0)
    decode_s = time.perf_counter() - td  # with the wait for the decode threads
    state.metrics.decode.labels(model_name).observe(decode_s)
    state.admission[model_name].observe_decode(work_s)  # the cost itself: the wait is the backlog

    prev, why = None, "no_stream" if not meta.stream_id else "not_temporal"
    if meta.stream_id and model.temporal:
        prev, why = state.streams.previous(model_name, meta.stream_id, meta.timestamp,
                                           state.settings.stream_max_gap_s)  # fmt: skip
    status = None if meta.ego_status is None else np.asarray(meta.ego_status, np.float32)
    frame = PlanInput(images, ego2img, meta.command_index, status, prev)
    feed = model.feed([frame])
    left = remaining_s(state, t0)
    if left <= 0:  # spent decoding: queueing it would only waste a batch slot
        raise _deadline(state)
    try:
        batchers = state.dual_batchers if mode == "dual" else state.batchers
        out, info = await batchers[model_name].submit(feed, left)
    except DeadlineExceeded:
        raise _deadline(state) from None
    out = {k: v[0] for k, v in out.items()}  # the one row
    if meta.stream_id and model.temporal:
        state.streams.put(model_name, meta.stream_id, out["bev"], meta.timestamp)
    return out, info, decode_s, frame, why


def keep_for_ask(state: AppState, model: ServedModel, request_id: str, frame: PlanInput) -> None:
    """Keep the frame for /ask's ``frame_ref`` when the MLLM sees this model's input size; the
    stream state it was fused with only when the MLLM's encoder is this very model."""
    ask = state.ask
    if ask is None or tuple(model.image_size) != tuple(ask.runtime.image_size):
        return
    prev = frame.prev_bev if model.version == ask.runtime.encoder_version else None
    ask.recent.put(request_id, Frame(frame.images, frame.ego2img, frame.command, prev))


async def plan(
    state: AppState, model_name: str, meta: PlanMeta, frames: dict[str, bytes], include: set[str], t0: float,
    mode: str = "vision",
) -> PlanResponse:  # fmt: skip
    model = state.models[model_name]
    if model.uses_ego_status and meta.ego_status is None:
        raise ApiError(
            422, "missing_ego_status", f"model {model_name} plans from the ego status: send ego_status"
        )
    out, info, decode_s, frame, why = await _decode_and_run(state, model_name, meta, frames, t0, mode)
    prev, rid = frame.prev_bev, uuid.uuid4().hex
    keep_for_ask(state, model, rid, frame)
    state.metrics.queue.labels(model_name, mode).observe(info.queue_s)
    state.metrics.inference.labels(model_name, mode).observe(info.inference_s)
    state.metrics.planned(model_name, mode)

    times, traj = model.waypoint_times, out["trajectory"]
    total_s = time.perf_counter() - t0
    state.stats[model_name].ok(total_s, info.queue_s, info.inference_s)
    timing = Timing(decode_ms=decode_s * 1e3, queue_ms=info.queue_s * 1e3,
                    inference_ms=info.inference_s * 1e3, total_ms=total_s * 1e3)  # fmt: skip
    response = PlanResponse(
        request_id=rid, model=model_name, version=model.version, mode=mode, command=meta.command,
        waypoints=[Waypoint(t=t, x=float(x), y=float(y)) for t, (x, y) in zip(times, traj, strict=True)],
        stream_id=meta.stream_id, used_previous_frame=prev is not None, previous_frame=why,
        batch_size=info.batch_size,
        timing=timing,
    )  # fmt: skip
    if "mllm_trajectory" in out:  # dual: the MLLM head's plan from the same pooled features
        mllm = zip(times, out["mllm_trajectory"], strict=True)
        response.mllm_waypoints = [Waypoint(t=t, x=float(x), y=float(y)) for t, (x, y) in mllm]
    if prev is not None and "ego_motion" in out:
        dt = times[0]  # keyframes and waypoints share the 2 Hz clock (DESIGN §3)
        arc, yaw = (float(v) for v in out["ego_motion"])
        response.ego_motion = EgoMotion(speed_m_s=arc / dt, yaw_rate_rad_s=yaw / dt)
    if "agents" in include:
        dets = decode_agents(out["agent_logits"], out["agent_boxes"], out["agent_vel"], out["agent_future"])
        response.agents = [Agent(**(d | {"cls": AGENT_CLASSES[d["cls"]]})) for d in dets]
    if "map" in include:
        response.map = [
            MapElement(**(m | {"cls": MAP_CLASSES[m["cls"]]}))
            for m in decode_map(out["map_logits"], out["map_points"])
        ]
    return response
