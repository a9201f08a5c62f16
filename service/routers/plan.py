"""POST /plan: six camera frames in (multipart or JSON), a trajectory out. Thin: parsing here,
the work in ``service.planning``."""

from __future__ import annotations

import time
from typing import Annotated, Literal

from fastapi import APIRouter, Header, Query, Request

from service.deps import AuthDep, ReadyDep
from service.openapi import PLAN_BODY, errors
from service.planning import INCLUDES, plan
from service.routers.forms import b64_frames, content_form, read_json, read_multipart
from service.schemas import PlanJSON, PlanMeta, PlanResponse
from service.state import ApiError

router = APIRouter(tags=["plan"], dependencies=[AuthDep])


@router.post("/plan", summary="plan a trajectory from six camera frames", response_model=PlanResponse,
             response_model_exclude_none=True, openapi_extra=PLAN_BODY,
             responses=errors(401, 404, 409, 413, 415, 422, 503, 504))  # fmt: skip
async def post_plan(
    request: Request,
    state: ReadyDep,
    model: Annotated[str | None, Query(description="tiny or base (default: the service's default)")] = None,
    mode: Annotated[
        Literal["vision", "dual"],
        Query(description="vision: the planner alone; dual: both branches (models with dual.onnx)"),
    ] = "vision",
    include: Annotated[str, Query(description="comma-separated extras: agents, map")] = "",
    x_stream_id: Annotated[
        str | None,
        Header(
            min_length=1,
            max_length=128,
            description="the stream id, for balancers that hash on a header "
            "(the body need not be parsed to route a vehicle to the replica holding its state)",
        ),
    ] = None,  # fmt: skip
) -> PlanResponse:
    t0 = getattr(request.state, "t0", None) or time.perf_counter()  # arrival, set at the door
    name = model or state.settings.default_model
    request.state.model, request.state.mode = name, mode
    if name not in state.models:
        loaded = ", ".join(sorted(state.models))
        raise ApiError(404, "unknown_model", f"unknown model {name!r}; loaded: {loaded}")
    if mode == "dual" and name not in state.dual_batchers:
        raise ApiError(409, "dual_unavailable", f"model {name} has no dual.onnx: mode=dual needs a "
                       "stage-2 (DiMA) model")  # fmt: skip
    extras = {x for x in include.split(",") if x}
    if not extras <= set(INCLUDES):
        raise ApiError(422, "bad_include", f"include takes {', '.join(INCLUDES)}; got {include!r}")
    if content_form(request) == "multipart":
        meta, frames = await read_multipart(request, PlanMeta)
    else:
        body = await read_json(request, PlanJSON)
        meta, frames = PlanMeta(**body.model_dump(exclude={"images"})), b64_frames(body.images)
    meta = with_stream_header(meta, x_stream_id)
    # admitted at the door (``service.gate``), before the body arrived
    return await plan(state, name, meta, frames, extras, t0, mode)


def with_stream_header(meta: PlanMeta, header: str | None) -> PlanMeta:
    """The stream id from ``X-Stream-Id`` where the body names none; both must agree when both name one."""
    if header is None or header == meta.stream_id:
        return meta
    if meta.stream_id is not None:
        raise ApiError(422, "stream_id_conflict", f"X-Stream-Id {header!r} and meta's stream_id "
                       f"{meta.stream_id!r} differ: send one, or the same in both")  # fmt: skip
    return meta.model_copy(update={"stream_id": header})
