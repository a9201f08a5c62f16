"""The app factory: ``create_app(Settings())`` builds a FastAPI app; nothing happens at import.

Models load in the lifespan and are warmed before /readyz turns true. Every failure a client
can cause comes back as JSON ``{"detail": ..., "reason": ...}`` with a 4xx status, counted in
``dima_request_failures_total``; the service keeps serving.
"""

from __future__ import annotations

import re
import time
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

from service import v2_infer
from service.deps import check_ready, key_error
from service.discard import LARGE, Discard
from service.gate import V2_INFER, at_the_door, v2_model
from service.openapi import name_models
from service.routers import ask, chat, health, models, plan, v2
from service.settings import Settings
from service.state import ApiError, AppState
from service.tensors import HEADER

_UNTIMED = {"/metrics", "/healthz", "/readyz", "/v2/health/live", "/v2/health/ready"}
_OPEN = _UNTIMED | {"/openapi.json", "/v2"}  # no API key needed: probes, the scrape, the schema
_OPEN_PREFIXES = ("/docs", "/redoc")


HTTP_REASONS = {400: "bad_request", 404: "not_found", 405: "method_not_allowed", 413: "too_large"}
OTHER = "other"  # the one label value for whatever is not in a closed set
MODES = ("", "vision", "dual")
CHAT = "/v1/chat/completions"


class Endpoints:
    """The service's route templates (``/v2/models/{name}/infer``), read from its own OpenAPI
    paths, and which one a request path matches, else ``other``: a metric label from a closed
    set, whatever path a client makes up."""

    def __init__(self, app: FastAPI):
        self.app = app
        self._patterns: list[tuple[str, re.Pattern]] | None = None

    def __call__(self, path: str) -> str:
        if self._patterns is None:  # after every router is included
            self._patterns = [(t, compile_path(t)[0]) for t in self.app.openapi()["paths"]]
        for template, pattern in self._patterns:
            if pattern.match(path):
                return template
        return OTHER

    def of(self, scope: dict) -> str:
        """The request's template, matched once and kept in its scope for the layers after."""
        named = scope.setdefault("state", {})
        if "endpoint" not in named:
            named["endpoint"] = self(scope["path"])
        return named["endpoint"]


def error_response(state: AppState, scope: dict, endpoints: Endpoints, err: ApiError) -> JSONResponse:
    """A client-facing failure, counted by endpoint and reason. The KServe V2 / Open Inference
    Protocol answers errors as ``{"error": ...}`` and OpenAI's chat API as ``{"error": {"message",
    ...}}`` (their clients read those), the rest ``{"detail": ...}``."""
    if state.metrics is not None:
        state.metrics.failures.labels(endpoints.of(scope), err.reason).inc()
    if scope["path"] == CHAT:  # OpenAI's shape: its client reads error.message
        kind = "invalid_request_error" if err.status < 500 else "server_error"
        body = {"error": {"message": err.message, "type": kind, "param": None, "code": err.reason}}
        return JSONResponse(body, status_code=err.status, headers=err.headers)
    key = "error" if scope["path"].startswith("/v2/") else "detail"
    return JSONResponse({key: err.message, "reason": err.reason}, status_code=err.status, headers=err.headers)


def closed(value: str, allowed) -> str:
    return value if value in allowed else OTHER


class RequestMetrics:
    """Pure ASGI middleware (cheaper than an ``@app.middleware`` one): times every request but
    the probes and scrapes, by endpoint, model, mode and status code, and counts those in flight.
    The routers name the model and mode in ``request.state`` (the scope's "state" dict). Every
    label comes from a closed set (route templates, loaded models, modes, ``other``), so no
    request can grow the scrape."""

    def __init__(self, app, state: AppState, endpoints: Endpoints):
        self.app, self.state, self.endpoints = app, state, endpoints

    def _mllm(self) -> str | None:
        return None if self.state.ask is None else self.state.ask.runtime.name

    async def __call__(self, scope, receive, send):
        metrics = self.state.metrics
        if scope["type"] != "http" or scope["path"] in _UNTIMED or metrics is None:
            return await self.app(scope, receive, send)
        path, code, t0 = self.endpoints.of(scope), 500, time.perf_counter()

        async def send_and_note(message):
            nonlocal code
            if message["type"] == "http.response.start":
                code = message["status"]
            await send(message)

        metrics.in_flight.labels(path).inc()
        try:
            await self.app(scope, receive, send_and_note)
        finally:
            metrics.in_flight.labels(path).dec()
            named = scope.get("state", {})
            model = named.get("model", "")
            model = model if model == "" or model in self.state.models or model == self._mllm() else OTHER
            labels = (path, model, closed(named.get("mode", ""), MODES), str(code))
            # a refusal whose body is then drained slowly was answered when its bytes went out
            metrics.request.labels(*labels).observe(named.get("answered_at", time.perf_counter()) - t0)


class ServedBy:
    """Pure ASGI middleware: every response names the replica that answered (``X-Served-By``),
    so a client behind a balancer sees where its stream's state lives."""

    def __init__(self, app, replica: str):
        self.app, self.header = app, (b"x-served-by", replica.encode("latin-1", "replace"))

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_named(message):
            if message["type"] == "http.response.start":
                message = message | {"headers": [*message.get("headers", []), self.header]}
            await send(message)

        await self.app(scope, receive, send_named)


class Intake:
    """Pure ASGI middleware, before any body is read: a request without the API key (where one
    is set) gets 401; while draining (SIGTERM, ``service.server``) new work gets 503; one beyond
    ``max_uploads`` bodies being received at once, or past ``max_held_mb`` of one endpoint's
    bodies held by the requests in flight (by their declared length), gets 503 with Retry-After,
    so neither an unauthenticated nor a flood of uploads holds memory; and admission is decided
    at the door where the path says enough (``service.gate``). Then a body over ``limit`` bytes gets
    413, whether or not the client declared its length. The body is read up front (at most
    ``limit`` bytes held) and replayed to the app, so nothing downstream handles an oversized
    stream. Work requests are counted (``state.active``) until answered, for the drain."""

    def __init__(self, app, limit: int, state: AppState, endpoints: Endpoints):
        self.app, self.limit, self.state, self.endpoints = app, limit, state, endpoints
        self.uploading = 0  # bodies being received now (the event loop's own counters: no lock)
        self.held: dict[str, int] = {}  # bytes of bodies in flight, by endpoint (declared lengths)
        self.max_held = int(state.settings.max_held_mb * 2**20)
        self.discard = Discard(state.settings.discard_mb_s)  # refused large bodies, taken at this rate

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        key = self.state.settings.api_key
        if key is not None and scope["path"] not in _OPEN and not scope["path"].startswith(_OPEN_PREFIXES):
            err = key_error(headers.get(b"authorization", b"").decode("latin-1"), key.get_secret_value())
            if err is not None:
                return await self._answer(scope, send, err, receive)
        if scope["method"] not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        if self.state.draining:
            draining = ApiError(503, "draining", "the service is shutting down", {"Retry-After": "1"})
            return await self._answer(scope, send, draining, receive)
        template = self.endpoints.of(scope)
        declared = headers.get(b"content-length", b"")
        size = min(int(declared) if declared.isdigit() and len(declared) < 16 else self.limit, self.limit)
        held = self.held.get(template, 0)  # per endpoint: a flood of V2 bodies leaves /plan its share
        if held + size > self.max_held:
            busy = ApiError(503, "busy", f"{held / 2**20:.0f} MiB of {template} bodies held; retry shortly",
                            {"Retry-After": "1"})  # fmt: skip
            return await self._answer(scope, send, busy, receive)
        refusal, release = at_the_door(self.state, template, scope, headers)
        if refusal is not None:
            return await self._answer(scope, send, refusal, receive)
        self.state.active += 1
        self.held[template] = held + size
        # in, ready, before any drain: answered even if one starts while its body arrives
        scope["state"]["admitted"] = self.state.ready
        try:  # counted until answered: the drain waits for it, and its body is held till then
            await self._take(scope, receive, send, headers)
        finally:
            self.state.active -= 1
            self.held[template] -= size
            release()

    async def _take(self, scope, receive, send, headers: dict) -> None:
        if self.uploading >= self.state.settings.max_uploads:
            busy = ApiError(
                503, "busy", f"{self.uploading} uploads in progress; retry shortly", {"Retry-After": "1"}
            )
            return await self._answer(scope, send, busy, receive)
        self.uploading += 1
        try:  # counted while the body arrives, not while it is planned
            body = await self._read(scope, receive, send, headers)
        finally:
            self.uploading -= 1
        if body is None:  # refused, or the client went away
            return
        if scope["method"] == "POST" and self.endpoints.of(scope) == V2_INFER:
            return await self._infer(scope, send, body, headers)
        replayed = False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # after the body: wait for a disconnect, as the server would

        await self.app(scope, replay, send)

    async def _infer(self, scope, send, body: bytes, headers: dict) -> None:
        """A V2 infer, answered here without FastAPI's routing (``service.v2_infer``: why)."""
        named, length = scope["state"], headers.get(HEADER.encode())
        length = None if length is None else length.decode("latin-1")
        try:
            check_ready(self.state, named.get("admitted", False))
            content, extra = await v2_infer.infer(self.state, v2_model(scope["path"]), body, length, named)
        except ApiError as err:
            return await self._answer(scope, send, err)
        await Response(content, headers=extra)(scope, None, send)

    async def _answer(self, scope, send, err: ApiError, unread=None) -> None:
        """Answer ``err``; with ``unread`` (the request's receive, its body not yet taken) and a
        large body, the answer goes out whole at once and the body is then taken at the discard
        budget's rate (``service.discard``) before the response is closed."""
        response = error_response(self.state, scope, self.endpoints, err)
        declared = dict(scope.get("headers") or []).get(b"content-length", b"")
        if unread is None or not (declared.isdigit() and len(declared) < 16 and int(declared) > LARGE):
            return await response(scope, None, send)

        async def send_held(message):  # the bytes go out now; the response ends after the drain
            if message["type"] == "http.response.body" and not message.get("more_body", False):
                message = message | {"more_body": True}
            await send(message)

        await response(scope, None, send_held)
        scope.setdefault("state", {})["answered_at"] = time.perf_counter()  # what its clients waited
        await self.discard.drain(unread)
        await send({"type": "http.response.body", "body": b"", "more_body": False})

    async def _read(self, scope, receive, send, headers: dict) -> bytes | None:
        declared = headers.get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            return await self._refuse(scope, send, receive)
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return None
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            more = message.get("more_body", False)
            if size > self.limit:
                return await self._refuse(scope, send, receive)
        return b"".join(chunks)

    async def _refuse(self, scope, send, unread) -> None:
        mb = self.limit / 2**20
        await self._answer(scope, send, ApiError(413, "too_large", f"body over {mb:.3g} MiB"), unread)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    state = AppState(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await state.start()
        yield
        await state.stop()

    app = FastAPI(title="DiMA-serve", version="0.1.0", lifespan=lifespan,
                  description="Plans a trajectory from six camera frames.")  # fmt: skip
    app.state.dima = state
    endpoints = Endpoints(app)

    def fail(request: Request, status: int, reason: str, message: str, headers=None) -> JSONResponse:
        return error_response(state, request.scope, endpoints, ApiError(status, reason, message, headers))

    @app.exception_handler(ApiError)
    async def api_error(request: Request, err: ApiError):
        return fail(request, err.status, err.reason, err.message, err.headers)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, err: StarletteHTTPException):
        # the framework's own 4xx (unknown route, wrong method, unreadable multipart): a reason, counted
        reason = HTTP_REASONS.get(err.status_code, f"http_{err.status_code}")
        return fail(request, err.status_code, reason, str(err.detail), getattr(err, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, err: RequestValidationError):
        msg = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())
        return fail(request, 422, "bad_request", msg)

    for router in (health.router, models.router, plan.router, ask.router, chat.router, v2.router):
        app.include_router(router)
    app.openapi_schema = None
    build_schema = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            app.openapi_schema = name_models(build_schema(), settings.models)
        return app.openapi_schema

    app.openapi = openapi
    app.add_middleware(Intake, limit=int(settings.max_body_mb * 2**20), state=state, endpoints=endpoints)
    app.add_middleware(RequestMetrics, state=state, endpoints=endpoints)
    app.add_middleware(ServedBy, replica=settings.replica)  # outermost: refusals are named too
    return app
