"""KServe V2 infer, served by the intake itself (``service.app.Intake``) once it holds the body.

A V2 client sends ready tensors, so what the service adds to ONNX Runtime is all it costs: this
path skips FastAPI's routing, dependency solving and request object (measured 0.5-0.8 ms a
request on these two cores, a third of what the service added; docs/service.md). The route in
``service.routers.v2`` declares the same endpoint for the OpenAPI schema and answers through
this function, so the behaviour is one. A small binary body is parsed on the event loop (about
0.2 ms, less than the thread hop it saves); a JSON body or a large one in the parse thread,
where it cannot hold /plan's frames up.
"""

from __future__ import annotations

import asyncio
import time
from contextlib import nullcontext

from service.admission import Overloaded
from service.batcher import DeadlineExceeded, rows_of
from service.gate import refused
from service.planning import remaining_s
from service.state import ApiError, AppState
from service.tensors import encode_response, infer_inputs

MAX_BATCH = 64
INLINE_BYTES = 1 << 20  # binary bodies up to this parse on the loop: a few frames of Base's inputs


def served_model(state: AppState, name: str):
    if name not in state.models:
        loaded = ", ".join(sorted(state.models))
        raise ApiError(404, "unknown_model", f"unknown model {name!r}; loaded: {loaded}")
    return state.models[name]


async def infer(state: AppState, name: str, body: bytes, header_length: str | None,
                named: dict) -> tuple[bytes, dict[str, str]]:  # fmt: skip
    """One infer request -> (response body, its headers); raises ApiError for a client's fault.
    ``named`` is the scope's state: the arrival time ``t0`` and the rows admitted at the door in,
    the model's name out (for the request metrics)."""
    t0 = named.get("t0") or time.perf_counter()
    model = served_model(state, name)
    named["model"] = name
    if header_length is not None and len(body) <= INLINE_BYTES:
        req, feed, wanted, binary = infer_inputs(model, body, header_length, MAX_BATCH)
    else:
        req, feed, wanted, binary = await asyncio.get_running_loop().run_in_executor(
            state.parsing, infer_inputs, model, body, header_length, MAX_BATCH
        )
    batch = rows_of(feed)
    admission = state.admission[name]
    if batch > admission.capacity:
        raise ApiError(400, "bad_tensor", f"batch {batch} is over the {admission.capacity} frames model "
                       f"{name} admits at once; split it")  # fmt: skip
    at_door = named.get("admitted_rows") == batch  # admitted from its lengths
    try:
        with nullcontext() if at_door else admission.slot(batch, remaining_s(state, t0), bulk=True):
            out, info = await state.batchers[name].submit(feed, remaining_s(state, t0), bulk=True)
    except Overloaded as err:
        raise refused(name, err) from None
    except DeadlineExceeded:
        raise ApiError(504, "deadline", f"no answer within {state.settings.deadline_ms:g} ms") from None
    state.stats[name].ok(time.perf_counter() - t0, info.queue_s, info.inference_s, batch)
    state.metrics.planned(name, "vision", batch)
    head = {"model_name": name, "model_version": model.version, "id": req.id}
    return encode_response(head, {n: out[n] for n in wanted}, binary)
