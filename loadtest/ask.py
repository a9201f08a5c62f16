"""``python -m loadtest ask [--duration 30s] [--ask-rate 1] [--plan-rate 6] [--tokens 32] [--out DIR]``:
what /ask serves, and what it costs /plan, against a dima-serve started here with ``--ask true``.

Three open-loop runs on real camera JPEGs, one after the other: **ask** (streamed /ask questions
at ``--ask-rate``: time to first token as the client sees it, from each request's due time;
tokens/s after it; the whole answer), **plan alone** (/plan at ``--plan-rate``, vehicles sending
their keyframes in order), and **mixed** (the same /plan schedule with the /ask load beside it).
The report sets /plan's p50 and p99 alone beside mixed. Writes DIR/ask.json, ask.md and ask.png.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import httpx
import numpy as np

from loadtest.frames import Bodies, add_frames_args, chosen_frames, load_keyframes
from loadtest.openloop import NO_CONNECTION, open_loop, schedule
from loadtest.server import launch
from loadtest.stats import summarize

QUESTIONS = (
    "What are the important objects in the current scene?",
    "What should the ego vehicle do next?",
    "Is the ego vehicle moving?",
)


def add_parser(sub) -> None:
    from loadtest.cli import duration  # the CLI's own parsers; cli imports this module

    s = sub.add_parser("ask", help="/ask's time to first token and tokens/s, and what it costs /plan",
                       description=__doc__)  # fmt: skip
    s.add_argument("--duration", type=duration, default=30.0, help="seconds per run, e.g. 30s, 2m")
    s.add_argument("--ask-rate", type=float, default=1.0, help="/ask questions per second")
    s.add_argument("--plan-rate", type=float, default=6.0, help="/plan frames per second")
    s.add_argument("--tokens", type=int, default=32, help="max_new_tokens of each question")
    s.add_argument("--vehicles", type=int, default=2)
    s.add_argument("--threads", type=int, default=1, help="ONNX Runtime threads of each planner session")
    s.add_argument("--model-dir", type=Path, default=Path("artifacts"))
    s.add_argument("--ask-model", default="mllm_tiny", help="the MLLM's folder under --model-dir")
    s.add_argument("--out", type=Path, default=Path("runs/ask"))
    add_frames_args(s)


def ask_body(bodies: Bodies, i: int, tokens: int) -> bytes:
    """A multipart /ask request: the keyframe's six camera JPEGs and a streamed question."""
    meta = {"question": QUESTIONS[i % len(QUESTIONS)], "max_new_tokens": tokens, "stream": True}
    return bodies.body(i % len(bodies), "", meta=meta)


async def ask_loop(url: str, bodies: Bodies, rate: float, duration_s: float, tokens: int) -> list[dict]:
    """Streamed questions on an open-loop schedule: per question its status, and from its due
    time the first token, the last event and the token count (from the final usage)."""
    out: list[dict] = []
    headers = {"content-type": bodies.content_type}
    async with httpx.AsyncClient(base_url=url, timeout=60, trust_env=False) as client:

        async def one(i: int, due: float) -> None:
            row = {"due": due, "status": NO_CONNECTION, "ttft_s": None, "total_s": None, "tokens": 0}
            try:
                body = ask_body(bodies, i, tokens)
                async with client.stream("POST", "/ask", content=body, headers=headers) as r:
                    row["status"] = r.status_code
                    async for line in r.aiter_lines():
                        if line.startswith("event: token") and row["ttft_s"] is None:
                            row["ttft_s"] = time.monotonic() - due
                        elif line.startswith("data: {") and '"usage"' in line:
                            done = json.loads(line[6:])
                            row["tokens"] = done["usage"]["completion_tokens"]
                            row["server_tokens_s"] = done["timing"]["tokens_per_s"]
                row["total_s"] = time.monotonic() - due
            except httpx.TransportError:
                pass
            out.append(row)

        t0 = time.monotonic() + 0.05
        tasks = []
        for i, offset in enumerate(schedule(rate, duration_s, 100_000)):
            await asyncio.sleep(max(0.0, t0 + offset - time.monotonic()))
            tasks.append(asyncio.create_task(one(i, t0 + offset)))
        await asyncio.gather(*tasks)
    return out


def plan_make(bodies: Bodies, vehicles: int, tag: str):
    headers = {"content-type": bodies.content_type}

    def make(i: int):
        v, n = i % vehicles, i // vehicles
        k = n % len(bodies)
        return "/plan?model=tiny", bodies.body(k, f"{tag}-v{v}-lap{n // len(bodies)}"), headers, k

    return make


def ask_summary(rows: list[dict], duration_s: float) -> dict:
    ok = [r for r in rows if r["status"] == 200 and r["total_s"] is not None]
    codes: dict[str, int] = {}
    for r in rows:
        codes[str(r["status"])] = codes.get(str(r["status"]), 0) + 1

    def pct(values: list[float]) -> dict | None:
        if not values:
            return None
        p50, p99 = np.percentile(values, [50, 99])
        return {"p50": float(p50), "p99": float(p99)}

    rates = [(r["tokens"] - 1) / (r["total_s"] - r["ttft_s"]) for r in ok
             if r["ttft_s"] is not None and r["tokens"] > 1 and r["total_s"] > r["ttft_s"]]  # fmt: skip
    return {
        "requests": len(rows), "answered_per_s": len(ok) / duration_s, "codes": codes,
        "ttft_ms": pct([r["ttft_s"] * 1e3 for r in ok if r["ttft_s"] is not None]),
        "total_ms": pct([r["total_s"] * 1e3 for r in ok]),
        "tokens_per_s": pct(rates), "mean_tokens": float(np.mean([r["tokens"] for r in ok])) if ok else None,
        "server_tokens_per_s": pct([r["server_tokens_s"] for r in ok if r.get("server_tokens_s")]),
    }  # fmt: skip


async def mixed(url: str, bodies: Bodies, args) -> tuple:
    """/plan's open loop with the /ask load beside it, both on schedule -> (/plan's run, /ask's rows)."""
    plan = open_loop(url, plan_make(bodies, args.vehicles, "mixed"), args.plan_rate, args.duration)
    asks = ask_loop(url, bodies, args.ask_rate, args.duration, args.tokens)
    return await asyncio.gather(plan, asks)


def picture(path: Path, alone: list, mixed_rows: list, ttfts: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for rows, label in ((alone, "/plan alone"), (mixed_rows, "/plan beside /ask")):
        lat = np.sort([r[1] * 1e3 for r in rows if r[2] == 200])
        if len(lat):
            a.plot(lat, np.arange(1, len(lat) + 1) / len(lat), label=label)
    a.set(xlabel="/plan latency from due time (ms)", ylabel="share of requests", xscale="log")
    a.legend()
    if ttfts:
        b.hist(ttfts, bins=30)
    b.set(xlabel="/ask time to first token from due time (ms)", ylabel="questions")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _f(d: dict | None, k: str) -> str:
    return "n/a" if not d else f"{d[k]:.0f}"


def _ask_row(label: str, a: dict) -> str:
    ttft, total = a["ttft_ms"], a["total_ms"]
    return (f"| {label} | {_f(ttft, 'p50')} / {_f(ttft, 'p99')} | {_f(a['tokens_per_s'], 'p50')} | "
            f"{_f(total, 'p50')} / {_f(total, 'p99')} | {a['codes']} |")  # fmt: skip


def _plan_row(label: str, p: dict) -> str:
    lat = p["latency_ms"]
    return f"| {label} | {_f(lat, 'p50')} | {_f(lat, 'p99')} | {p['fps']:.2f} | {p['errors']} |"


def report(res: dict) -> str:
    a = res["args"]
    lines = [
        "# /ask under load, and what it costs /plan", "", f"`{res['command']}`", "",
        f"{a['tokens']}-token streamed questions at {a['ask_rate']:g} /s; /plan at {a['plan_rate']:g} /s; "
        f"{a['duration']:g} s per run; real camera JPEGs; latencies from each request's due time.", "",
        "| run | first token p50 / p99 (ms) | tokens/s after it (p50) | answer p50 / p99 (ms) | codes |",
        "|---|---:|---:|---:|---|",
        _ask_row("/ask alone", res["ask"]), _ask_row("/ask beside /plan", res["mixed_ask"]), "",
        "| /plan | p50 (ms) | p99 (ms) | plans/s | errors |", "|---|---:|---:|---:|---|",
        _plan_row("alone", res["plan_alone"]), _plan_row("beside /ask", res["plan_mixed"]),
    ]  # fmt: skip
    alone, mix = res["plan_alone"]["latency_ms"], res["plan_mixed"]["latency_ms"]
    if alone and mix:
        lines += ["", f"/ask costs /plan {mix['p50'] / alone['p50']:.2f}x its p50 and "
                  f"{mix['p99'] / alone['p99']:.2f}x its p99 (they share the cores; /ask has its own "
                  "pool and admission)."]  # fmt: skip
    return "\n".join(lines) + "\n"


def measure(url: str, bodies: Bodies, args, command: str) -> tuple[dict, list, list, list[float]]:
    """The three runs against a server serving /ask and tiny -> (results, /plan alone's rows,
    /plan mixed's rows, first-token times in ms of the /ask-alone run)."""
    from tqdm import tqdm

    with tqdm(total=3, desc="ask, plan alone, mixed", unit="run") as bar:
        asyncio.run(ask_loop(url, bodies, 1.0, 3.0, args.tokens))  # warm-up
        ask_rows = asyncio.run(ask_loop(url, bodies, args.ask_rate, args.duration, args.tokens))
        bar.update()
        alone = asyncio.run(open_loop(url, plan_make(bodies, args.vehicles, "alone"), args.plan_rate,
                                      args.duration))  # fmt: skip
        bar.update()
        plan_mixed, mixed_ask = asyncio.run(mixed(url, bodies, args))
        bar.update()
    res = {
        "command": command,
        "args": {k: getattr(args, k) for k in ("duration", "ask_rate", "plan_rate", "tokens", "vehicles")},
        "ask": ask_summary(ask_rows, args.duration),
        "plan_alone": summarize(alone.rows, args.duration, args.plan_rate),
        "plan_mixed": summarize(plan_mixed.rows, args.duration, args.plan_rate),
        "mixed_ask": ask_summary(mixed_ask, args.duration),
    }
    return res, alone.rows, plan_mixed.rows, [r["ttft_s"] * 1e3 for r in ask_rows if r["ttft_s"]]


def write(out: Path, res: dict, alone: list, plan_mixed: list, ttfts: list[float]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "ask.json").write_text(json.dumps(res, indent=1) + "\n")
    (out / "ask.md").write_text(report(res))
    picture(out / "ask.png", alone, plan_mixed, ttfts)


def check(args) -> str | None:
    if args.ask_rate <= 0 or args.plan_rate <= 0 or not 2 <= args.tokens <= 4096:
        return "need positive rates and 2 <= --tokens <= 4096"
    return None


def main(args) -> int:
    import shlex
    import sys

    if why := check(args):
        print(f"python -m loadtest ask: {why}", file=sys.stderr)
        return 2
    bodies = Bodies(load_keyframes(chosen_frames(args)))
    extra = ["--ask", "true", "--ask_model", args.ask_model]
    proc, url = launch(args.model_dir, ["tiny"], args.threads, extra=extra)
    try:
        res, alone, plan_mixed, ttfts = measure(
            url, bodies, args, "python -m loadtest " + shlex.join(sys.argv[1:])
        )
    finally:
        proc.terminate()
        proc.wait(10)
    write(args.out, res, alone, plan_mixed, ttfts)
    print(report(res) + f"\nwrote {args.out}/ask.json, ask.md, ask.png")
    return 0
