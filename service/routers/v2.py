"""KServe V2 / Open Inference Protocol, so standard clients (``tritonclient.http``, KServe's)
call the planner graphs directly: raw tensors in, raw tensors out, no frame decoding. JSON
tensors and Triton's binary tensor extension (``service.tensors``). Inference runs in the
inference executor, never on the event loop; infer itself is served by ``service.v2_infer``.
"""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from service import v2_infer
from service.deps import AuthDep, ReadyDep, StateDep
from service.openapi import V2_INFER_BODY, errors
from service.tensors import DTYPES, HEADER
from service.v2_infer import MAX_BATCH, served_model

router = APIRouter(prefix="/v2", tags=["kserve-v2"])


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
    model = served_model(state, name)
    return {"model_stats": [state.stats[name].as_triton(name, model.version)]}


@router.get("/models/{name}/config", dependencies=[AuthDep])
def model_config(name: str, state: StateDep) -> dict:
    """Triton's model configuration extension (``get_model_config``): the graph's inputs and
    outputs with the batch axis left out of ``dims``, as Triton writes a batching model's."""
    model = served_model(state, name)
    m = model.manifest

    def tensor(s: dict) -> dict:
        return {"name": s["name"], "data_type": f"TYPE_{DTYPES[s['dtype']]}", "dims": list(s["shape"][1:])}

    inputs = [tensor(s) for s in m["inputs"] if s["name"] in model.inputs]
    outputs = [tensor(s) for s in m["outputs"]]
    return {"name": name, "platform": "onnxruntime_onnx", "backend": "onnxruntime",
            "max_batch_size": MAX_BATCH, "input": inputs, "output": outputs}  # fmt: skip


@router.get("/models/{name}", dependencies=[AuthDep])
def metadata(name: str, state: StateDep) -> dict:
    model = served_model(state, name)
    m = model.manifest

    def spec(s: dict) -> dict:
        shape = [-1 if d == "batch" else d for d in s["shape"]]
        return {"name": s["name"], "datatype": DTYPES[s["dtype"]], "shape": shape}

    return {"name": name, "versions": [model.version], "platform": "onnxruntime_onnx",
            "inputs": [spec(s) for s in m["inputs"] if s["name"] in model.inputs],
            "outputs": [spec(s) for s in m["outputs"]]}  # fmt: skip


@router.get("/models/{name}/ready", dependencies=[AuthDep])
def model_ready(name: str, state: StateDep, response: Response) -> dict:
    served_model(state, name)
    response.status_code = 200 if state.ready else 503
    return {"name": name, "ready": state.ready}


@router.post("/models/{name}/infer", dependencies=[AuthDep], openapi_extra=V2_INFER_BODY,
             responses=errors(400, 401, 404, 413, 503, 504, v2=True))  # fmt: skip
async def infer(name: str, request: Request, state: ReadyDep) -> Response:
    """Declared here for the schema; the intake serves it (``service.v2_infer``) before routing,
    and a request that got this far is answered by the same function."""
    body, named = await request.body(), request.scope.setdefault("state", {})
    content, headers = await v2_infer.infer(state, name, body, request.headers.get(HEADER), named)
    return Response(content, headers=headers)
