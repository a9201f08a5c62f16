"""POST /plan: six camera frames in (multipart or JSON), a trajectory out. Thin: parsing here,
the work in ``service.planning``."""

from __future__ import annotations

import base64
import binascii
import json
import time
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from service.deps import AuthDep, ReadyDep
from service.openapi import PLAN_BODY, errors
from service.planning import INCLUDES, check_cameras, plan
from service.schemas import PlanJSON, PlanMeta, PlanResponse
from service.state import ApiError

router = APIRouter(tags=["plan"], dependencies=[AuthDep])


def _validation_message(err: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc'])) or 'body'}: {e['msg']}" for e in err.errors())


async def _read_multipart(request: Request) -> tuple[PlanMeta, dict[str, bytes]]:
    form = await request.form(max_files=16, max_fields=16, max_part_size=16 * 1024 * 1024)
    if "meta" not in form:
        raise ApiError(422, "missing_meta", "multipart body needs a 'meta' part (JSON: command, ...)")
    raw_meta = form.getlist("meta")
    if len(raw_meta) != 1:
        raise ApiError(422, "bad_meta", "send exactly one 'meta' part")
    meta_value = raw_meta[0]
    if isinstance(meta_value, UploadFile):
        meta_value = (await meta_value.read()).decode("utf-8", "replace")
    try:
        meta = PlanMeta.model_validate(json.loads(meta_value))
    except json.JSONDecodeError as err:
        raise ApiError(422, "bad_meta", f"meta is not JSON: {err}") from None
    except ValidationError as err:
        raise ApiError(422, "bad_meta", _validation_message(err)) from None
    check_cameras([k for k, _ in form.multi_items() if k != "meta"])  # multi_items: duplicates show
    frames = {}
    for name in (k for k in form if k != "meta"):
        part = form[name]
        if not isinstance(part, UploadFile):
            raise ApiError(422, "bad_image", f"{name} must be a file part (JPEG or PNG)")
        frames[name] = await part.read()
    return meta, frames


async def _read_json(request: Request) -> tuple[PlanMeta, dict[str, bytes]]:
    try:
        body = PlanJSON.model_validate_json(await request.body())
    except ValidationError as err:
        raise ApiError(422, "bad_body", _validation_message(err)) from None
    check_cameras(list(body.images))
    frames = {}
    for cam, text in body.images.items():
        try:
            frames[cam] = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError):
            raise ApiError(422, "bad_image", f"{cam}: not valid base64") from None
    return PlanMeta(**body.model_dump(exclude={"images"})), frames


@router.post("/plan", summary="plan a trajectory from six camera frames", response_model=PlanResponse,
             response_model_exclude_none=True, openapi_extra=PLAN_BODY,
             responses=errors(401, 404, 409, 413, 415, 422, 503, 504))  # fmt: skip
async def post_plan(
    request: Request,
    state: ReadyDep,
    model: Annotated[str | None, Query(description="tiny or base (default: the service's default)")] = None,
    mode: Annotated[Literal["vision", "dual"], Query(description="vision: the planner alone")] = "vision",
    include: Annotated[str, Query(description="comma-separated extras: agents, map")] = "",
) -> PlanResponse:
    t0 = getattr(request.state, "t0", None) or time.perf_counter()  # arrival, set at the door
    name = model or state.settings.default_model
    request.state.model, request.state.mode = name, mode
    if name not in state.models:
        loaded = ", ".join(sorted(state.models))
        raise ApiError(404, "unknown_model", f"unknown model {name!r}; loaded: {loaded}")
    if mode == "dual":
        raise ApiError(409, "dual_unavailable", f"model {name} has no dual.onnx: mode=dual needs the MLLM")
    extras = {x for x in include.split(",") if x}
    if not extras <= set(INCLUDES):
        raise ApiError(422, "bad_include", f"include takes {', '.join(INCLUDES)}; got {include!r}")
    ctype = request.headers.get("content-type", "")
    if ctype.startswith("multipart/form-data"):
        read = _read_multipart
    elif ctype.startswith("application/json"):
        read = _read_json
    else:
        raise ApiError(415, "content_type", "send multipart/form-data (a part per camera + meta) or JSON")
    # admitted at the door (``service.gate``), before the body arrived
    meta, frames = await read(request)
    return await plan(state, name, meta, frames, extras, t0)
