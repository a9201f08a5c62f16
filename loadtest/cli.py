"""Command line of ``python -m loadtest compare``: parsing and checking the flags, nothing run."""

from __future__ import annotations

import argparse
import ipaddress
import re
from pathlib import Path
from urllib.parse import urlsplit

from loadtest import ask, capacity, fleet, fuzz, overload, soak
from loadtest.frames import add_frames_args
from loadtest.targets import Target, targets

SMOKE = {"users": [1, 2], "duration": 2.0, "open_duration": 2.0, "warmup": 2}
DEFAULTS = {"users": [1, 2, 4, 8], "duration": 30.0, "warmup": 5}
MAX_DURATION_S = 3600.0


def duration(text: str) -> float:
    """'30s', '2m', '500ms' or plain seconds -> seconds."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*(ms|s|m)?\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(f"duration must look like 30s, 2m or 500ms, got {text!r}")
    seconds = float(m[1]) * {"ms": 1e-3, "s": 1.0, "m": 60.0, None: 1.0}[m[2]]
    if not 0 < seconds <= MAX_DURATION_S:
        raise argparse.ArgumentTypeError(f"duration must be above 0 and at most {MAX_DURATION_S:.0f} s")
    return seconds


def users(text: str) -> list[int]:
    try:
        levels = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--users takes comma-separated counts like 1,2,4,8, got {text!r}"
        ) from None
    if not levels or any(not 1 <= n <= 1000 for n in levels):
        raise argparse.ArgumentTypeError(f"user counts must be between 1 and 1000, got {text!r}")
    return levels


def frame_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"frame size must look like 900x1600 (HxW), got {text!r}") from None
    if not (16 <= h <= 2160 and 16 <= w <= 3840):
        raise argparse.ArgumentTypeError(f"frame size {h}x{w} out of range (16..2160 x 16..3840)")
    return h, w


def positive(kind):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be above 0, got {text!r}")
        return v

    return parse


def is_loopback(url: str) -> bool:
    host = urlsplit(url).hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m loadtest", description="Load tests of the /plan service.")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser(
        "compare",
        help="closed- and open-loop load on each model, then a report",
        description="Starts dima-serve (unless --url), warms up, then per model: a Locust "
        "concurrency sweep and an open-loop constant-rate run; writes DIR/report.md.",
    )
    c.add_argument(
        "--models",
        type=targets,
        default=[Target("tiny"), Target("base")],
        help="comma-separated (default tiny,base); NAME:dual is NAME in /plan's dual mode",
    )
    c.add_argument("--users", type=users, help="closed-loop levels (default 1,2,4,8; smoke 1,2)")
    c.add_argument("--duration", type=duration, help="per closed-loop level (default 30s; smoke 2s)")
    c.add_argument("--open-duration", type=duration, help="open-loop run (default: --duration)")
    c.add_argument(
        "--rate", type=positive(float), help="open-loop req/s (default 70%% of the best closed loop)"
    )
    c.add_argument("--vehicles", type=positive(int), default=4, help="streams the open loop spreads over")
    c.add_argument("--max-in-flight", type=positive(int), default=64, help="open-loop connections at most")
    c.add_argument("--max-requests", type=positive(int), default=100_000, help="open-loop requests at most")
    c.add_argument("--warmup", type=positive(int), help="sequential requests per model first (default 5)")
    c.add_argument("--url", help="an already running service (loopback only); default: start one")
    c.add_argument("--allow-remote", action="store_true", help="let --url name a host that is not loopback")
    c.add_argument("--model-dir", type=Path, default=Path("artifacts"), help="for the service started here")
    c.add_argument("--threads", type=positive(int), default=2, help="ONNX Runtime threads of that service")
    c.add_argument(
        "--frames",
        choices=["camera", "model"],
        default="camera",
        help="camera: 1600x900 JPEGs; model: PNGs at the model's input size",
    )
    add_frames_args(c)
    c.add_argument("--split", choices=["train", "val"], default="val")
    c.add_argument("--scene", type=int, default=0, help="world scene whose keyframes are sent")
    c.add_argument("--out", type=Path, required=True, help="report folder")
    c.add_argument("--smoke", action="store_true", help="a few seconds in all, for tests")
    c.add_argument("--ask", action="store_true", help="also serve the MLLM and run loadtest ask's three "
                   "runs after the planners (ask.md beside report.md)")  # fmt: skip
    c.add_argument("--ask-model", default="mllm_tiny", help="the MLLM's folder, with --ask")
    c.add_argument("--ask-rate", type=positive(float), default=1.0, help="/ask questions per second")
    c.add_argument("--ask-tokens", type=positive(int), default=32, help="max_new_tokens of each question")
    c.add_argument("--ask-plan-rate", type=positive(float), default=6.0, help="/plan req/s of the mixed run")
    fuzz.add_parser(sub)
    overload.add_parser(sub)
    soak.add_parser(sub)
    ask.add_parser(sub)
    capacity.add_parser(sub)
    fleet.add_parser(sub)
    return p


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = parser()
    args = p.parse_args(argv)
    if args.cmd != "compare":
        return args
    for key, value in (SMOKE if args.smoke else DEFAULTS).items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    if args.open_duration is None:
        args.open_duration = args.duration
    if args.url is not None:
        args.url = args.url.rstrip("/")
        if urlsplit(args.url).scheme not in ("http", "https") or not urlsplit(args.url).hostname:
            p.error(f"--url must look like http://127.0.0.1:8000, got {args.url!r}")
        if not args.allow_remote and not is_loopback(args.url):
            p.error(
                f"--url {args.url} is not a loopback address; load tests stay on this machine "
                "unless --allow-remote is given"
            )
    return args
