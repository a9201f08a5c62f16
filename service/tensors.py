"""KServe V2 / Open Inference Protocol tensors: JSON data, and Triton's binary tensor extension.

A binary request is one body: the JSON inference header (its length in the
``Inference-Header-Content-Length`` header), then the raw little-endian bytes of every input
whose ``parameters.binary_data_size`` is set, in input order. Outputs asked for with
``parameters.binary_data`` (or all of them, with the request's ``binary_data_output``) come
back the same way. This is what ``tritonclient.http`` sends by default.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
from pydantic import BaseModel, Field, ValidationError

from service.state import ApiError

DTYPES = {"uint8": "UINT8", "float32": "FP32", "int64": "INT64"}
NUMPY = {v: np.dtype(k).newbyteorder("<") for k, v in DTYPES.items()}
HEADER = "inference-header-content-length"


class Tensor(BaseModel):
    name: str
    shape: list[int]
    datatype: str
    data: list | None = Field(None, description="row-major, flattened; absent for binary tensors")
    parameters: dict = Field(default_factory=dict, description="binary_data_size for binary tensors")


class Output(BaseModel):
    name: str
    parameters: dict = Field(default_factory=dict, description="binary_data: answer in binary")


class InferRequest(BaseModel):
    id: str | None = None
    inputs: list[Tensor]
    outputs: list[Output] | None = Field(None, description="default: every output of the graph")
    parameters: dict = Field(default_factory=dict, description="binary_data_output: all outputs binary")


def _bad(message: str) -> ApiError:
    return ApiError(400, "bad_tensor", message)


def check_values(name: str, arr: np.ndarray, commands: int) -> None:
    """Values the graph cannot take get a 400, not an ONNX Runtime error: a command outside
    0..commands-1 (negative ones too, which an index would wrap) and has_prev outside [0, 1]
    (floats that are not finite are refused as they are read, by ``to_array``)."""
    if name == "command" and arr.size and (arr.min() < 0 or arr.max() >= commands):
        raise _bad(
            f"command: values {arr.min()}..{arr.max()} outside 0..{commands - 1} (right, left, straight)"
        )
    if name == "has_prev" and arr.size and (arr.min() < 0 or arr.max() > 1):
        raise _bad("has_prev: values must be in [0, 1]")


def parse_request(body: bytes, header_length: str | None) -> tuple[InferRequest, dict[str, bytes]]:
    """Split a body into its JSON header and the binary blobs of its inputs (by input name)."""
    if header_length is None:
        head, rest = body, b""
    else:
        if not re.fullmatch(r"[0-9]{1,12}", header_length) or int(header_length) > len(
            body
        ):  # ASCII digits only
            raise _bad(f"{HEADER} {header_length!r} does not fit a body of {len(body)} bytes")
        view = memoryview(body)  # the tensors are read in place, not copied out of the body
        head, rest = view[: int(header_length)], view[int(header_length) :]
    try:
        request = InferRequest.model_validate(json.loads(bytes(head)))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise _bad(f"the inference header is not JSON: {e}") from None
    except ValidationError as e:
        raise _bad(f"malformed inference request: {e.errors()[0]['msg']} at {e.errors()[0]['loc']}") from None
    blobs, offset = {}, 0
    for t in request.inputs:
        size = t.parameters.get("binary_data_size")
        if size is None:
            continue
        if not isinstance(size, int) or size < 0 or offset + size > len(rest):
            raise _bad(f"{t.name}: binary_data_size {size!r} runs past the body's {len(rest)} binary bytes")
        blobs[t.name], offset = rest[offset : offset + size], offset + size  # views: no copy
    if offset != len(rest):
        raise _bad(f"{len(rest) - offset} binary bytes belong to no input")
    return request, blobs


def to_array(t: Tensor, blob: bytes | None) -> np.ndarray:
    """One input tensor as a numpy array of its declared shape; refuses what does not fit."""
    if t.datatype not in NUMPY:
        raise _bad(f"{t.name}: datatype {t.datatype} is not one of {sorted(NUMPY)}")
    dtype = NUMPY[t.datatype]
    try:
        if blob is not None:
            if len(blob) != math.prod(t.shape) * dtype.itemsize:
                raise ValueError
            arr = np.frombuffer(blob, dtype=dtype).reshape(t.shape)
        elif t.data is not None:
            arr = np.asarray(t.data, dtype=dtype).reshape(t.shape)
        else:
            raise _bad(f"{t.name}: neither data nor binary_data_size")
    except (ValueError, TypeError, OverflowError):
        raise _bad(f"{t.name}: data does not fill shape {t.shape}") from None
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise _bad(f"{t.name}: NaN or Inf")
    return arr.astype(dtype.newbyteorder("="), copy=False)


def infer_inputs(model, body: bytes, header_length: str | None, max_batch: int):
    """A V2 infer body checked against a served model's graph -> (request, feed of native arrays,
    outputs wanted, which of them go back binary). Any mismatch is a 400 that says what."""
    req, blobs = parse_request(body, header_length)
    specs = {s["name"]: s for s in model.manifest["inputs"]}
    given = {t.name: t for t in req.inputs}
    missing = [n for n in model.inputs if n not in given]
    extra = [n for n in given if n not in model.inputs]
    if missing or extra:
        raise _bad(f"inputs are {model.inputs}; missing {missing}, unexpected {extra}")
    feed, batch = {}, None
    for n in model.inputs:
        t, spec = given[n], specs[n]
        if t.datatype != DTYPES[spec["dtype"]]:
            raise _bad(f"{n}: datatype {t.datatype}, expected {DTYPES[spec['dtype']]}")
        if len(t.shape) != len(spec["shape"]) or list(t.shape[1:]) != spec["shape"][1:]:
            raise _bad(f"{n}: shape {t.shape}, expected {['N', *spec['shape'][1:]]}")
        batch = t.shape[0] if batch is None else batch
        if t.shape[0] != batch or not 1 <= batch <= max_batch:
            raise _bad(f"{n}: batch {t.shape[0]}; one batch in 1..{max_batch} for all")
        feed[n] = to_array(t, blobs.get(n))
        check_values(n, feed[n], len(model.manifest["commands"]))
    wanted = [o.name for o in req.outputs] if req.outputs else model.outputs
    unknown = [o for o in wanted if o not in model.outputs]
    if unknown:
        raise _bad(f"unknown outputs {unknown}; the graph has {model.outputs}")
    everything = bool(req.parameters.get("binary_data_output"))  # tritonclient's default
    asked = {o.name: o.parameters.get("binary_data", everything) for o in req.outputs or []}
    return req, feed, wanted, {n for n in wanted if asked.get(n, everything)}


def encode_response(head: dict, outputs: dict[str, np.ndarray], binary: set[str]) -> tuple[bytes, dict]:
    """The response body and its extra headers: JSON tensors, binary ones appended after."""
    tensors, blobs = [], []
    for name, arr in outputs.items():
        t = {"name": name, "shape": list(arr.shape), "datatype": DTYPES[str(arr.dtype)]}
        if name in binary:
            blobs.append(np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<")).tobytes())
            t["parameters"] = {"binary_data_size": len(blobs[-1])}
        else:
            t["data"] = arr.ravel().tolist()
        tensors.append(t)
    text = json.dumps({**head, "outputs": tensors}).encode()
    if not blobs:
        return text, {"content-type": "application/json"}
    return text + b"".join(blobs), {"content-type": "application/octet-stream", HEADER: str(len(text))}
