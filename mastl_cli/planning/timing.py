"""Warm planning time, measured the same way for every learned planner."""

from __future__ import annotations

import statistics
import time
from typing import Callable, NamedTuple

import jax


class Timed(NamedTuple):
    result: object
    mean_s: float
    median_s: float


def time_warm(function: Callable, *args, repeats: int = 20) -> Timed:
    """Call once to compile and warm up, then `repeats` times, each to block_until_ready."""
    result = jax.block_until_ready(function(*args))
    seconds = []
    for _ in range(repeats):
        started = time.perf_counter()
        result = jax.block_until_ready(function(*args))
        seconds.append(time.perf_counter() - started)
    return Timed(result, statistics.fmean(seconds), statistics.median(seconds))
