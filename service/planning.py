"""One /plan request, after HTTP parsing: decode the six frames, fetch the stream's previous
BEV, queue for a batch, keep the new BEV, and shape the response."""

from __future__ import annotations

import asyncio
import functools
import time

import numpy as np

from model.postprocess import decode_agents, decode_map
from model.world.camera import CAMERAS, CameraRig
from model.world.classes import AGENT_CLASSES, MAP_CLASSES
from service.batcher import DeadlineExceeded, QueueFull
from service.decode import FrameError, decode_frame, scale_ego2img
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
    model: ServedModel, frames: dict[str, bytes], meta: PlanMeta
) -> tuple[np.ndarray, np.ndarray]:
    """All six cameras, in the calling thread (a decode-pool thread when serving) -> images uint8
    [6, H, W, 3] at the model's size, ego2img [6, 4, 4] for that size."""
    images, sizes = [], set()
    for cam in CAMERAS:
        try:
            img, src = decode_frame(frames[cam], model.image_size)
        except FrameError as err:
            raise ApiError(422, "bad_image", f"{cam}: {err}") from None
        images.append(img)
        sizes.add(src)
    if len(sizes) != 1:
        raise ApiError(422, "mixed_sizes", f"all cameras must send one image size, got {sorted(sizes)}")
    (src_hw,) = sizes
    e2i = np.asarray(meta.ego2img, np.float32) if meta.ego2img is not None else rig_ego2img(*src_hw)
    return np.stack(images), scale_ego2img(e2i, src_hw, model.image_size)


async def plan(
    state: AppState, model_name: str, meta: PlanMeta, frames: dict[str, bytes], include: set[str], t0: float
) -> PlanResponse:
    model = state.models[model_name]
    if model.uses_ego_status and meta.ego_status is None:
        raise ApiError(
            422, "missing_ego_status", f"model {model_name} plans from the ego status: send ego_status"
        )
    loop = asyncio.get_running_loop()
    td = time.perf_counter()
    # one pool task per request, not per camera: splitting the six cameras measured no faster
    # (PNG 7.0 ms either way) and costs six executor round trips on the hot path
    images, ego2img = await loop.run_in_executor(state.decoding, decode_frames, model, frames, meta)
    decode_s = time.perf_counter() - td
    state.metrics.decode.labels(model_name).observe(decode_s)

    prev, why = None, "no_stream" if not meta.stream_id else "not_temporal"
    if meta.stream_id and model.temporal:
        prev, why = state.streams.previous(model_name, meta.stream_id, meta.timestamp,
                                           state.settings.stream_max_gap_s)  # fmt: skip
    status = None if meta.ego_status is None else np.asarray(meta.ego_status, np.float32)
    item = PlanInput(images, ego2img, meta.command_index, status, prev)
    remaining = state.settings.deadline_ms / 1e3 - (time.perf_counter() - t0)
    if remaining <= 0:  # spent decoding: queueing it would only waste a batch slot
        raise ApiError(504, "deadline", f"no plan within {state.settings.deadline_ms:g} ms")
    try:
        out, info = await state.batchers[model_name].submit(item, remaining)
    except QueueFull:
        raise ApiError(503, "queue_full", f"model {model_name} is at capacity; retry shortly",
                       headers={"Retry-After": "1"}) from None  # fmt: skip
    except DeadlineExceeded:
        raise ApiError(504, "deadline", f"no plan within {state.settings.deadline_ms:g} ms") from None
    if meta.stream_id and model.temporal:
        state.streams.put(model_name, meta.stream_id, out["bev"], meta.timestamp)
    state.metrics.queue.labels(model_name, "vision").observe(info.queue_s)
    state.metrics.inference.labels(model_name, "vision").observe(info.inference_s)
    state.metrics.planned(model_name, "vision")

    times, traj = model.waypoint_times, out["trajectory"]
    total_s = time.perf_counter() - t0
    state.stats[model_name].ok(total_s, info.queue_s, info.inference_s)
    timing = Timing(decode_ms=decode_s * 1e3, queue_ms=info.queue_s * 1e3,
                    inference_ms=info.inference_s * 1e3, total_ms=total_s * 1e3)  # fmt: skip
    response = PlanResponse(
        model=model_name, version=model.version, mode="vision", command=meta.command,
        waypoints=[Waypoint(t=t, x=float(x), y=float(y)) for t, (x, y) in zip(times, traj, strict=True)],
        stream_id=meta.stream_id, used_previous_frame=prev is not None, previous_frame=why,
        batch_size=info.batch_size,
        timing=timing,
    )  # fmt: skip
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
