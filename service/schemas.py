"""Request and response bodies of the HTTP API (pydantic), with the descriptions /docs shows."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from model.world.camera import CAMERAS
from model.world.classes import COMMANDS

Command = Literal["right", "left", "straight"]
# |speed| up to 50 m/s, |accel| up to 15 m/s^2, |yaw rate| up to 2 rad/s: beyond any car
EGO_STATUS_LIMITS = (50.0, 15.0, 2.0)


PreviousFrame = Literal["fused", "no_stream", "not_temporal", "first_frame", "gap", "not_after_previous"]


class RigMeta(BaseModel):
    """The camera rig's projections, when it is not the default one (/plan and /ask)."""

    model_config = ConfigDict(extra="forbid")

    ego2img: list[list[list[float]]] | None = Field(
        None, description="6 x 4 x 4 projections for the sent image size, in camera order (default: the rig)"
    )

    @field_validator("ego2img")
    @classmethod
    def _ego2img(cls, v):
        if v is None:
            return v
        if len(v) != len(CAMERAS) or any(len(m) != 4 or any(len(r) != 4 for r in m) for m in v):
            raise ValueError("ego2img must be 6 x 4 x 4")
        if not all(math.isfinite(x) for m in v for r in m for x in r):
            raise ValueError("ego2img must be finite")
        return v


class PlanMeta(RigMeta):
    """What accompanies the frames (the ``meta`` part of a multipart request)."""

    model_config = ConfigDict(extra="forbid")

    command: Command = Field(description="driving command from the route: right, left or straight")
    ego_status: list[float] | None = Field(
        None, description="[speed m/s, acceleration m/s^2, yaw rate rad/s]; required by '+' models"
    )
    stream_id: str | None = Field(
        None, min_length=1, max_length=128,
        description="one id per vehicle: consecutive keyframes (2 Hz, as trained) fuse the previous BEV",
    )  # fmt: skip
    timestamp: float | None = Field(
        None, ge=0, le=1e12, allow_inf_nan=False,
        description="seconds, monotonic per stream: the previous state is fused only when this frame "
        "follows it within the server's stream_max_gap_s (default 0.75 s; keyframes are 0.5 s apart)",
    )  # fmt: skip

    @field_validator("ego_status")
    @classmethod
    def _status(cls, v: list[float] | None) -> list[float] | None:
        if v is None:
            return v
        if len(v) != 3:
            raise ValueError("ego_status must be [speed, acceleration, yaw_rate]")
        for x, limit, name in zip(v, EGO_STATUS_LIMITS, ("speed", "acceleration", "yaw_rate"), strict=True):
            if not math.isfinite(x) or abs(x) > limit:
                raise ValueError(f"ego_status {name} must be finite and within ±{limit}")
        return v

    @property
    def command_index(self) -> int:
        return COMMANDS.index(self.command)


class PlanJSON(PlanMeta):
    """``application/json`` form of a /plan request: the frames base64-encoded."""

    images: dict[str, str] = Field(description="camera name -> base64 JPEG or PNG, all six cameras")


class Waypoint(BaseModel):
    t: float = Field(description="seconds from now")
    x: float = Field(description="metres forward (ego frame, origin at the rear axle)")
    y: float = Field(description="metres left")


class Timing(BaseModel):
    decode_ms: float = Field(description="decoding and resizing the frames")
    queue_ms: float = Field(description="waiting for a batch")
    inference_ms: float = Field(description="ONNX Runtime time of the batch")
    total_ms: float = Field(description="in the server, from request to response")


class EgoMotion(BaseModel):
    speed_m_s: float = Field(description="the ego's speed since the previous keyframe, as the cameras see it")
    yaw_rate_rad_s: float = Field(description="its yaw rate over the same interval, positive to the left")


class Agent(BaseModel):
    score: float
    cls: str = Field(description="car, truck, bus, pedestrian, cyclist or barrier")
    box: list[float] = Field(description="x, y, z, length, width, height (m), yaw (rad)")
    velocity: list[float] = Field(description="vx, vy (m/s)")
    future: list[list[float]] = Field(description="6 future centres (m), 0.5 s apart")


class MapElement(BaseModel):
    score: float
    cls: str = Field(description="divider, ped_crossing or boundary")
    points: list[list[float]] = Field(description="polyline (m)")


class PlanResponse(BaseModel):
    request_id: str = Field(description="names this frame for /ask's frame_ref (while the server keeps it)")
    model: str
    version: str = Field(description="the served graph's version (name, step, sha256 prefix)")
    mode: Literal["vision", "dual"]
    command: Command
    waypoints: list[Waypoint] = Field(description="the planned trajectory (dual: the vision head's)")
    mllm_waypoints: list[Waypoint] | None = Field(
        None, description="mode=dual only: the MLLM planning head's trajectory from the same pooled features"
    )
    stream_id: str | None = None
    used_previous_frame: bool = Field(description="whether the stream's previous BEV was fused")
    previous_frame: PreviousFrame = Field(
        description="why or why not: fused, no_stream (no stream_id), not_temporal (the model fuses "
        "nothing), first_frame (none kept: new, expired or evicted), gap (the timestamp is more than "
        "stream_max_gap_s after the previous one), not_after_previous (a repeated or older timestamp)"
    )  # fmt: skip
    batch_size: int = Field(description="requests that shared this inference call")
    timing: Timing
    ego_motion: EgoMotion | None = Field(
        None, description="visual odometry; left out for a stream's first frame and for models without it"
    )
    agents: list[Agent] | None = None
    map: list[MapElement] | None = None


class Card(BaseModel):
    """The fields OpenAI's model list has, so its client's ``models.list()`` reads ours."""

    id: str = Field(description="the model's name: what ?model= and the chat API's model take")
    object: Literal["model"] = "model"
    created: int = Field(description="when this server loaded it (Unix seconds)")
    owned_by: str = "dima-serve"
    kind: Literal["planner", "mllm"]
    name: str
    version: str


class ModelCard(Card):
    kind: Literal["planner", "mllm"] = "planner"
    sha256: str
    cameras: list[str] = Field(description="camera order of the images")
    image_size: list[int] = Field(description="H, W the network sees (frames of any size are resized)")
    uses_ego_status: bool
    temporal: bool
    dual: bool = Field(description="whether mode=dual is available")
    inputs: list[dict]
    outputs: list[dict]
    evaluation: dict | None = None


class MLLMCard(Card):
    kind: Literal["planner", "mllm"] = "mllm"
    cameras: list[str] = Field(description="camera order of the images (the chat API's image_url order)")
    image_size: list[int]
    max_len: int = Field(description="positions the LM reads: scene, prompt and answer together")
    max_new_tokens: int = Field(description="the most tokens this server generates for one answer")
    endpoints: list[str]


class ModelList(BaseModel):
    object: Literal["list"] = "list"
    data: list[ModelCard | MLLMCard]
