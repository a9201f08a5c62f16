"""Dependencies of the routers, as ``Annotated`` aliases. All async: FastAPI runs a sync one in a
worker thread, a hop each request would pay under load."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request

from service.state import ApiError, AppState


async def get_state(request: Request) -> AppState:
    return request.app.state.dima


def check_ready(state: AppState, admitted: bool) -> None:
    """Ready, and not draining: except for work the intake let in (``admitted``), ready, before the
    drain began (its body may arrive after the signal), which the drain waits for and answers."""
    if state.draining:
        if not admitted:
            raise ApiError(503, "draining", "the service is shutting down", headers={"Retry-After": "1"})
        return  # the drain cleared ``ready``, not the models: this one is answered
    if not state.ready:
        raise ApiError(503, "not_ready", "models are still loading", headers={"Retry-After": "2"})


async def require_ready(request: Request, state: Annotated[AppState, Depends(get_state)]) -> AppState:
    check_ready(state, getattr(request.state, "admitted", False))
    return state


def key_error(authorization: str, key: str) -> ApiError | None:
    """Why a bearer ``Authorization`` header does not carry ``key`` (constant-time), or None."""
    scheme, _, token = authorization.partition(" ")
    challenge = {"WWW-Authenticate": "Bearer"}
    if scheme.lower() != "bearer" or not token:
        return ApiError(401, "missing_api_key", "this service needs 'Authorization: Bearer <key>'", challenge)
    if not hmac.compare_digest(token.encode(), key.encode()):
        return ApiError(401, "wrong_api_key", "the API key is wrong", challenge)
    return None


async def require_key(request: Request, state: Annotated[AppState, Depends(get_state)]) -> None:
    """Bearer API key, when the settings set one."""
    key = state.settings.api_key
    if key is not None and (
        err := key_error(request.headers.get("authorization", ""), key.get_secret_value())
    ):
        raise err


StateDep = Annotated[AppState, Depends(get_state)]
ReadyDep = Annotated[AppState, Depends(require_ready)]
AuthDep = Depends(require_key)
