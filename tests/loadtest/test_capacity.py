"""``python -m loadtest capacity`` against a real dima-serve (a subprocess, as an operator would run
it): a row per rate tried whose verdict follows from its p99 and errors, the capacity the highest
rate that passed, the fleet arithmetic printed from it, CPU per request of the server (from its
/metrics) and of the client; an SLO nothing meets exits 1, bad input 2; --pin-client pins."""

import math
import os
import re
from pathlib import Path

import pytest

from loadtest.__main__ import main
from loadtest.server import launch, unused_port
from tests.loadtest.conftest import FRAME_SIZE

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"
SLO_MS = 250  # the shipped Tiny answers these frames in ~45 ms one at a time here: 2 req/s passes

# | rate | requests | achieved | p50 | p99 | server CPU ms/req | client CPU ms/req | errors | verdict |
ROW = re.compile(
    r"^\| +([\d.]+) \| +(\d+) \| +([\d.]+) \| +(\S+) \| +(\S+) \| +(\S+) \| +(\S+) \| (.+?) \| (.+?) \|$",
    re.MULTILINE,
)
AT_CAPACITY = re.compile(
    r"^CPU per request at ([\d.]+) req/s: server ([\d.]+) ms \(busy ([\d.]+) cores\), client ([\d.]+) ms$",
    re.MULTILINE,
)
FLEET = re.compile(
    r"^fleet: (\d+) vehicles x ([\d.]+) Hz = ([\d.]+) req/s; "
    r"per replica ([\d.]+) x ([\d.]+) = ([\d.]+) req/s -> (\d+) replicas$",
    re.MULTILINE,
)


@pytest.fixture(scope="module")
def url():
    # the shipped Tiny: the test repository's random one takes ~130 ms a frame, too close to any SLO
    proc, url = launch(ARTIFACTS, ["tiny"], 1)
    try:
        yield url
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.fixture
def affinity():
    """This process's CPUs, restored afterwards: ``main`` runs in-process and --pin-client pins it."""
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("no sched_getaffinity on this platform")
    before = os.sched_getaffinity(0)
    try:
        yield before
    finally:
        os.sched_setaffinity(0, before)


def capacity(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["capacity", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def frames(frame_cache) -> list[str]:
    return ["--frames-root", str(frame_cache), "--frame-size", f"{FRAME_SIZE[0]}x{FRAME_SIZE[1]}"]


def test_capacity_is_the_highest_passing_rate_and_sizes_the_fleet(url, frame_cache, capsys):
    rc, out, err = capacity(capsys, "--url", url, "--model", "tiny", *frames(frame_cache), "--warmup", "3",
                            "--step-s", "1", "--max-steps", "4", "--start-rate", "2", "--slo-ms", str(SLO_MS),
                            "--vehicles", "37", "--hz", "2", "--headroom", "0.7")  # fmt: skip
    assert rc == 0, out + err
    rows = [(float(m[1]), float(m[3]), m[5], m[8], m[9], int(m[2])) for m in ROW.finditer(out)]
    assert 1 <= len(rows) <= 4, out
    for rate, achieved, p99, errors, verdict, n in rows:
        assert n == round(rate * 1), out  # --step-s 1 at that rate
        assert (verdict == "pass") == (errors == "none" and float(p99) < SLO_MS), out
        if verdict == "pass":  # answered within the SLO: the server kept up with the offered rate
            assert achieved >= 0.85 * rate, out
    assert rows[0][0] == 2.0 and rows[0][4] == "pass", out
    for i in range(1, len(rows)):  # doubles while passing, then bisects between a pass and a failure
        passes, fails = [r[0] for r in rows[:i] if r[4] == "pass"], [r[0] for r in rows[:i] if r[4] != "pass"]
        if not fails:
            assert rows[i][0] == 2 * rows[i - 1][0], out
        else:
            assert max(passes) < rows[i][0] < min(fails), out
    found = float(re.search(r"^capacity: ([\d.]+) req/s per replica", out, re.MULTILINE)[1])
    assert found == max(r[0] for r in rows if r[4] == "pass"), out
    assert all(r[4] != "pass" for r in rows if r[0] > found), out
    m = FLEET.search(out)
    assert m, out
    assert (int(m[1]), float(m[2]), float(m[3])) == (37, 2.0, 74.0)
    assert (float(m[4]), float(m[5])) == (0.7, found), out
    assert math.isclose(float(m[6]), 0.7 * found, abs_tol=0.006), out
    assert int(m[7]) == math.ceil(37 * 2 / (found * 0.7)), out
    cpu = {float(m[1]): (float(m[6]), float(m[7])) for m in ROW.finditer(out)}
    for server_ms, client_ms in cpu.values():  # ms of CPU per request answered, both sides measured
        assert 0 < server_ms < 10_000 and client_ms > 0, out
    at = AT_CAPACITY.search(out)
    assert at and float(at[1]) == found and (float(at[2]), float(at[4])) == cpu[found], out
    assert float(at[3]) > 0, out
    assert "assuming: every replica is this one" in out
    profile = r"^floors of these frames: python -m service.profile --model tiny --frames (\S+)$"
    floors = re.search(profile, out, re.MULTILINE)
    assert floors and (Path(floors[1]) / "CAM_FRONT.jpg").is_file(), out  # the very frames it sent
    assert "req/s" in err  # the progress bar, on stderr


def test_an_slo_nothing_meets_exits_1_after_searching_down(url, frame_cache, capsys):
    rc, out, err = capacity(capsys, "--url", url, *frames(frame_cache), "--warmup", "1", "--step-s", "1",
                            "--start-rate", "2", "--min-rate", "1", "--slo-ms", "0.5")  # fmt: skip
    assert rc == 1, out + err
    assert [float(m[1]) for m in ROW.finditer(out)] == [2.0, 1.0], out  # halved down to --min-rate
    assert "no rate tried (down to 1.00 req/s) kept p99 under 0.5 ms" in out and "fleet:" not in out


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--model", "nosuch"], "unknown model 'nosuch'; {url} serves tiny"),
        (["--headroom", "1.5"], "--headroom is a share of the capacity, at most 1"),
    ],
)
def test_bad_input_exits_2(url, capsys, argv, says):
    rc, out, err = capacity(capsys, "--url", url, *argv)
    assert rc == 2 and says.format(url=url) in err and "fleet:" not in out, err


def test_an_unreachable_or_remote_server_exits_2(capsys):
    dead = f"http://127.0.0.1:{unused_port()}"  # nothing listens there
    rc, _, err = capacity(capsys, "--url", dead)
    assert rc == 2 and f"cannot reach {dead}" in err, err
    rc, _, err = capacity(capsys, "--url", "http://192.0.2.1:8000")  # TEST-NET-1: never contacted
    assert rc == 2 and "not a loopback address" in err, err


def test_pin_client_pins_the_load_generator(url, frame_cache, capsys, affinity):
    first = min(affinity)
    rc, out, err = capacity(capsys, "--url", url, *frames(frame_cache), "--warmup", "1", "--step-s", "1",
                            "--max-steps", "1", "--start-rate", "2", "--slo-ms", str(SLO_MS),
                            "--pin-client", str(first))  # fmt: skip
    assert rc == 0, out + err
    assert os.sched_getaffinity(0) == {first}  # still pinned: the fixture restores it
    assert f"client pinned to CPU {first} of " in out.splitlines()[0], out


@pytest.mark.parametrize("extra", ["", "{first},"])  # the kernel alone would drop 4096 from {first, 4096}
def test_pin_client_to_a_cpu_that_is_not_there_exits_2(url, capsys, affinity, extra):
    cpus = extra.format(first=min(affinity)) + "4096"
    rc, out, err = capacity(capsys, "--url", url, "--pin-client", cpus)
    assert rc == 2 and "CPU 4096 does not exist or is not allowed to this process" in err, err
    assert os.sched_getaffinity(0) == affinity and "fleet:" not in out


@pytest.mark.parametrize("cpus", ["", "a", "3-1", "-1", "1-"])
def test_pin_client_needs_a_cpu_list(capsys, cpus):
    with pytest.raises(SystemExit) as exited:  # argparse's own refusal, before any server is asked
        main(["capacity", "--url", "http://127.0.0.1:1", "--pin-client", cpus])
    assert exited.value.code == 2 and "expected CPUs as 1, 1,3 or 2-3" in capsys.readouterr().err
