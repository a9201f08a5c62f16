"""KServe V2 binary requests for the served graphs, built from the server's own model metadata
(``GET /v2/models/{name}``): what the fuzz corpus and the V2 flood send."""

from __future__ import annotations

import json
from collections.abc import Callable

import httpx
import numpy as np

DTYPES = {"UINT8": np.uint8, "FP32": np.float32, "INT64": np.int64}

# fill(input name, shape, dtype) -> that input's array
Fill = Callable[[str, list[int], type], np.ndarray]


def binary_request(url: str, model: str, batch: int, fill: Fill, outputs: list[str] | None = None
                   ) -> tuple[str, bytes, dict[str, str]]:  # fmt: skip
    """(path, body, headers) of one binary V2 infer request of ``batch`` rows."""
    spec = httpx.get(f"{url}/v2/models/{model}", timeout=10, trust_env=False).json()
    tensors, blobs = [], []
    for t in spec["inputs"]:
        shape = [batch if d == -1 else d for d in t["shape"]]
        a = np.ascontiguousarray(fill(t["name"], shape, DTYPES[t["datatype"]]), DTYPES[t["datatype"]])
        tensors.append({"name": t["name"], "shape": shape, "datatype": t["datatype"],
                        "parameters": {"binary_data_size": a.nbytes}})  # fmt: skip
        blobs.append(a.tobytes())
    head = {"inputs": tensors} | ({"outputs": [{"name": n} for n in outputs]} if outputs else {})
    text = json.dumps(head).encode()
    path = f"/v2/models/{model}/infer"
    return path, text + b"".join(blobs), {"Inference-Header-Content-Length": str(len(text))}
