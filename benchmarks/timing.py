"""Timing shared by the benchmark scripts (run as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def best_of_with_result(repeats: int, fn: Callable[[], T]) -> tuple[float, T]:
    """The shortest of ``repeats`` wall-clock timings of ``fn()`` (the run least disturbed
    by other load on the machine), and the last run's result."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    """``best_of_with_result`` without the result."""
    return best_of_with_result(repeats, fn)[0]
