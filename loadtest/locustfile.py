"""Closed-loop load on POST /plan: each Locust user is one vehicle sending its camera frames
back to back.

    locust -f loadtest/locustfile.py --headless -u 4 -r 4 -t 30s --host http://127.0.0.1:8000 \\
        --model tiny --frames-kind camera

Each vehicle walks through one world scene's keyframes in order under its own ``stream_id``, so
the server fuses the previous frame's BEV as it would for a car; at the end of the scene it
starts a new lap under a new ``stream_id`` (jumping from the last keyframe back to the first
under the same id would hand the model a teleporting car). Options (or the environment):

* ``--model`` / ``DIMA_LOADTEST_MODEL``: tiny or base (``?model=``), default tiny;
* ``--mode`` / ``DIMA_LOADTEST_MODE``: vision, or dual for a model that ships ``dual.onnx``;
* ``--frames-dir`` / ``DIMA_LOADTEST_FRAMES``: a folder of keyframes from ``loadtest.frames``;
  default: the cached camera JPEGs of val scene 0 (rendered on first use), or with
  ``--frames-kind model`` PNGs at the model's input size (asked from ``/v1/models``);
* ``DIMA_LOADTEST_RECORD``: write every request (start, latency, status...) there as JSON on exit,
  for ``python -m loadtest compare``; ``DIMA_LOADTEST_RUN``: the stream_id prefix (unique per run,
  so a run never inherits the stream states of the one before).

Locust patches the process with gevent when imported: keep it in its own process.
"""

from __future__ import annotations

import itertools
import json
import os
import resource
import secrets
import time
import urllib.request
from pathlib import Path

import gevent
from locust import FastHttpUser, constant, events, task

from loadtest.frames import Bodies, camera_frames, load_keyframes, model_frames
from loadtest.targets import Mode, Target

_vehicles = itertools.count()  # greenlets share one thread: no lock needed
_frames: dict[str, Bodies] = {}
_record = {"start": None, "stop": None, "cpu_s": None, "locust": {}, "requests": []}
_RUN = os.environ.get("DIMA_LOADTEST_RUN") or secrets.token_hex(4)


@events.init_command_line_parser.add_listener
def _options(parser):
    parser.add_argument(
        "--model",
        default=os.environ.get("DIMA_LOADTEST_MODEL", "tiny"),
        help="served model to load: tiny or base",
    )
    parser.add_argument(
        "--mode",
        choices=[str(m) for m in Mode],
        default=os.environ.get("DIMA_LOADTEST_MODE", str(Mode.VISION)),
        help="/plan's mode: vision, or dual (the model must ship dual.onnx)",
    )
    parser.add_argument(
        "--frames-dir",
        default=os.environ.get("DIMA_LOADTEST_FRAMES", ""),
        help="folder of keyframes (default: cached renders)",
    )
    parser.add_argument(
        "--frames-kind",
        choices=["camera", "model"],
        default="camera",
        help="camera: 1600x900 JPEGs; model: PNGs at the model's input size",
    )


@events.init.add_listener
def _load_frames(environment, **_):
    """Read the keyframes before the test starts: reading megabytes of JPEGs in a user's on_start
    would block every greenlet at the start of the measured run."""
    opts = environment.parsed_options
    if opts is None:  # Locust used as a library without options: nothing to load yet
        return
    if opts.frames_dir:
        folder = Path(opts.frames_dir)
    elif opts.frames_kind == "model":
        with urllib.request.urlopen(f"{environment.host}/v1/models", timeout=10) as r:
            cards = json.load(r)["data"]
        size = next(c["image_size"] for c in cards if c["name"] == opts.model)
        folder = model_frames(camera_frames(), tuple(size))
    else:
        folder = camera_frames()
    _frames["bodies"] = Bodies(load_keyframes(folder))
    # Locust arms its --run-time timer right after this, against gevent's cached clock, which has
    # not moved since start-up (imports, these frames): unrefreshed, a 2 s run ends after ~1 s.
    gevent.get_hub().loop.update_now()


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@events.test_start.add_listener
def _started(environment, **_):
    # the generator's own CPU while it loads the server, without the start-up (imports, frames)
    _record["start"], _record["cpu_s"] = time.monotonic(), _cpu_s()


@events.test_stop.add_listener
def _stopped(environment, **_):
    _record["stop"], _record["cpu_s"] = time.monotonic(), _cpu_s() - (_record["cpu_s"] or 0.0)


@events.quitting.add_listener
def _write_record(environment, **_):
    path = os.environ.get("DIMA_LOADTEST_RECORD")
    if not path:
        return
    total = environment.stats.total  # Locust's own account: a cross-check of the raw samples
    if total.num_requests:
        pct = {f"p{q}_ms": total.get_response_time_percentile(q / 100) for q in (50, 90, 99)}
        _record["locust"] = {"requests": total.num_requests, "failures": total.num_failures,
                             "rps": total.total_rps, "max_ms": total.max_response_time, **pct}  # fmt: skip
    Path(path).write_text(json.dumps(_record))


class Vehicle(FastHttpUser):
    wait_time = constant(0)  # closed loop: the next frame goes as soon as the plan is back
    network_timeout = 30.0
    connection_timeout = 10.0

    def on_start(self):
        opts = self.environment.parsed_options
        self.path, self.bodies = Target(opts.model, Mode(opts.mode)).path, _frames["bodies"]
        self.vehicle, self.lap, self.k = next(_vehicles), 0, 0

    @task
    def plan(self):
        k, stream = self.k, f"{_RUN}-v{self.vehicle}-lap{self.lap}"
        body = self.bodies.body(k, stream)
        start, t = time.monotonic(), time.perf_counter()
        with self.client.post(
            self.path,
            data=body,
            name=self.path,
            headers={"content-type": self.bodies.content_type},
            catch_response=True,
        ) as resp:
            latency = time.perf_counter() - t
            used_prev, batch, server_ms = None, None, None
            if resp.status_code == 200:
                out = resp.json()
                used_prev, batch, server_ms = out["used_previous_frame"], out["batch_size"], out["timing"]
                server_ms = server_ms["total_ms"]
            else:  # 0: the connection failed
                resp.failure(f"HTTP {resp.status_code}")
        _record["requests"].append([start, latency, resp.status_code, k, used_prev, batch, server_ms])
        self.k += 1
        if self.k == len(self.bodies):
            self.k, self.lap = 0, self.lap + 1
