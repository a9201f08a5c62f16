"""One run's requests -> the numbers the report shows (same code for closed and open loop).

A row is ``[t, latency_s, status, k, used_previous_frame, batch_size, server_total_ms, (send_lag_s)]``:
``t`` is when the request was sent (closed loop) or due (open loop), monotonic seconds.
Latency percentiles are over successful plans only; failures are counted by status code beside
them (a fast 503 would otherwise flatter the percentiles).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from loadtest.openloop import NO_CONNECTION, NOT_FINISHED

_STATUS_NAMES = {NO_CONNECTION: "connection", NOT_FINISHED: "unfinished"}


def status_name(status: int) -> str:
    return _STATUS_NAMES.get(status, str(status))


def _pcts(values_ms: list[float]) -> dict | None:
    if not values_ms:
        return None
    a = np.asarray(values_ms, float)
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {
        "p50": float(p50),
        "p90": float(p90),
        "p99": float(p99),
        "max": float(a.max()),
        "mean": float(a.mean()),
    }


def summarize(rows: list[list], window_s: float, offered_rps: float | None = None) -> dict:
    """offered: requests sent (closed loop) or scheduled (open loop) per second; achieved: answers
    per second; fps: successful plans per second, all over the run's window."""
    window_s = max(window_s, 1e-9)
    ok = [r for r in rows if r[2] == 200]
    answered = [r for r in rows if r[2] > 0]
    errors = Counter(status_name(r[2]) for r in rows if r[2] != 200)
    later = [r for r in ok if r[3]]  # keyframes after a lap's first: the stream's previous BEV exists
    first = [r for r in ok if r[3] == 0]
    batches = [r[5] for r in ok if r[5] is not None]
    out = {
        "requests": len(rows),
        "ok": len(ok),
        "window_s": window_s,
        "offered_rps": offered_rps if offered_rps is not None else len(rows) / window_s,
        "achieved_rps": len(answered) / window_s,
        "fps": len(ok) / window_s,
        "latency_ms": _pcts([r[1] * 1e3 for r in ok]),
        "server_total_ms": _pcts([r[6] for r in ok if r[6] is not None]),
        "errors": dict(sorted(errors.items())),
        "client_mean_batch": float(np.mean(batches)) if batches else None,
        "prev_fused": sum(bool(r[4]) for r in later) / len(later) if later else None,
        "prev_fused_on_first": sum(bool(r[4]) for r in first),
    }
    lags = [r[7] * 1e3 for r in rows if len(r) > 7 and r[7] is not None]
    if lags:
        out["send_lag_ms"] = _pcts(lags)
    return out
