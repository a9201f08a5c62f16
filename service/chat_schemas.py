"""OpenAI's chat-completions bodies, as much of them as the MLLM can honour (pydantic), so the
``openai`` client and the tools built on it work against /v1/chat/completions unchanged.

A question is one user message: its text parts are the question, its six ``image_url`` parts the
cameras as data URIs (``data:image/jpeg;base64,...``), in camera order (``GET /v1/models`` lists
it). Two fields beyond OpenAI's, sent with the client's ``extra_body``: ``frame_ref`` (ask about a
recent /plan frame instead of sending images) and ``command``; ``top_k`` as vLLM takes it.
Anything else unknown is refused (422), never silently ignored.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.ask_schemas import FinishReason, Usage, stop_list
from service.schemas import Command


class ImageURL(BaseModel):
    model_config = ConfigDict(extra="forbid")

    url: str = Field(description="a data URI: data:image/jpeg;base64,... (the server fetches nothing)")
    detail: Literal["auto", "low", "high"] | None = Field(None, description="accepted and ignored")


class TextPart(BaseModel):
    model_config = ConfigDict(extra="forbid")

    type: Literal["text"]
    text: str


class ImagePart(BaseModel):
    model_config = ConfigDict(extra="forbid")

    type: Literal["image_url"]
    image_url: ImageURL


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid")

    role: Literal["system", "user", "assistant"]
    content: str | list[Annotated[TextPart | ImagePart, Field(discriminator="type")]]
    name: str | None = None


class StreamOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    include_usage: bool = Field(False, description="a last chunk with the usage, before [DONE]")


class ChatRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    model: str = Field(description="the MLLM's id, as GET /v1/models lists it")
    messages: list[Message] = Field(min_length=1, description="the last one is the user's question")
    stream: bool = False
    stream_options: StreamOptions | None = None
    max_tokens: int | None = Field(None, ge=1, description="the most tokens to generate (server-bounded)")
    max_completion_tokens: int | None = Field(None, ge=1, description="max_tokens' newer name")
    temperature: float = Field(0.0, ge=0.0, le=2.0, description="0 (greedy) by default: the MLLM's own")
    top_p: float = Field(1.0, gt=0.0, le=1.0)
    top_k: int = Field(0, ge=0, le=1000, description="vLLM's extension (0: all tokens)")
    seed: int | None = Field(None, ge=0, le=2**63 - 1)
    stop: list[str] = Field([], description="up to 4 strings that end the answer")
    n: int = Field(1, ge=1, le=1, description="one answer per request")
    user: str | None = Field(None, max_length=256, description="accepted and ignored")
    frame_ref: str | None = Field(None, min_length=1, max_length=64, description="a /plan request_id")
    command: Command = "straight"

    @field_validator("stop", mode="before")
    @classmethod
    def _stop(cls, v):
        return stop_list(v)


class ChatMessage(BaseModel):
    role: Literal["assistant"] = "assistant"
    content: str


class Choice(BaseModel):
    index: int = 0
    message: ChatMessage
    finish_reason: FinishReason
    logprobs: None = None


class _Answer(BaseModel):
    """What a completion and each of its streamed chunks carry alike."""

    id: str
    created: int
    model: str
    system_fingerprint: str = Field(description="the MLLM graphs' version")


class ChatCompletion(_Answer):
    object: Literal["chat.completion"] = "chat.completion"
    choices: list[Choice]
    usage: Usage


class Delta(BaseModel):
    role: Literal["assistant"] | None = None
    content: str | None = None


class ChunkChoice(BaseModel):
    index: int = 0
    delta: Delta
    finish_reason: FinishReason | None = None
    logprobs: None = None


class ChatChunk(_Answer):
    object: Literal["chat.completion.chunk"] = "chat.completion.chunk"
    choices: list[ChunkChoice]
    usage: Usage | None = None
