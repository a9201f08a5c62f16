"""POST /v1/chat/completions: the MLLM in OpenAI's form (``service.chat_schemas`` says what it
takes). Streamed answers are ``chat.completion.chunk`` events, then ``[DONE]``. Errors come back
in OpenAI's shape (``{"error": {"message", "type", "code"}}``, ``service.app.error_response``)."""

from __future__ import annotations

import base64
import binascii
import json
import re
import time

from fastapi import APIRouter, Request
from sse_starlette import EventSourceResponse

from model.mllm.sampling import Sampling
from model.world.camera import CAMERAS
from service.answering import Question, answer, check, engine, pieces, prepare, request_id
from service.ask_schemas import Usage
from service.chat_schemas import (
    ChatChunk,
    ChatCompletion,
    ChatMessage,
    ChatRequest,
    Choice,
    ChunkChoice,
    Delta,
    ImagePart,
    TextPart,
)
from service.deps import AuthDep, ReadyDep
from service.mllm.generation import Answer
from service.openapi import errors
from service.routers.ask import DEFAULT_TOKENS, STREAMED
from service.routers.forms import read_json
from service.state import ApiError

router = APIRouter(tags=["ask"], dependencies=[AuthDep])
DATA_URI = re.compile(r"data:image/(jpeg|jpg|png);base64,(.*)", re.DOTALL)


def _image(part: ImagePart, i: int) -> bytes:
    m = DATA_URI.fullmatch(part.image_url.url)
    if m is None:
        raise ApiError(422, "bad_image", f"image {i}: send a data:image/jpeg;base64,... or data:image/png "
                       "URI (this server fetches no URL)")  # fmt: skip
    try:
        return base64.b64decode(m.group(2), validate=True)
    except (binascii.Error, ValueError):
        raise ApiError(422, "bad_image", f"image {i}: not valid base64") from None


def question_of(body: ChatRequest, default_tokens: int) -> Question:
    """The last message is the user's question: its text parts joined, its images the cameras."""
    last = body.messages[-1]
    if last.role != "user":
        raise ApiError(422, "bad_messages", "the last message must be the user's question")
    parts = [TextPart(type="text", text=last.content)] if isinstance(last.content, str) else last.content
    text = "\n".join(p.text for p in parts if isinstance(p, TextPart)).strip()
    images = [p for p in parts if isinstance(p, ImagePart)]
    frames = None
    if images:
        if len(images) != len(CAMERAS):
            raise ApiError(422, "missing_camera", f"send {len(CAMERAS)} image_url parts, in camera order "
                           f"({', '.join(CAMERAS)}); got {len(images)}")  # fmt: skip
        frames = {cam: _image(p, i) for i, (cam, p) in enumerate(zip(CAMERAS, images, strict=True))}
    tokens = body.max_completion_tokens or body.max_tokens or default_tokens
    s = Sampling(tokens, body.temperature, body.top_p, body.top_k, body.seed, tuple(body.stop))
    return Question(text, s, body.command, frames, body.frame_ref)


@router.post("/v1/chat/completions", summary="the MLLM in OpenAI's chat-completions form",
             response_model=ChatCompletion,
             responses=STREAMED | errors(401, 404, 413, 415, 422, 503, 504))  # fmt: skip
async def chat_completions(request: Request, state: ReadyDep):
    t0 = getattr(request.state, "t0", None) or time.perf_counter()  # arrival, set at the door
    rt = engine(state).runtime
    request.state.model = rt.name
    body = await read_json(request, ChatRequest)
    if body.model != rt.name:
        raise ApiError(404, "model_not_found", f"model {body.model!r} is not served here; ask {rt.name!r}")
    q = question_of(body, min(DEFAULT_TOKENS, state.settings.ask_max_new_tokens))
    check(state, q)
    job = await prepare(state, q, t0)  # admitted at the door (``service.gate``)
    rid, created = f"chatcmpl-{request_id()}", int(time.time())
    usage = lambda a: Usage(prompt_tokens=a.prompt_tokens, completion_tokens=a.completion_tokens,  # noqa: E731
                            total_tokens=a.prompt_tokens + a.completion_tokens)  # fmt: skip
    if not body.stream:
        a, _ = await answer(state, job, request.receive, t0)
        choice = Choice(message=ChatMessage(content=a.text), finish_reason=a.finish_reason)
        return ChatCompletion(id=rid, created=created, model=rt.name, system_fingerprint=rt.version,
                              choices=[choice], usage=usage(a))  # fmt: skip

    def chunk(delta: Delta, finish=None, use: Usage | None = None, choices: bool = True) -> dict:
        listed = [ChunkChoice(delta=delta, finish_reason=finish)] if choices else []
        c = ChatChunk(id=rid, created=created, model=rt.name, system_fingerprint=rt.version, usage=use,
                      choices=listed)  # fmt: skip
        d = c.model_dump(exclude_none=True)
        for choice in d["choices"]:  # OpenAI's chunks say null until the last
            choice.setdefault("finish_reason", None)
        return {"data": json.dumps(d)}

    include_usage = body.stream_options is not None and body.stream_options.include_usage

    async def events():
        yield chunk(Delta(role="assistant", content=""))
        async for item in pieces(state, job, t0):
            if isinstance(item, str):
                yield chunk(Delta(content=item))
                continue
            a: Answer = item[0]
            yield chunk(Delta(), finish=a.finish_reason)
            if include_usage:
                yield chunk(Delta(), use=usage(a), choices=False)
        yield {"data": "[DONE]"}

    return EventSourceResponse(events(), ping=15)
