"""KServe V2 / Open Inference Protocol, so standard clients (``tritonclient.http``, KServe's)
call the planner graphs directly: raw tensors in, raw tensors out, no frame decoding. JSON
tensors and Triton's binary tensor extension (``service.tensors``). Inference still runs in the
inference executor, never on the event loop.
"""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, Request, Response

from service.deps import AuthDep, ReadyDep, StateDep
from service.state import ApiError, AppState
from service.tensors import DTYPES, HEADER, check_values, encode_response, parse_request, to_array

router = APIRouter(prefix="/v2", tags=["kserve-v2"])
MAX_BATCH = 64


def _model(state: AppState, name: str):
    if name not in state.models:
        loaded = ", ".join(sorted(state.models))
        raise ApiError(404, "unknown_model", f"unknown model {name!r}; loaded: {loaded}")
    return state.models[name]


@router.get("/health/live")
def live() -> dict:
    return {"live": True}


@router.get("/health/ready")
def ready(state: StateDep, response: Response) -> dict:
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


@router.post("/models/{name}/infer", dependencies=[AuthDep])
async def infer(name: str, request: Request, state: ReadyDep) -> Response:
    model = _model(state, name)
    req, blobs = parse_request(await request.body(), request.headers.get(HEADER))
    specs = {s["name"]: s for s in model.manifest["inputs"]}
    given = {t.name: t for t in req.inputs}
    missing = [n for n in model.inputs if n not in given]
    extra = [n for n in given if n not in model.inputs]
    if missing or extra:
        raise ApiError(400, "bad_tensor", f"inputs are {model.inputs}; missing {missing}, unexpected {extra}")
    feed, batch = {}, None
    for n in model.inputs:
        t, spec = given[n], specs[n]
        if t.datatype != DTYPES[spec["dtype"]]:
            raise ApiError(400, "bad_tensor", f"{n}: datatype {t.datatype}, expected {DTYPES[spec['dtype']]}")
        if len(t.shape) != len(spec["shape"]) or list(t.shape[1:]) != spec["shape"][1:]:
            raise ApiError(400, "bad_tensor", f"{n}: shape {t.shape}, expected {['N', *spec['shape'][1:]]}")
        batch = t.shape[0] if batch is None else batch
        if t.shape[0] != batch or not 1 <= batch <= MAX_BATCH:
            raise ApiError(400, "bad_tensor", f"{n}: batch {t.shape[0]}; one batch in 1..{MAX_BATCH} for all")
        feed[n] = to_array(t, blobs.get(n))
        check_values(n, feed[n], len(model.manifest["commands"]))
    wanted = [o.name for o in req.outputs] if req.outputs else model.outputs
    unknown = [o for o in wanted if o not in model.outputs]
    if unknown:
        raise ApiError(400, "bad_tensor", f"unknown outputs {unknown}; the graph has {model.outputs}")
    everything = bool(req.parameters.get("binary_data_output"))  # tritonclient's default
    asked = {o.name: o.parameters.get("binary_data", everything) for o in req.outputs or []}
    binary = {n for n in wanted if asked.get(n, everything)}
    loop = asyncio.get_running_loop()
    t0 = time.perf_counter()
    results = await loop.run_in_executor(state.inference, lambda: model.session.run(wanted, feed))
    took = time.perf_counter() - t0
    state.stats[name].ok(took, 0.0, took, batch)
    head = {"model_name": name, "model_version": model.version, "id": req.id}
    content, headers = encode_response(head, dict(zip(wanted, results, strict=True)), binary)
    return Response(content, headers=headers)
