"""The loop every trainer shares: iterate, report, checkpoint periodically, stop on request."""

from __future__ import annotations

import time
from typing import Any, Callable


def run_resumable(iterate: Callable[[Any], tuple[Any, dict]], state: Any, *, total: int,
                  iteration_of: Callable[[Any], int], save: Callable[[Any, float], None],
                  seconds_before: float = 0.0, checkpoint_every: int = 100,
                  on_progress: Callable[[int, int, dict], None] | None = None,
                  should_stop: Callable[[], bool] = lambda: False) -> Any:
    """Run `iterate` until `total` iterations or `should_stop()`, calling save(state, seconds)
    every `checkpoint_every` iterations and once at the end; seconds is the training time so
    far, `seconds_before` included (a resumed run keeps counting)."""
    started = time.perf_counter()
    seconds = seconds_before
    while iteration_of(state) < total and not should_stop():
        state, metrics = iterate(state)
        iteration = iteration_of(state)
        seconds = seconds_before + time.perf_counter() - started
        if on_progress is not None:
            on_progress(iteration, total, {k: float(v) for k, v in metrics.items()})
        if iteration % checkpoint_every == 0:
            save(state, seconds)
    save(state, seconds)
    return state
