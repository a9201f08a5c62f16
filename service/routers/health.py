"""Liveness, readiness and metrics: open without an API key (probes and scrapers have none)."""

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.deps import StateDep

router = APIRouter(tags=["health"])


# async: answered on the event loop, not queued for a worker thread behind the load (a drain's
# 503 must show within milliseconds)
@router.get("/healthz", summary="the process is up")
async def healthz() -> dict:
    return {"status": "ok"}


@router.get("/readyz", summary="models loaded and warmed")
async def readyz(state: StateDep, response: Response) -> dict:
    if not state.ready:
        response.status_code = 503
    body = {"ready": state.ready, "models": sorted(state.models)}
    if state.draining:
        body["draining"] = True
    if state.load_errors:
        body["errors"] = state.load_errors
    return body


@router.get("/metrics", summary="Prometheus metrics", include_in_schema=False)
def metrics(state: StateDep) -> Response:
    return Response(generate_latest(state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
