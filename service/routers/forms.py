"""Reading the two request forms /plan and /ask share: ``multipart/form-data`` (a part per
camera, named by camera, plus a ``meta`` JSON part) and ``application/json`` (the frames
base64-encoded under ``images``). Every way a body can be wrong is a 4xx with a reason."""

from __future__ import annotations

import base64
import binascii
import json
from typing import TypeVar

from fastapi import Request
from pydantic import BaseModel, ValidationError

from service import multipart
from service.planning import check_cameras
from service.state import ApiError

Meta = TypeVar("Meta", bound=BaseModel)


def validation_message(err: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc'])) or 'body'}: {e['msg']}" for e in err.errors())


async def read_multipart(request: Request, meta_cls: type[Meta], frames_optional: bool = False
                         ) -> tuple[Meta, dict[str, memoryview] | None]:  # fmt: skip
    """(the ``meta`` part as ``meta_cls``, camera -> its bytes, a view of the body); with
    ``frames_optional`` a body with no camera part gives None (an /ask about a ``frame_ref``)."""
    try:
        parts = multipart.parse(await request.body(), request.headers.get("content-type", ""))
    except multipart.MultipartError as err:
        raise ApiError(400, "bad_multipart", str(err)) from None
    metas = [p for p in parts if p.name == "meta"]
    if not metas:
        raise ApiError(422, "missing_meta", "multipart body needs a 'meta' part (JSON)")
    if len(metas) != 1:
        raise ApiError(422, "bad_meta", "send exactly one 'meta' part")
    try:
        meta = meta_cls.model_validate(json.loads(bytes(metas[0].data).decode("utf-8", "replace")))
    except json.JSONDecodeError as err:
        raise ApiError(422, "bad_meta", f"meta is not JSON: {err}") from None
    except ValidationError as err:
        raise ApiError(422, "bad_meta", validation_message(err)) from None
    cameras = [p for p in parts if p.name != "meta"]
    if frames_optional and not cameras:
        return meta, None
    check_cameras([p.name for p in cameras])
    for part in cameras:
        if part.filename is None:
            raise ApiError(422, "bad_image", f"{part.name} must be a file part (JPEG or PNG)")
    return meta, {p.name: p.data for p in cameras}


def b64_frames(images: dict[str, str]) -> dict[str, bytes]:
    check_cameras(list(images))
    frames = {}
    for cam, text in images.items():
        try:
            frames[cam] = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError):
            raise ApiError(422, "bad_image", f"{cam}: not valid base64") from None
    return frames


async def read_json(request: Request, body_cls: type[Meta]) -> Meta:
    try:
        return body_cls.model_validate_json(await request.body())
    except ValidationError as err:
        raise ApiError(422, "bad_body", validation_message(err)) from None


def content_form(request: Request) -> str:
    """``multipart`` or ``json``, else 415."""
    ctype = request.headers.get("content-type", "")
    if ctype.startswith("multipart/form-data"):
        return "multipart"
    if ctype.startswith("application/json"):
        return "json"
    raise ApiError(415, "content_type", "send multipart/form-data (a part per camera + meta) or JSON")
