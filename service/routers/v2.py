"""KServe V2 / Open Inference Protocol, so standard clients (``tritonclient.http``, KServe's)
call the planner graphs directly: raw tensors in, raw tensors out, no frame decoding. JSON
tensors and Triton's binary tensor extension (``service.tensors``). Inference still runs in the
inference executor, never on the event loop.
"""

from __future__ import annotations

import asyncio
import time
from contextlib import nullcontext

from fastapi import APIRouter, Request, Response

from service.admission import Overloaded
from service.batcher import DeadlineExceeded, rows_of
from service.deps import AuthDep, ReadyDep, StateDep
from service.gate import refused
from service.openapi import V2_INFER_BODY, errors
from service.planning import remaining_s
from service.state import ApiError, AppState
from service.tensors import DTYPES, HEADER, encode_response, infer_inputs

router = APIRouter(prefix="/v2", tags=["kserve-v2"])
MAX_BATCH = 64


def _model(state: AppState, name: str):
    if name not in state.models:
        loaded = ", ".join(sorted(state.models))
        raise ApiError(404, "unknown_model", f"unknown model {name!r}; loaded: {loaded}")
    return state.models[name]


@router.get("/health/live")
async def live() -> dict:
    return {"live": True}


@router.get("/health/ready")
async def ready(state: StateDep, response: Response) -> dict:
    response.status_code = 200 if state.ready else 503
    return {"ready": state.ready}


@router.get("")
def server_metadata() -> dict:
    """Triton's server metadata (``get_server_metadata``): name, version, protocol extensions."""
    return {"name": "dima-serve", "version": "0.1.0",
            "extensions": ["binary_tensor_data", "model_configuration", "statistics"]}  # fmt: skip


@router.get("/models/stats", dependencies=[AuthDep])
def all_stats(state: StateDep) -> dict:
    return {"model_stats": [state.stats[n].as_triton(n, m.version) for n, m in sorted(state.models.items())]}


@router.get("/models/{name}/stats", dependencies=[AuthDep])
def model_stats(name: str, state: StateDep) -> dict:
    """Triton's statistics extension (``get_inference_statistics``), over /plan and V2 infer."""
    model = _model(state, name)
    return {"model_stats": [state.stats[name].as_triton(name, model.version)]}


@router.get("/models/{name}/config", dependencies=[AuthDep])
def model_config(name: str, state: StateDep) -> dict:
    """Triton's model configuration extension (``get_model_config``): the graph's inputs and
    outputs with the batch axis left out of ``dims``, as Triton writes a batching model's."""
    model = _model(state, name)
    m = model.manifest

    def tensor(s: dict) -> dict:
        return {"name": s["name"], "data_type": f"TYPE_{DTYPES[s['dtype']]}", "dims": list(s["shape"][1:])}

    inputs = [tensor(s) for s in m["inputs"] if s["name"] in model.inputs]
    outputs = [tensor(s) for s in m["outputs"]]
    return {"name": name, "platform": "onnxruntime_onnx", "backend": "onnxruntime",
            "max_batch_size": MAX_BATCH, "input": inputs, "output": outputs}  # fmt: skip


@router.get("/models/{name}", dependencies=[AuthDep])
def metadata(name: str, state: StateDep) -> dict:
    model = _model(state, name)
    m = model.manifest

    def spec(s: dict) -> dict:
        shape = [-1 if d == "batch" else d for d in s["shape"]]
        return {"name": s["name"], "datatype": DTYPES[s["dtype"]], "shape": shape}

    return {"name": name, "versions": [model.version], "platform": "onnxruntime_onnx",
            "inputs": [spec(s) for s in m["inputs"] if s["name"] in model.inputs],
            "outputs": [spec(s) for s in m["outputs"]]}  # fmt: skip


@router.get("/models/{name}/ready", dependencies=[AuthDep])
def model_ready(name: str, state: StateDep, response: Response) -> dict:
    _model(state, name)
    response.status_code = 200 if state.ready else 503
    return {"name": name, "ready": state.ready}


@router.post("/models/{name}/infer", dependencies=[AuthDep], openapi_extra=V2_INFER_BODY,
             responses=errors(400, 401, 404, 413, 503, 504, v2=True))  # fmt: skip
async def infer(name: str, request: Request, state: ReadyDep) -> Response:
    t0 = getattr(request.state, "t0", None) or time.perf_counter()  # arrival, set at the door
    model = _model(state, name)
    request.state.model = name
    body, loop = await request.body(), asyncio.get_running_loop()
    # parsing a large JSON tensor takes long: in a thread of its own, never on the event loop
    # nor in the decode pool, where it would hold /plan's frames up
    req, feed, wanted, binary = await loop.run_in_executor(
        state.parsing, infer_inputs, model, body, request.headers.get(HEADER), MAX_BATCH
    )
    batch = rows_of(feed)
    admission = state.admission[name]
    if batch > admission.capacity:
        raise ApiError(400, "bad_tensor", f"batch {batch} is over the {admission.capacity} frames model "
                       f"{name} admits at once; split it")  # fmt: skip
    at_door = getattr(request.state, "admitted_rows", None) == batch  # admitted from its lengths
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
    content, headers = encode_response(head, {n: out[n] for n in wanted}, binary)
    return Response(content, headers=headers)
