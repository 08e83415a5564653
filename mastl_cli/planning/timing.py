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
        result, elapsed = _timed_call(function, *args)
        seconds.append(elapsed)
    return Timed(result, statistics.fmean(seconds), statistics.median(seconds))


def time_each(function: Callable, arguments: list) -> list[Timed]:
    """One timed call per argument, to block_until_ready, after one call on the first to
    compile: for planners too slow to repeat (CE), each run is its own plan."""
    if arguments:
        jax.block_until_ready(function(arguments[0]))
    timed = []
    for argument in arguments:
        result, seconds = _timed_call(function, argument)
        timed.append(Timed(result, seconds, seconds))
    return timed


def _timed_call(function: Callable, *args) -> tuple[object, float]:
    started = time.perf_counter()
    result = jax.block_until_ready(function(*args))
    return result, time.perf_counter() - started
