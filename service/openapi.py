"""What the OpenAPI schema says of the bodies the routers parse themselves (multipart frames, V2
tensors), and of every error they answer, so /docs, generated clients and fuzzers (``make fuzz``)
see the real request shapes and codes."""

from __future__ import annotations

from model.world.camera import CAMERAS
from service.ask_schemas import AskJSON, AskMeta
from service.schemas import PlanJSON, PlanMeta
from service.tensors import InferRequest

_MEANING = {
    400: "malformed tensors, or a request the protocol cannot take",
    401: "no or a wrong API key (where the service sets one)",
    404: "unknown model; /ask: no MLLM served, or an unknown frame_ref",
    409: "a mode the model does not ship",
    413: "body over max_body_mb",
    415: "not multipart/form-data or application/json",
    422: "bad frames or meta: unknown, missing or duplicate camera, corrupt image, too costly to decode",
    503: "not ready, draining, too many uploads, or the model (or /ask's queue) is full (Retry-After says "
    "when to retry)",
    504: "no answer within deadline_ms",
}


def _error_schema(key: str) -> dict:
    return {
        "type": "object",
        "required": [key, "reason"],
        "properties": {
            key: {"type": "string", "description": "what went wrong, for a person"},
            "reason": {"type": "string", "description": "a short machine-readable cause, e.g. queue_full"},
        },
    }


def errors(*codes: int, v2: bool = False) -> dict:
    """``responses=`` for a route: each code with its meaning and the error body (V2's is
    ``{"error", "reason"}``, as the Open Inference Protocol has it)."""
    schema = _error_schema("error" if v2 else "detail")
    body = {"application/json": {"schema": schema}}
    return {c: {"description": _MEANING[c], "content": body} for c in codes}


def _inline(model) -> dict:
    """A model's JSON schema with its ``$defs`` substituted in place (an inline body schema has
    no ``components`` of its own to point into)."""
    schema = model.model_json_schema()
    defs = schema.pop("$defs", {})

    def resolve(node):
        if isinstance(node, dict):
            if "$ref" in node:
                return resolve(defs[node["$ref"].rsplit("/", 1)[-1]])
            return {k: resolve(v) for k, v in node.items()}
        if isinstance(node, list):
            return [resolve(v) for v in node]
        return node

    return resolve(schema)


def name_models(schema: dict, models: list[str]) -> dict:
    """The schema with every model parameter (``{name}`` in V2 paths, ``model`` of /plan)
    declared as one of the served ``models``: generated clients and fuzzers then reach past the
    404, and an unknown name is still answered 404."""
    for ops in schema["paths"].values():
        for op in ops.values():
            for param in op.get("parameters", []):
                if param["name"] in ("name", "model"):
                    param["schema"] = {"type": "string", "enum": list(models)}
    return schema


def _frames_body(meta, json_body, meta_doc: str, cameras_required: bool = True) -> dict:
    """A body of a meta JSON part and a part per camera, or the same as JSON with base64 images."""
    cameras = {c: {"type": "string", "format": "binary", "description": f"{c}: JPEG or PNG"} for c in CAMERAS}
    multipart = {
        "type": "object",
        "required": ["meta", *CAMERAS] if cameras_required else ["meta"],
        "properties": {"meta": _inline(meta) | {"description": meta_doc}, **cameras},
    }
    encoding = {"meta": {"contentType": "application/json"}}
    content = {
        "multipart/form-data": {"schema": multipart, "encoding": encoding},
        "application/json": {"schema": _inline(json_body)},
    }
    return {"requestBody": {"required": True, "content": content}}


PLAN_BODY = _frames_body(PlanMeta, PlanJSON, "JSON: command, stream_id, ...")
ASK_BODY = _frames_body(AskMeta, AskJSON, "JSON: question, frame_ref, max_new_tokens, ... (no camera parts "
                        "with frame_ref)", cameras_required=False)  # fmt: skip

V2_INFER_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": _inline(InferRequest)},
            "application/octet-stream": {
                "schema": {"type": "string", "format": "binary"},
                "description": "Triton's binary tensor extension: the JSON header (its length in the "
                "Inference-Header-Content-Length header), then the inputs' raw bytes",
            },
        },
    }
}
