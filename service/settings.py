"""Service settings: environment variables ``DIMA_*`` and command-line flags (pydantic-settings).

Built in the app factory (``create_app(Settings(...))``), never at import time, so tests and
several apps in one process each get their own.
"""

from __future__ import annotations

import socket
from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.models import Spin


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DIMA_", cli_parse_args=False, protected_namespaces=())

    model_dir: Path = Field(Path("artifacts"), description="the model repository: one folder per model")
    models: list[str] = Field(["tiny", "base"], description="which model folders to load")
    default_model: str = Field("tiny", description="served when a request names no model")
    host: str = Field("127.0.0.1", description="bind address")
    replica: str = Field(
        default_factory=socket.gethostname, min_length=1, max_length=253,
        description="this replica's name, sent in each response's X-Served-By (a pod's hostname is its name)",
    )  # fmt: skip
    port: int = Field(8000, ge=0, le=65535, description="bind port (0: any free port)")
    ort_threads: int = Field(2, ge=1, le=64, description="ONNX Runtime intra-op threads per session")
    ort_spin: Spin = Field(
        Spin.RUN, description="when ONNX Runtime's intra-op threads busy-wait for work: off (they sleep, "
        "and each parallel section wakes them), run (within a run, asleep once it returns), always (its "
        "own default: after each run too, holding the core decoding needs; a third more CPU per /plan "
        "request). python -m service.profile --ort-spin off|run|always measures them"
    )  # fmt: skip
    int8: bool = Field(False, description="serve each model's int8 graph (make quantize-NAME)")
    decode_threads: int = Field(2, ge=1, le=64, description="threads decoding camera frames (one per core)")
    max_batch: int = Field(8, ge=1, le=64, description="largest micro-batch")
    max_batch_delay_ms: float = Field(
        0.0, ge=0, le=100,
        description="how long a batch waits for company; 0 takes what is queued, and batches still "
        "form under load from the requests that arrive while the previous batch runs",
    )  # fmt: skip
    queue_size: int = Field(
        64, ge=1, le=10_000, description="frames a model admits at once (decoding, queued or running; a V2 "
        "request counts its batch); beyond, or when the backlog would miss the deadline, 503 at once"
    )  # fmt: skip
    deadline_ms: float = Field(2000.0, gt=0, description="a request not answered by then gets 504")
    decode_budget_ms: float = Field(
        500.0, gt=0, description="a frame whose headers declare more pixels than decode in this long gets 422"
    )
    max_body_mb: float = Field(32.0, gt=0, description="larger request bodies get 413")
    max_held_mb: float = Field(
        256.0, gt=0, description="request bodies held at once by requests in flight; beyond, 503 busy"
    )
    max_uploads: int = Field(32, ge=1, le=10_000, description="request bodies received at once; more get 503")
    discard_mb_s: float = Field(
        64.0, gt=0, description="refused bodies over 4 MiB are answered at once, then read no faster than "
        "this in all, so a flood of large refused uploads cannot keep the event loop busy (service.discard)"
    )  # fmt: skip
    api_key: SecretStr | None = Field(None, description="bearer key for all but health, metrics")
    max_streams: int = Field(1024, ge=0, description="stream states kept (LRU)")
    stream_ttl_s: float = Field(30.0, gt=0, description="a stream silent this long is forgotten")
    stream_max_gap_s: float = Field(
        0.75, gt=0, description="frames with timestamps fuse the previous state only within this gap "
        "(one 2 Hz keyframe, 0.5 s, plus slack)"
    )  # fmt: skip
    drain_grace_s: float = Field(
        10.0, gt=0, le=3600, description="after SIGTERM: how long in-flight requests may finish before exit"
    )
    warmup_runs: int = Field(3, ge=0, le=100, description="inference runs per model before ready")
    ask: bool = Field(False, description="serve the MLLM on /ask and /v1/chat/completions (off: 404)")
    ask_model: str = Field("mllm_tiny", description="the MLLM's folder (mllm/ graphs: python -m export.mllm)")
    ask_threads: int = Field(
        1, ge=1, le=16, description="questions answered at once, each on one core, in the MLLM's own pool"
    )
    ask_queue: int = Field(8, ge=1, le=1000, description="questions in at once (running, waiting); more: 503")
    ask_max_new_tokens: int = Field(256, ge=1, le=4096, description="the most tokens a question may ask for")
    ask_max_question_chars: int = Field(2000, ge=1, le=100_000, description="longer questions get 422")
    ask_max_wait_ms: float = Field(10_000.0, gt=0, description="a question not started by then gets 504")
    frame_cache: int = Field(
        64, ge=0, le=100_000, description="recent /plan frames kept for /ask's frame_ref (with --ask true)"
    )

    @field_validator("ort_spin", mode="before")
    @classmethod
    def _spin_from_bool(cls, value):
        """``true`` / ``false``, from when the setting was on or off: ONNX Runtime's default, or off."""
        flag = str(value).lower()
        if flag in ("true", "1", "false", "0"):
            return Spin.ALWAYS if flag in ("true", "1") else Spin.OFF
        return value
