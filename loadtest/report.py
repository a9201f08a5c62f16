"""The comparison's outputs: report.md, latency.png, timeline.png, results.json, requests.csv.

Plots use matplotlib's object API (``Figure`` renders with Agg), so no global backend or pyplot
state is touched by importing or calling this module.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

PAPER_MS = {"tiny": 59.5, "base": 224.3}  # DiMA paper, planner latency per frame
PAPER_RATIO = PAPER_MS["base"] / PAPER_MS["tiny"]
PAPER_DUAL = 4.8  # DiMA paper: dual mode's latency over the vision planner's
DUAL_BAR = 2.0  # what dual may cost here, in the same ratio


def fmt(v, digits: int = 1) -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def run_label(run: dict) -> str:
    return f"{run['users']} user(s)" if run["kind"] == "closed" else f"open {run['offered_rps']:.2f}/s"


def _one_user(models: dict, name: str) -> dict | None:
    runs = models.get(name, {}).get("runs", [])
    return next((r for r in runs if r["kind"] == "closed" and r["users"] == 1), None)


def _one_user_p50(models: dict, name: str) -> float | None:
    run = _one_user(models, name)
    return run["latency_ms"]["p50"] if run and run["latency_ms"] else None


def _one_user_inference(models: dict, name: str) -> float | None:
    run = _one_user(models, name)
    return run["server"]["inference_ms"] if run else None


def _best_fps(models: dict, name: str) -> float | None:
    runs = models.get(name, {}).get("runs", [])
    return max((r["fps"] for r in runs if r["kind"] == "closed"), default=None)


def dual_costs(models: dict) -> dict[str, dict]:
    """For each model measured in both modes (``NAME`` and ``NAME:dual``): dual's p50 at one user
    over its vision p50, the same of the server's inference alone (decoding and HTTP cost both
    modes alike), and each mode's best closed-loop throughput."""
    costs = {}
    for label, m in models.items():
        vision = m.get("model", label)
        if m.get("mode") != "dual" or vision not in models:
            continue
        v50, d50 = _one_user_p50(models, vision), _one_user_p50(models, label)
        vf, df = _best_fps(models, vision), _best_fps(models, label)
        vi, di = _one_user_inference(models, vision), _one_user_inference(models, label)
        costs[vision] = {
            "vision_p50_1user_ms": v50,
            "dual_p50_1user_ms": d50,
            "dual_over_vision_p50": d50 / v50 if d50 and v50 else None,
            "vision_inference_1user_ms": vi,
            "dual_inference_1user_ms": di,
            "dual_over_vision_inference": di / vi if di and vi else None,
            "vision_best_fps": vf,
            "dual_best_fps": df,
        }
    return costs


def comparison(models: dict) -> dict:
    """Base/Tiny p50 at one user (beside the paper's ratio), Tiny/Base best throughput, and what
    dual mode costs each model measured in both modes."""
    t50, b50 = _one_user_p50(models, "tiny"), _one_user_p50(models, "base")
    tf, bf = _best_fps(models, "tiny"), _best_fps(models, "base")
    return {
        "tiny_p50_1user_ms": t50,
        "base_p50_1user_ms": b50,
        "base_over_tiny_p50": b50 / t50 if t50 and b50 else None,
        "paper_base_over_tiny": PAPER_RATIO,
        "tiny_best_fps": tf,
        "base_best_fps": bf,
        "tiny_over_base_fps": tf / bf if tf and bf else None,
        "dual": dual_costs(models),
    }


def _dual_lines(costs: dict) -> list[str]:
    lines = []
    for name, c in costs.items():
        if c["dual_over_vision_p50"] is None:
            continue
        lines.append(
            f"Dual mode of {name}: {c['dual_p50_1user_ms']:.1f} ms (p50, one vehicle) against its vision "
            f"planner's {c['vision_p50_1user_ms']:.1f} ms, dual/vision = {c['dual_over_vision_p50']:.2f} "
            f"(at most {DUAL_BAR:g} is the aim; the paper's dual costs {PAPER_DUAL:g}x); best throughput "
            f"{c['dual_best_fps']:.1f} against {c['vision_best_fps']:.1f} frames/s."
        )
        if c["dual_over_vision_inference"] is not None:
            lines[-1] += (
                f" The server's inference alone (one vehicle): {c['dual_inference_1user_ms']:.1f} against "
                f"{c['vision_inference_1user_ms']:.1f} ms, {c['dual_over_vision_inference']:.2f}x; decoding "
                "the frames and HTTP cost both modes alike."
            )
    return lines


def _paragraph(c: dict, results: dict) -> str:
    if not {"tiny", "base"} & set(results["models"]):
        return "Neither Tiny nor Base was measured, so there is no ratio to set beside the paper's."
    if c["base_over_tiny_p50"] is None:
        return (
            "Tiny and Base were not both measured, so there is no ratio to set beside the paper's "
            f"{PAPER_MS['base']}/{PAPER_MS['tiny']} ms = {PAPER_RATIO:.2f}."
        )
    text = (
        f"At one vehicle, Base answers in {c['base_p50_1user_ms']:.1f} ms (p50) against Tiny's "
        f"{c['tiny_p50_1user_ms']:.1f} ms: Base/Tiny = {c['base_over_tiny_p50']:.2f}, beside the paper's "
        f"{PAPER_MS['base']}/{PAPER_MS['tiny']} ms = {PAPER_RATIO:.2f} (the paper times the planners "
        "alone on its own hardware; here each figure also holds HTTP, decoding the six frames and the "
        "queue, which cost both models alike and so pull the ratio towards 1). At their best closed-loop "
        f"level Tiny plans {c['tiny_best_fps']:.1f} frames/s and Base {c['base_best_fps']:.1f}: "
        f"Tiny/Base throughput = {c['tiny_over_base_fps']:.2f}."
    )
    runs = [r for m in results["models"].values() for r in m["runs"]]
    if any(r.get("client_saturated") or (r["cpu"]["machine_busy_pct"] or 0) > 90 for r in runs):
        text += (
            " Caution: in some runs the machine's CPUs were over 90 % busy or Locust warned of its own "
            "CPU; the client then shares the cores with the server and the figures understate the server."
        )
    return text


def _settings_lines(results: dict) -> list[str]:
    m, srv, a = results["machine"], results["server"], results["args"]
    pk = m["packages"]
    lines = [
        f"- Machine: {m['cpus']} CPUs ({m['cpus_usable']} usable), {m['cpu_model']}; load average "
        f"{fmt(m['load_avg_1m_at_start'], 2)} at start; {m['platform']}",
        f"- Python {m['python']}, onnxruntime {pk['onnxruntime']}, locust {pk['locust']}, fastapi "
        f"{pk['fastapi']}, uvicorn {pk['uvicorn']}, httpx {pk['httpx']}",
    ]
    if srv["settings"]:
        s = srv["settings"]
        lines.append(
            f"- Server: started by the load test at {srv['url']}: ONNX Runtime {s['ort_threads']} "
            f"intra-op thread(s) per model, micro-batches of at most {s['max_batch']} waiting at most "
            f"{s['max_batch_delay_ms']:g} ms, queue {s['queue_size']} per model, deadline "
            f"{s['deadline_ms']:g} ms"
        )
    else:
        lines.append(
            f"- Server: {srv['url']}, started elsewhere (its thread and batching settings are its own)"
        )
    lines.append(
        f"- Frames: {a['frames_desc']}; every vehicle walks the scene's keyframes in order under "
        "its own stream_id (a new one per lap)"
    )
    lines.append(
        f"- Closed loop: Locust, N users sending back to back, {a['duration_s']:g} s per level. Open "
        f"loop: a constant arrival rate for {a['open_duration_s']:g} s over {a['vehicles']} vehicles, "
        f"at most {a['max_in_flight']} in flight, latency counted from each request's scheduled "
        "send time (no coordinated omission)"
    )
    return lines


def _table(results: dict) -> list[str]:
    head = (
        "| model | load | offered req/s | achieved req/s | FPS | p50 ms | p90 ms | p99 ms | max ms | errors "
        "| server decode / queue / inference ms | batch | prev BEV fused | client CPU % | server CPU % "
        "| machine busy % |"
    )
    lines = [head, "|" + "---|" * 2 + "---:|" * 14]
    for name, m in results["models"].items():
        for r in m["runs"]:
            lat, s, cpu = r["latency_ms"] or {}, r["server"], r["cpu"]
            errors = ", ".join(f"{k}: {v}" for k, v in r["errors"].items()) or "0"
            sat = " (Locust CPU > 90 %)" if r.get("client_saturated") else ""
            fused = "–" if r["prev_fused"] is None else f"{100 * r['prev_fused']:.0f} %"
            cells = [
                name,
                run_label(r),
                fmt(r["offered_rps"], 2),
                fmt(r["achieved_rps"], 2),
                fmt(r["fps"], 2),
            ]
            cells += [fmt(lat.get(q)) for q in ("p50", "p90", "p99", "max")]
            cells += [errors, " / ".join(fmt(s[k]) for k in ("decode_ms", "queue_ms", "inference_ms"))]
            cells += [fmt(s["mean_batch"], 2), fused, fmt(cpu["client_cpu_pct"], 0) + sat]
            cells += [fmt(cpu["server_cpu_pct"], 0), fmt(cpu["machine_busy_pct"], 0)]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def write_markdown(out: Path, results: dict) -> None:
    title = " vs ".join(results["models"]) or "no models"
    lines = [
        f"# DiMA-serve under load: {title}",
        "",
        f"Run {results['created']} with `{results['command']}`.",
    ]
    if results["args"]["smoke"]:
        lines.append("\n**Smoke run**: seconds per level, so the figures only show that the tool works.")
    lines += [
        "",
        "## Setup",
        "",
        *_settings_lines(results),
        "",
        "## Results",
        "",
        *_table(results),
        "",
        "Latency is client-side, successful plans only; errors are counted by status code (connection: no "
        "HTTP answer; unfinished: no answer by the end of the run). The server columns are the means "
        "of the `/metrics` histogram deltas over the run; batch is requests per inference call; "
        "prev BEV fused is the share of a lap's later keyframes that the server planned with the "
        "stream's previous frame. CPU is in % of one core: client is the load generator (Locust "
        "or the open-loop generator), machine busy is all cores (of 100 %).",
        "",
        "## Comparison",
        "",
        _paragraph(results["comparison"], results),
        "",
        *(line + "\n" for line in _dual_lines(results["comparison"]["dual"])),
        "![latency against throughput](latency.png)",
        "",
        "![latency over time](timeline.png)",
        "",
    ]
    (out / "report.md").write_text("\n".join(lines))


def plot_latency(out: Path, results: dict) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5), tight_layout=True)
    ax = fig.add_subplot()
    for i, (name, m) in enumerate(results["models"].items()):
        color = f"C{i % 10}"  # matplotlib's default cycle: one colour per target
        closed = [r for r in m["runs"] if r["kind"] == "closed" and r["latency_ms"]]
        fps = [r["fps"] for r in closed]
        ax.plot(fps, [r["latency_ms"]["p50"] for r in closed], "o-", color=color, label=f"{name} p50")
        ax.plot(
            fps, [r["latency_ms"]["p99"] for r in closed], "s--", color=color, alpha=0.7, label=f"{name} p99"
        )
        for r in closed:
            ax.annotate(
                f"{r['users']}u",
                (r["fps"], r["latency_ms"]["p50"]),
                textcoords="offset points",
                xytext=(4, -10),
                fontsize=7,
                color=color,
            )
        for r in (r for r in m["runs"] if r["kind"] == "open" and r["latency_ms"]):
            ax.plot(
                [r["fps"]] * 2,
                [r["latency_ms"]["p50"], r["latency_ms"]["p99"]],
                "*:",
                color=color,
                ms=10,
                label=f"{name} open loop p50/p99",
            )
    ax.set_xlabel("achieved throughput (successful plans/s)")
    ax.set_ylabel("latency (ms)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("POST /plan latency against throughput (closed loop: 1..N users)")
    fig.savefig(out / "latency.png", dpi=120)


def plot_timeline(out: Path, results: dict, samples: dict) -> None:
    from matplotlib.figure import Figure

    names = list(results["models"]) or ["none"]
    fig = Figure(figsize=(9, 2.6 * len(names)), tight_layout=True)
    axes = fig.subplots(len(names), 1, squeeze=False)[:, 0]
    for ax, name in zip(axes, names, strict=True):
        runs = results["models"].get(name, {}).get("runs", [])
        t0 = min((r["start"] for r in runs), default=0.0)
        for r in runs:
            rows = [x for x in samples[name, run_label(r)] if x[2] == 200]
            ax.scatter([x[0] + x[1] - t0 for x in rows], [x[1] * 1e3 for x in rows], s=4, label=run_label(r))
            ax.axvspan(r["start"] - t0, r["end"] - t0, alpha=0.06, color="grey")
        ax.set_yscale("log")
        ax.set_ylabel(f"{name} latency (ms)")
        ax.grid(True, alpha=0.3)
        if runs:
            ax.legend(fontsize=7, markerscale=2, ncol=min(len(runs), 6))
    axes[-1].set_xlabel("time since the model's first run (s), at each answer")
    fig.savefig(out / "timeline.png", dpi=120)


def write_requests(out: Path, results: dict, samples: dict) -> None:
    with (out / "requests.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "model",
                "run",
                "t_s",
                "latency_ms",
                "status",
                "keyframe",
                "used_previous_frame",
                "batch_size",
                "server_total_ms",
                "send_lag_ms",
            ]
        )
        for name, m in results["models"].items():
            t0 = min((r["start"] for r in m["runs"]), default=0.0)
            for r in m["runs"]:
                for x in samples[name, run_label(r)]:
                    lag = x[7] * 1e3 if len(x) > 7 and x[7] is not None else ""
                    w.writerow(
                        [
                            name,
                            run_label(r),
                            f"{x[0] - t0:.4f}",
                            f"{x[1] * 1e3:.3f}",
                            x[2],
                            x[3],
                            x[4],
                            x[5],
                            x[6],
                            lag,
                        ]
                    )


def write_all(out: Path, results: dict, samples: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    results["comparison"] = comparison(results["models"])
    (out / "results.json").write_text(json.dumps(results, indent=1))
    write_requests(out, results, samples)
    plot_latency(out, results)
    plot_timeline(out, results, samples)
    write_markdown(out, results)
