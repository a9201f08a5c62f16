# The /plan service (and /ask with DIMA_ASK=true): ONNX Runtime only, no torch. Same install as `make serve` (the `serve` extra),
# pinned with hashes: requirements/serve.lock (its header says how to remake it).
FROM python:3.11-slim

# ORT_DISABLE_TELEMETRY: ONNX Runtime (1.32) otherwise keeps a telemetry store and device id under
# ~/.cache/Microsoft, the one thing the service writes to disk besides large uploads (Kubernetes
# runs it on a read-only root: deploy/k8s)
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    ORT_DISABLE_TELEMETRY=1 DIMA_HOST=0.0.0.0 DIMA_PORT=8000 DIMA_MODEL_DIR=/app/artifacts

WORKDIR /app
# the dependencies first, in a layer of their own that a code change does not rebuild; setuptools
# comes from the lock too, so building the project below fetches nothing unpinned
COPY requirements/serve.lock ./requirements/
RUN pip install --require-hashes -r requirements/serve.lock
COPY pyproject.toml README.md ./
COPY model ./model
COPY service ./service
# (export/ and loadtest/ stay out: the image serves, it does not export or load-test)
# the project alone (its dependencies are in place); pip check fails the build if the lock misses one.
# DL3013 wants pins, but this is the local project with --no-deps: the lock above holds the pins
# hadolint ignore=DL3013
RUN pip install ".[serve]" --no-deps --no-build-isolation && pip check \
    && groupadd --gid 10001 dima && useradd --no-log-init --create-home --uid 10001 --gid 10001 dima

# the served models: manifest.json, planner.onnx and, where quantisation paid, planner.int8.onnx
# (DIMA_INT8=true serves it); checkpoints stay out of the image
COPY artifacts/tiny/manifest.json artifacts/tiny/planner.onnx artifacts/tiny/planner.int8.onnx ./artifacts/tiny/
COPY artifacts/base/manifest.json artifacts/base/planner.onnx artifacts/base/planner.int8.onnx ./artifacts/base/
# DiMA-Tiny (stage 2), served with DIMA_MODELS='["tiny","base","dima_tiny"]': dual.onnx is /plan's dual mode
COPY artifacts/dima_tiny/manifest.json artifacts/dima_tiny/planner.onnx artifacts/dima_tiny/dual.onnx ./artifacts/dima_tiny/
# DiMA-Base (stage 2 over Base): its planner only, dual.onnx (43 MB) is not in git
COPY artifacts/dima_base/manifest.json artifacts/dima_base/planner.onnx ./artifacts/dima_base/
# the MLLM for /ask and /v1/chat/completions, served with DIMA_ASK=true: its torch-free graphs only
COPY artifacts/mllm_tiny/manifest.json ./artifacts/mllm_tiny/
COPY artifacts/mllm_tiny/mllm ./artifacts/mllm_tiny/mllm

# numeric, so a runtime can tell it is not root (Kubernetes' runAsNonRoot checks the uid)
USER 10001:10001
EXPOSE 8000
# exec form (no shell in between); the port is read from the environment like the server reads it
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen(f\"http://127.0.0.1:{os.environ.get('DIMA_PORT', '8000')}/healthz\", timeout=2)"]
CMD ["dima-serve"]
