"""Admission at the door: what the intake middleware (``service.app.Intake``) decides from a
request's path and query alone, before its body is received.

A /plan request is one frame of a known model: it is admitted here (``service.admission``) and
holds its frame until answered, so a refusal costs neither the upload nor a parse. A binary V2
infer request's batch follows from its lengths (body less JSON header, over the bytes of one
frame's inputs): it is admitted here for that many rows of the bulk lane. A JSON one's batch is
known only from its body: it is refused here if the bulk lane has no room for even one row, and
admitted for its batch after parsing. A question (/ask, /v1/chat/completions) takes one of the
MLLM's own slots, apart from every planner's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from urllib.parse import parse_qs

from service.admission import Overloaded
from service.state import ApiError, AppState

PLAN, V2_INFER = "/plan", "/v2/models/{name}/infer"
ASK = ("/ask", "/v1/chat/completions")  # the MLLM's own admission (``service.asking.AskSlots``)


def refused(model_name: str, err: Overloaded) -> ApiError:
    return ApiError(503, err.reason, f"model {model_name}: {err.message}",
                    headers={"Retry-After": str(err.retry_after_s)})  # fmt: skip


def at_the_door(state: AppState, template: str, scope: dict, headers: dict[bytes, bytes]
                ) -> tuple[ApiError | None, Callable[[], None]]:  # fmt: skip
    """(a refusal, or None; what to call when the request is answered). Records the arrival time
    in ``scope["state"]["t0"]`` (the deadline counts from there) and the V2 rows admitted here."""
    named = scope.setdefault("state", {})
    named["t0"] = time.perf_counter()
    deadline_s = state.settings.deadline_ms / 1e3
    if template == PLAN:
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        name = (query.get("model") or [state.settings.default_model])[0]
        if name not in state.admission:
            return None, _nothing  # the router answers 404
        dual = (query.get("mode") or [""])[0] == "dual" and name in state.dual_batchers  # else a 409 or 422
        try:
            state.admission[name].admit(1, deadline_s, dual=dual)
        except Overloaded as err:
            return refused(name, err), _nothing
        return None, lambda: state.admission[name].release(1, dual=dual)
    if template in ASK:
        if state.ask is None:
            return None, _nothing  # the router answers why not
        try:
            state.ask.slots.admit()
        except Overloaded as err:
            return refused(state.ask.runtime.name, err), _nothing
        return None, state.ask.slots.release
    if template == V2_INFER:
        name = v2_model(scope["path"])
        admission = state.admission.get(name)
        rows = binary_rows(state, name, headers)
        if rows:
            try:
                admission.admit(rows, deadline_s, bulk=True)
            except Overloaded as err:
                return refused(name, err), _nothing
            named["admitted_rows"] = rows
            return None, lambda: admission.release(rows, bulk=True)
        if admission is not None and admission.bulk >= admission.capacity:
            err = Overloaded("queue_full", f"{admission.bulk} bulk (V2) frames in the system (capacity "
                             f"{admission.capacity}); retry shortly", 1)  # fmt: skip
            return refused(name, err), _nothing
    return None, _nothing


def v2_model(path: str) -> str:
    """The model a ``/v2/models/{name}/infer`` path names."""
    return path.split("/")[3]


def binary_rows(state: AppState, name: str, headers: dict[bytes, bytes]) -> int | None:
    """A binary V2 request's batch from its declared lengths, when they divide exactly (else None:
    the route admits it after parsing, and a body that does not add up gets its 400 there)."""
    model = state.models.get(name)
    total, head = headers.get(b"content-length", b""), headers.get(b"inference-header-content-length", b"")
    if model is None or not (total.isdigit() and head.isdigit()) or len(total) > 12 or len(head) > 12:
        return None
    blobs = int(total) - int(head)
    rows, extra = divmod(blobs, model.row_bytes)
    return rows if rows >= 1 and not extra and rows <= state.admission[name].capacity else None


def _nothing() -> None:
    return None
