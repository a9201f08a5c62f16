"""Training curves of run folders side by side: ``python -m model.curves --run control=runs/tiny_control
--run dima=runs/dima_tiny [--key plan_l1 --key loss] [--window 50] --out curves.png``.

Each run folder holds the ``metrics.jsonl`` its trainer writes (``model.train``, ``train_dima``,
``train_mllm``, ``train_motion``: one JSON line per logged step). A stage-2 run and its control
train on the same batches in the same order, so their training losses pair up step by step; the
picture shows each key's trailing mean over ``--window`` logged steps, one panel per key, and the
legend gives each run's mean over its last window. A key a run does not log (the control has no
``distill``) is left out of that run's panel.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def read_log(run: Path) -> dict[int, dict]:
    """{step: record} of a run's ``metrics.jsonl``; a step logged twice (the steps after the last
    checkpoint of a run that was stopped and resumed) keeps its later record, the one that stands."""
    path = run / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"no training log at {path}")
    records = {}
    for line in path.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            records[int(record["step"])] = record
    return dict(sorted(records.items()))


def trailing_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of each value and the ``window - 1`` before it (fewer at the start): [N] -> [N]."""
    sums = np.cumsum(np.concatenate([[0.0], values]))
    ends = np.arange(1, len(values) + 1)
    starts = np.maximum(ends - window, 0)
    return (sums[ends] - sums[starts]) / (ends - starts)


def series(log: dict[int, dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of one key over the records that log it."""
    steps = [step for step, r in log.items() if r.get(key) is not None]
    return np.asarray(steps, dtype=int), np.asarray([float(log[s][key]) for s in steps], dtype=float)


def draw(logs: dict[str, dict[int, dict]], keys: list[str], window: int, out: Path) -> None:
    """One panel per key, one line per run that logs it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(keys), 1, figsize=(9, 3.2 * len(keys)), dpi=110, squeeze=False, sharex=True)
    for ax, key in zip(axes[:, 0], keys, strict=True):
        for name, log in logs.items():
            steps, values = series(log, key)
            if len(steps):
                smooth = trailing_mean(values, window)
                ax.plot(steps, smooth, lw=1.4, label=f"{name}: {smooth[-1]:.3f} at step {steps[-1]}")
        ax.set_ylabel(key)
        ax.grid(alpha=0.25)
        ax.legend(fontsize=8, title=f"mean of the last {window} logged steps", title_fontsize=8)
    axes[-1, 0].set_xlabel("step")
    fig.suptitle("training losses (trailing mean)", fontsize=10)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)


def parse_run(spec: str) -> tuple[str, Path]:
    """``name=folder`` or a folder, named by its last part."""
    name, _, folder = spec.rpartition("=")
    return name or Path(folder).name, Path(folder)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m model.curves", description=__doc__.split("\n")[0])
    p.add_argument("--run", action="append", required=True, help="NAME=FOLDER (or FOLDER), repeated")
    p.add_argument("--key", action="append", help="logged loss to draw, repeated (default: plan_l1 and loss)")
    p.add_argument("--window", type=int, default=50, help="logged steps in each trailing mean")
    p.add_argument("--out", default="curves.png")
    args = p.parse_args(argv)
    if args.window < 1:
        print("--window must be at least 1", file=sys.stderr)
        return 2
    keys = args.key or ["plan_l1", "loss"]
    try:
        logs = {name: read_log(folder) for name, folder in map(parse_run, args.run)}
    except FileNotFoundError as err:
        print(err, file=sys.stderr)
        return 2
    logged = {k for log in logs.values() for r in log.values() for k in r}
    missing = [k for k in keys if k not in logged]
    if missing:
        print(f"no run logs {', '.join(missing)}; they log: {', '.join(sorted(logged))}", file=sys.stderr)
        return 2
    draw(logs, keys, args.window, Path(args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
