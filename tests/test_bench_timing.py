"""bench.timing.best_of: the shortest of the runs and the last run's result."""

from __future__ import annotations

import pytest

from bench.timing import best_of


def test_best_of_runs_the_work_repeats_times_and_returns_the_last_result() -> None:
    calls: list[int] = []

    def work() -> int:
        calls.append(len(calls))
        return len(calls)

    seconds, value = best_of(3, work)
    assert calls == [0, 1, 2]
    assert value == 3
    assert 0.0 <= seconds < float("inf")


def test_best_of_refuses_no_runs() -> None:
    with pytest.raises(ValueError, match="repeats must be at least 1, got 0"):
        best_of(0, lambda: 1)
