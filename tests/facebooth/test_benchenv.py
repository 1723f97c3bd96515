"""Benchmark helpers (``facebooth.bench._environment``)."""

import pytest

from facebooth.bench._environment import interleaved_times


def test_interleaved_times_rotates_the_order_and_returns_last_results():
    calls = []

    def make(name):
        def f():
            calls.append(name)
            return len(calls)

        return f

    times, results = interleaved_times({k: make(k) for k in "abc"}, repeats=3, warmup=1)
    assert set(times) == set("abc")
    # one warm-up round, then each round starts one later
    assert calls == list("abc") + list("abc") + list("bca") + list("cab")
    assert results == {"c": 10, "a": 11, "b": 12}


def test_interleaved_times_median():
    import time

    durations = iter([0.0, 0.0, 0.02, 0.0, 0.0])

    def slow():
        time.sleep(next(durations))

    times, _ = interleaved_times({"x": slow}, repeats=4, warmup=1)
    assert times["x"] == pytest.approx(0.0, abs=0.01)  # the median ignores the one slow call
