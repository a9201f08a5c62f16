"""Admission control: frames are counted, and a request is refused when the system is full or
the backlog could not finish before its deadline."""

import time

import pytest

from service.admission import Admission, Overloaded


def test_capacity_is_counted_in_frames_and_released():
    a = Admission(capacity=8, frame_s=0.001)
    a.admit(6, remaining_s=2.0)  # a six-frame V2 batch
    a.admit(1, remaining_s=2.0)
    with pytest.raises(Overloaded) as err:
        a.admit(2, remaining_s=2.0)
    assert err.value.reason == "queue_full" and err.value.retry_after_s >= 1
    a.release(6)
    a.admit(2, remaining_s=2.0)
    assert a.in_system == 3


def test_a_backlog_that_would_miss_the_deadline_is_refused():
    a = Admission(capacity=1000, frame_s=0.05, decode_s=0.02, decode_threads=2)
    assert a.cost_s == pytest.approx(0.06)
    a.admit(1, remaining_s=0.01)  # an idle model takes anything: the deadline itself answers
    for _ in range(25):
        a.admit(1, remaining_s=2.0)
    with pytest.raises(Overloaded) as err:  # 27 frames x 60 ms > 80% of 2 s
        a.admit(1, remaining_s=2.0)
    assert err.value.reason == "overloaded" and "ms" in err.value.message
    with a.slot(1, remaining_s=10.0):
        assert a.in_system == 27
    assert a.in_system == 26


def test_costs_follow_what_is_measured():
    a = Admission(capacity=10, frame_s=1.0)
    for _ in range(100):
        a.observe_batch(frames=4, seconds=0.04)
        a.observe_decode(0.01)
    assert a.frame_s == pytest.approx(0.01, rel=0.01) and a.decode_s == pytest.approx(0.01, rel=0.01)


def test_dual_frames_count_at_their_own_measured_cost():
    a = Admission(capacity=1000, frame_s=0.02, dual_s=0.06)
    for _ in range(20):  # 20 vision frames: 0.4 s of backlog, admitted within 2 s
        a.admit(1, remaining_s=2.0)
    assert a.backlog_s(1) == pytest.approx(21 * 0.02)
    assert a.backlog_s(1, dual=True) == pytest.approx(20 * 0.02 + 0.06)
    for _ in range(6):  # each dual frame costs 3 vision frames of backlog
        a.admit(1, remaining_s=2.0, dual=True)
    assert a.in_system == 26 and a.dual == 6
    assert a.backlog_s() == pytest.approx(20 * 0.02 + 6 * 0.06)
    with pytest.raises(Overloaded):  # 0.76 + 0.06 > 80% of 1 s; as a vision frame it would fit
        a.admit(1, remaining_s=1.0, dual=True)
    a.admit(1, remaining_s=1.0)
    a.release(6, dual=True)
    assert a.dual == 0 and a.backlog_s() == pytest.approx(21 * 0.02)
    for _ in range(100):  # the cost follows its own batches, and leaves the planner's alone
        a.observe_batch(frames=2, seconds=0.2, dual=True)
    assert a.dual_s == pytest.approx(0.1, rel=0.01) and a.frame_s == pytest.approx(0.02)


def test_bulk_rows_are_admitted_at_the_rate_they_were_seen_to_drain(monkeypatch):
    a = Admission(capacity=1000, frame_s=0.01)
    a.admit(1, remaining_s=2.0)  # a /plan frame in the system
    a.admit(64, remaining_s=2.0, bulk=True)  # 65 frames x 10 ms: fits
    a.release(64, bulk=True)
    for _ in range(50):  # behind /plan's frames the bulk rows went one a batch, 30 ms apart
        a.observe_bulk(rows=1, wall_s=0.03)
    assert a.bulk_drain_s() == pytest.approx(0.03)
    with pytest.raises(Overloaded) as err:  # 64 rows x 30 ms > 80% of 2 s
        a.admit(64, remaining_s=2.0, bulk=True)
    assert err.value.reason == "overloaded" and "1920 ms" in err.value.message
    a.admit(32, remaining_s=2.0, bulk=True)  # 32 x 30 ms fits
    a.release(32, bulk=True)
    a.release(1)
    a.admit(64, remaining_s=2.0, bulk=True)  # nothing else in: an idle model takes anything
    a.release(64, bulk=True)
    a.admit(1, remaining_s=2.0)
    now = time.monotonic()
    monkeypatch.setattr(time, "monotonic", lambda: now + 6.0)  # the rate is forgotten after 5 s
    assert a.bulk_drain_s() is None
    a.admit(64, remaining_s=2.0, bulk=True)  # let in to measure it afresh
    a.observe_bulk(rows=4, wall_s=0.02)  # a fresh measurement replaces the forgotten one
    assert a.bulk_drain_s() == pytest.approx(0.005)
