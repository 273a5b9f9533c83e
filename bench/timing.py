"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def best_of(repeats: int, work: Callable[[], T]) -> tuple[float, T]:
    """(shortest wall time in s over repeats runs, the last run's result): the least disturbed run."""
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    started = time.perf_counter()
    value = work()
    best = time.perf_counter() - started
    for _ in range(repeats - 1):
        started = time.perf_counter()
        value = work()
        best = min(best, time.perf_counter() - started)
    return best, value
