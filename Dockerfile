# The /plan service (and /ask with DIMA_ASK=true): ONNX Runtime only, no torch. Same install as `make serve` (the `serve` extra).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    DIMA_HOST=0.0.0.0 DIMA_PORT=8000 DIMA_MODEL_DIR=/app/artifacts

WORKDIR /app
COPY pyproject.toml README.md ./
COPY model ./model
COPY service ./service
# (export/ and loadtest/ stay out: the image serves, it does not export or load-test)
RUN pip install ".[serve]" && useradd --create-home --uid 10001 dima

# the served models: manifest.json, planner.onnx and, where quantisation paid, planner.int8.onnx
# (DIMA_INT8=true serves it); checkpoints stay out of the image
COPY artifacts/tiny/manifest.json artifacts/tiny/planner.onnx artifacts/tiny/planner.int8.onnx ./artifacts/tiny/
COPY artifacts/base/manifest.json artifacts/base/planner.onnx artifacts/base/planner.int8.onnx ./artifacts/base/
# the MLLM for /ask and /v1/chat/completions, served with DIMA_ASK=true: its torch-free graphs only
COPY artifacts/mllm_tiny/manifest.json ./artifacts/mllm_tiny/
COPY artifacts/mllm_tiny/mllm ./artifacts/mllm_tiny/mllm

USER dima
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"
CMD ["dima-serve"]
