"""Stream state is bounded by count and age, and kept per model."""

import numpy as np

from service.streams import StreamStates


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_bounded_by_count_least_recently_used_first():
    s = StreamStates(max_streams=2, ttl_s=100, clock=Clock())
    s.put("tiny", "a", np.zeros(3))
    s.put("tiny", "b", np.ones(3))
    assert s.get("tiny", "a") is not None  # a is now the most recent
    s.put("tiny", "c", np.ones(3))
    assert s.get("tiny", "b") is None and s.get("tiny", "a") is not None and s.get("tiny", "c") is not None
    assert s.counts() == {"tiny": 2} and s.nbytes() == 2 * 3 * 4


def test_expires_and_separates_models():
    clock = Clock()
    s = StreamStates(max_streams=10, ttl_s=5, clock=clock)
    s.put("tiny", "car1", np.full(2, 7.0))
    assert s.get("base", "car1") is None  # another model never sees tiny's features
    clock.t = 4.0
    np.testing.assert_array_equal(s.get("tiny", "car1"), [7.0, 7.0])
    s.put("base", "car1", np.zeros(2))
    clock.t = 6.0
    assert s.get("tiny", "car1") is None and s.counts() == {"base": 1}


def test_stores_a_copy():
    s = StreamStates()
    bev = np.zeros(4, np.float32)
    s.put("tiny", "x", bev)
    bev[:] = 9
    assert s.get("tiny", "x").sum() == 0


def test_frame_rate_window_stays_bounded_without_scrapes():
    from service.metrics import FPS_WINDOW_S, FrameRate

    clock = Clock()
    fps = FrameRate(clock)
    for k in range(1000):
        clock.t = k * 0.1
        fps.add("tiny", "vision", 1)
    assert len(fps._events[("tiny", "vision")]) <= FPS_WINDOW_S / 0.1 + 1
    assert abs(fps.rates()[("tiny", "vision")] - 10.0) < 0.2


def test_timestamps_decide_whether_the_previous_state_is_fused():
    s = StreamStates(max_streams=10, ttl_s=100, clock=Clock())
    assert s.previous("tiny", "car", 10.0, 0.75) == (None, "first_frame")
    s.put("tiny", "car", np.ones(2), 10.0)
    bev, why = s.previous("tiny", "car", 10.5, 0.75)
    assert why == "fused" and bev is not None
    assert s.previous("tiny", "car", 35.0, 0.75) == (None, "gap")  # 25 s later: not the next keyframe
    assert s.previous("tiny", "car", 10.0, 0.75) == (None, "not_after_previous")  # repeated
    assert s.previous("tiny", "car", 9.5, 0.75) == (None, "not_after_previous")  # older
    assert s.previous("tiny", "car", None, 0.75)[1] == "fused"  # no timestamp: consecutive, as before
    assert not s.put("tiny", "car", np.zeros(2), 9.5)  # a late frame does not replace the newer state
    np.testing.assert_array_equal(s.get("tiny", "car"), [1.0, 1.0])
    assert s.put("tiny", "car", np.zeros(2), 10.5)
    assert s.previous("tiny", "car", 11.0, 0.75)[1] == "fused"
