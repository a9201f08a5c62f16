"""``python -m loadtest fleet``: real replicas behind a real HAProxy, the same closed loop at one
replica and at the fleet. Both runs answer every frame; the fleet's frames spread over every
replica (their CPU says so); the ratio printed is the two runs' frames per second; bad input exits
2 with why; a pinned replica's every thread stays on its one core. Speed itself is the command's
to print, never asserted here."""

import json
import os
import re
from pathlib import Path

from loadtest.__main__ import main
from loadtest.fleet import replica_cores
from loadtest.server import launch
from tests.loadtest.conftest import FRAME_SIZE

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"
RATIO = re.compile(r"^fleet / one replica: ([\d.]+)x frames per second \(ideal 2x\)$", re.MULTILINE)


def test_fleet_and_one_replica_measured_in_one_run(frame_cache, tmp_path, capsys):
    out = tmp_path / "fleet.json"
    code = main(["fleet", "--replicas", "2", "--streams", "6", "--duration", "3s",
                 "--model-dir", str(ARTIFACTS), "--frame-size", f"{FRAME_SIZE[0]}x{FRAME_SIZE[1]}",
                 "--frames-root", str(frame_cache), "--json", str(out)])  # fmt: skip
    printed = capsys.readouterr().out
    assert code == 0, printed
    figures = json.loads(out.read_text())
    one, fleet = figures["runs"]
    assert (one["target"], fleet["target"]) == ("one replica", "fleet")
    for run in (one, fleet):
        assert run["errors"] == {} and run["fps"] > 0 and run["p50_ms"] <= run["p99_ms"], run
        assert set(run["cpu_pct"]) == {"load generator", "haproxy", "r1", "r2"}, run
    # the first run goes to r1 alone; the fleet's six streams (new hashes every lap) reach both
    assert one["cpu_pct"]["r1"] > 5 * max(one["cpu_pct"]["r2"], 1.0), one
    assert min(fleet["cpu_pct"]["r1"], fleet["cpu_pct"]["r2"]) > 10, fleet
    assert fleet["cpu_pct"]["haproxy"] > one["cpu_pct"]["haproxy"]  # it carried the second run only
    assert (
        float(RATIO.search(printed)[1]) == round(fleet["fps"] / one["fps"], 2) == round(figures["ratio"], 2)
    )
    assert "| one replica |" in printed and "| fleet |" in printed


def test_bad_input_exits_2_with_why(capsys):
    assert main(["fleet", "--model", "nope", "--model-dir", str(ARTIFACTS)]) == 2
    assert "no model 'nope'" in capsys.readouterr().err
    assert main(["fleet", "--replicas", "3", "--streams", "2", "--model-dir", str(ARTIFACTS)]) == 2
    assert "--streams 2 cannot load 3 replicas" in capsys.readouterr().err


def test_without_haproxy_it_says_what_to_install(monkeypatch, capsys):
    monkeypatch.setattr("loadtest.haproxy.find", lambda name: None)
    assert main(["fleet", "--model-dir", str(ARTIFACTS)]) == 2
    assert "apt-get install -y --no-install-recommends haproxy" in capsys.readouterr().err


def test_pinned_replicas_get_one_core_each_round_robin():
    usable = sorted(os.sched_getaffinity(0))
    pinned = replica_cores(len(usable) + 1, pin=True)
    assert [min(c) for c in pinned.values()] == [*usable, usable[0]]  # one apiece, then around again
    assert all(len(c) == 1 for c in pinned.values())
    assert replica_cores(2, pin=False) == {"r1": None, "r2": None}


def test_a_pinned_replica_runs_every_thread_on_its_core():
    core = max(os.sched_getaffinity(0))
    proc, _ = launch(ARTIFACTS, ["tiny"], 2, extra=["--warmup_runs", "1"], cpus={core})
    try:  # ready: its ONNX Runtime and decode threads are running
        tasks = list(Path(f"/proc/{proc.pid}/task").iterdir())
        allowed = {(t / "status").read_text().split("Cpus_allowed_list:")[1].split()[0] for t in tasks}
        assert len(tasks) > 3 and allowed == {str(core)}, (len(tasks), allowed)
    finally:
        proc.terminate()
        proc.wait(15)
