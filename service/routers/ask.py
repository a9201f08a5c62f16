"""POST /ask: a question about six camera frames (multipart or JSON, as /plan takes them) or
about a recent /plan frame (``frame_ref``), answered by the MLLM whole or, with ``stream``, as
server-sent events: ``token`` events ``{"text": ...}``, then one ``done`` event holding the whole
response (text, finish_reason, usage, timing). Thin: the work is in ``service.answering``."""

from __future__ import annotations

import json
import time

from fastapi import APIRouter, Request
from sse_starlette import EventSourceResponse

from model.mllm.sampling import Sampling
from service.answering import Question, answer, check, engine, pieces, prepare, request_id
from service.ask_schemas import AskJSON, AskMeta, AskResponse, Usage
from service.deps import AuthDep, ReadyDep
from service.mllm.generation import Answer
from service.openapi import ASK_BODY, errors
from service.routers.forms import b64_frames, content_form, read_json, read_multipart

router = APIRouter(tags=["ask"], dependencies=[AuthDep])
STREAMED = {
    200: {
        "content": {"text/event-stream": {"schema": {"type": "string"}}},
        "description": "the answer; with stream=true server-sent events: token events, then done",
    }
}
DEFAULT_TOKENS = 64  # an answer's length when the request names none (and the server allows it)


async def _question(request: Request) -> tuple[AskMeta, Question]:
    if content_form(request) == "multipart":
        meta, frames = await read_multipart(request, AskMeta, frames_optional=True)
    else:
        body = await read_json(request, AskJSON)
        meta = AskMeta(**body.model_dump(exclude={"images"}))
        frames = None if body.images is None else b64_frames(body.images)
    tokens = meta.max_new_tokens or min(DEFAULT_TOKENS, request.app.state.dima.settings.ask_max_new_tokens)
    s = Sampling(tokens, meta.temperature, meta.top_p, meta.top_k, meta.seed, tuple(meta.stop))
    return meta, Question(meta.question, s, meta.command, frames, meta.frame_ref, meta)


def _response(state, rid: str, meta: AskMeta, a: Answer, timing: dict) -> AskResponse:
    rt = state.ask.runtime
    usage = Usage(prompt_tokens=a.prompt_tokens, completion_tokens=a.completion_tokens,
                  total_tokens=a.prompt_tokens + a.completion_tokens)  # fmt: skip
    return AskResponse(request_id=rid, model=rt.name, version=rt.version, text=a.text, usage=usage,
                       finish_reason=a.finish_reason, frame_ref=meta.frame_ref, timing=timing)  # fmt: skip


@router.post("/ask", summary="ask the MLLM about six camera frames (VQA)", response_model=AskResponse,
             response_model_exclude_none=True, openapi_extra=ASK_BODY,
             responses=STREAMED | errors(401, 404, 413, 415, 422, 503, 504))  # fmt: skip
async def post_ask(request: Request, state: ReadyDep):
    t0 = getattr(request.state, "t0", None) or time.perf_counter()  # arrival, set at the door
    request.state.model = engine(state).runtime.name  # 404 here when no MLLM is served
    meta, q = await _question(request)
    check(state, q)
    job = await prepare(state, q, t0)  # admitted at the door (``service.gate``)
    rid = request_id()
    if not meta.stream:
        a, timing = await answer(state, job, request.receive, t0)
        return _response(state, rid, meta, a, timing)

    async def events():
        async for item in pieces(state, job, t0):
            if isinstance(item, str):
                yield {"event": "token", "data": json.dumps({"text": item})}
            else:
                body = _response(state, rid, meta, *item)
                yield {"event": "done", "data": body.model_dump_json(exclude_none=True)}

    return EventSourceResponse(events(), headers={"X-Request-Id": rid}, ping=15)
