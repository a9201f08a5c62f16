"""Closed-loop runs: real Locust, headless, in a subprocess (``loadtest/locustfile.py``).

Locust monkey-patches the whole process with gevent on import, so it never runs inside the
orchestrator (or the test process). The locustfile writes every request it made to a JSON file;
percentiles come from those raw samples, and Locust's own aggregate is kept as a cross-check (its
CSV files, written every second, can miss the last second of a run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from loadtest.targets import Target

LOCUSTFILE = Path(__file__).resolve().parent / "locustfile.py"
REPO = LOCUSTFILE.parent.parent
_STARTUP_S = 60.0  # on top of the run: importing Locust and loading the frames on a busy machine


@dataclass
class ClosedLoopRun:
    start: float  # monotonic, when Locust started the test (comparable across processes)
    end: float
    rows: list[list]  # [start, latency_s, status, k, used_previous_frame, batch_size, server_total_ms]
    locust: dict  # Locust's own aggregate (requests, failures, rps, p50/p90/p99/max ms)
    cpu_s: float | None  # CPU the Locust process used from test start to stop
    client_saturated: bool  # Locust warned that its own CPU was above 90 %
    log: Path


def run_locust(
    url: str, target: Target, users: int, duration_s: float, frames_dir: Path, out_dir: Path, run_id: str
) -> ClosedLoopRun:
    out_dir.mkdir(parents=True, exist_ok=True)
    prefix = out_dir / f"{target.slug}-u{users}"
    record, log = prefix.with_suffix(".requests.json"), prefix.with_suffix(".log")
    record.unlink(missing_ok=True)
    # -r 100: every vehicle on the road at once, so the whole run is at `users` concurrency
    cmd = [sys.executable, "-m", "locust", "-f", str(LOCUSTFILE), "--headless", "-u", str(users),
           "-r", "100", "-t", f"{duration_s:g}s", "--host", url, "--csv", str(prefix), "--only-summary",
           "--exit-code-on-error", "0", "--stop-timeout", "0", "--model", target.model,
           "--mode", str(target.mode), "--frames-dir", str(frames_dir)]  # fmt: skip
    env = os.environ | {
        "DIMA_LOADTEST_RECORD": str(record),
        "DIMA_LOADTEST_RUN": run_id,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
    }
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=REPO)
        deadline = time.monotonic() + duration_s + _STARTUP_S
        desc, fmt = f"{target.label} closed loop {users} user(s)", "{desc}: {bar} {n:.0f}/{total:.0f} s"
        with tqdm(total=round(duration_s), desc=desc, bar_format=fmt, leave=False) as bar:
            t0 = time.monotonic()
            while proc.poll() is None:
                if time.monotonic() > deadline:
                    proc.kill()
                    proc.wait()
                    raise RuntimeError(f"locust did not finish in {duration_s + _STARTUP_S:.0f} s; see {log}")
                bar.n = min(bar.total, round(time.monotonic() - t0))
                bar.refresh()
                time.sleep(0.25)
    text = log.read_text()
    if proc.returncode != 0 or not record.is_file():
        raise RuntimeError(f"locust failed (exit {proc.returncode}); see {log}:\n{text[-1500:]}")
    data = json.loads(record.read_text())
    rows = data["requests"]
    start = data["start"] if data["start"] is not None else min((r[0] for r in rows), default=0.0)
    end = data["stop"] if data["stop"] is not None else max((r[0] + r[1] for r in rows), default=start)
    # a request answered while Locust was already stopping is outside the run's window: rates and
    # percentiles are of the requests completed during the run
    rows = [r for r in rows if r[0] + r[1] <= end]
    saturated = "CPU usage above 90%" in text
    return ClosedLoopRun(start, end, rows, data["locust"], data["cpu_s"], saturated, log)
