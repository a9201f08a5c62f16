"""One /plan request, after HTTP parsing: decode the six frames, fetch the stream's previous
BEV, queue for a batch, keep the new BEV, and shape the response."""

from __future__ import annotations

import asyncio
import functools
import math
import time
import uuid

import numpy as np

from model.postprocess import decode_agents, decode_map
from model.world.camera import CAMERAS, CameraRig
from model.world.classes import AGENT_CLASSES, MAP_CLASSES
from service.asking import Frame
from service.batcher import DeadlineExceeded
from service.decode import DecodeRate, FrameError, Opened, scale_ego2img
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


def decode_frames(
    model: ServedModel,
    frames: dict[str, bytes],
    meta: PlanMeta,
    rate: DecodeRate | None = None,
    budget_s: float = math.inf,
    left_s: float = math.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """All six cameras, in the calling thread (a decode-pool thread when serving) -> images uint8
    [6, H, W, 3] at the model's size, ego2img [6, 4, 4] for that size. The headers come first:
    frames whose declared pixels would take longer than ``budget_s`` to decode are refused (422),
    and ones that would not decode in the ``left_s`` the request has left get 504, undecoded."""
    opened = {}
    for cam in CAMERAS:
        try:
            opened[cam] = Opened(frames[cam])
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
    images = []
    for cam in CAMERAS:
        try:
            images.append(opened[cam].decode(model.image_size))
        except FrameError as err:
            raise ApiError(422, "bad_image", f"{cam}: {err}") from None
    src_hw = sizes[0]
    e2i = np.asarray(meta.ego2img, np.float32) if meta.ego2img is not None else rig_ego2img(*src_hw)
    return np.stack(images), scale_ego2img(e2i, src_hw, model.image_size)


def remaining_s(state: AppState, t0: float) -> float:
    return state.settings.deadline_ms / 1e3 - (time.perf_counter() - t0)


def _deadline(state: AppState) -> ApiError:
    return ApiError(504, "deadline", f"no plan within {state.settings.deadline_ms:g} ms")


def _timed_decode(*args) -> tuple[np.ndarray, np.ndarray, float]:
    t = time.perf_counter()
    images, ego2img = decode_frames(*args)
    return images, ego2img, time.perf_counter() - t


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
    loop = asyncio.get_running_loop()
    td = time.perf_counter()
    budget, left = state.settings.decode_budget_ms / 1e3, remaining_s(state, t0)
    # one pool task per request, not per camera: splitting the six cameras measured no faster
    # (PNG 7.0 ms either way) and costs six executor round trips on the hot path
    images, ego2img, work_s = await loop.run_in_executor(
        state.decoding, _timed_decode, model, frames, meta, state.decode_rate, budget, left
    )
    decode_s = time.perf_counter() - td  # with the wait for a decode thread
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
