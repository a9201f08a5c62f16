"""Bodies of POST /ask (pydantic), with the descriptions /docs shows. The sampling fields and
their bounds are shared with /v1/chat/completions (``service.chat_schemas``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.schemas import Command, RigMeta

FinishReason = Literal["stop", "length"]


def stop_list(v: str | list[str] | None) -> list[str]:
    """``stop`` as a client may send it (one string, a list, or nothing) -> a list of at most 4
    non-empty strings, as OpenAI's API takes."""
    stops = [] if v is None else [v] if isinstance(v, str) else v
    if not isinstance(stops, list) or not all(isinstance(s, str) for s in stops):
        raise ValueError("stop takes a string or a list of strings")  # a ValueError is a 422, not a 500
    if len(stops) > 4 or any(not s or len(s) > 64 for s in stops):
        raise ValueError("stop takes at most 4 strings of 1 to 64 characters")
    return stops


class AskMeta(RigMeta):
    """What accompanies the question (the ``meta`` part of a multipart request)."""

    model_config = ConfigDict(extra="forbid")

    question: str = Field(min_length=1, description="the question; DriveLM tags <cK,CAM,u,v> name objects")
    frame_ref: str | None = Field(
        None, min_length=1, max_length=64,
        description="the request_id of a recent /plan call: ask about its frames instead of sending them",
    )  # fmt: skip
    command: Command = Field("straight", description="the route's command, as /plan takes it")
    max_new_tokens: int | None = Field(
        None, ge=1, description="the most tokens to generate (default 64, or the server's bound if lower)"
    )
    temperature: float = Field(0.0, ge=0.0, le=2.0, description="0: greedy")
    top_p: float = Field(1.0, gt=0.0, le=1.0, description="nucleus sampling: the smallest head of this mass")
    top_k: int = Field(0, ge=0, le=1000, description="sample among the k likeliest tokens (0: all)")
    seed: int | None = Field(None, ge=0, le=2**63 - 1, description="makes sampling repeatable")
    stop: list[str] = Field([], description="up to 4 strings that end the answer (not part of it)")
    stream: bool = Field(False, description="stream tokens as server-sent events")

    @field_validator("stop", mode="before")
    @classmethod
    def _stop(cls, v):
        return stop_list(v)


class AskJSON(AskMeta):
    """``application/json`` form of an /ask request: the frames base64-encoded, or a ``frame_ref``."""

    images: dict[str, str] | None = Field(None, description="camera name -> base64 JPEG or PNG, all six")


class Usage(BaseModel):
    prompt_tokens: int = Field(description="scene positions and the prompt's tokens")
    completion_tokens: int
    total_tokens: int


class AskTiming(BaseModel):
    decode_ms: float = Field(description="decoding the frames (0 with frame_ref)")
    queue_ms: float = Field(description="waiting for the MLLM")
    scene_ms: float = Field(description="the scene encoder and Q-formers")
    ttft_ms: float = Field(description="time to first token, from arrival")
    total_ms: float
    tokens_per_s: float = Field(description="generated tokens per second after the first")


class AskResponse(BaseModel):
    request_id: str
    model: str
    version: str = Field(description="the MLLM graphs' version")
    text: str = Field(description="the answer")
    finish_reason: FinishReason = Field(description="stop: the model ended it or a stop string; length")
    frame_ref: str | None = Field(None, description="the /plan request whose frames were asked about")
    usage: Usage
    timing: AskTiming


class AskToken(BaseModel):
    """One ``token`` event of a streamed answer."""

    text: str = Field(description="the next piece of the answer")
