"""Progress on stderr, so stdout stays clean for JSON and CSV: done / total, the time elapsed
and an estimate of the time left. A terminal gets a rich bar; a log file (nohup, CI) gets a
plain line every LOG_EVERY_S seconds."""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

LOG_EVERY_S = 30.0


def format_duration(seconds: float) -> str:
    """H:MM:SS, or M:SS under an hour."""
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class TimeLeft:
    """Time left at the mean rate since the baseline: the first report when `start` is None
    (a resumed run, whose first step also pays for compilation), else (creation, start)."""

    def __init__(self, start: int | None = 0, clock: Callable[[], float] | None = None):
        self.clock = clock or time.monotonic
        self.began = self.clock()
        self.baseline = None if start is None else (self.began, start)

    def elapsed_s(self) -> float:
        return self.clock() - self.began

    def left_s(self, done: int, total: int | None) -> float | None:
        now = self.clock()
        if self.baseline is None:
            self.baseline = (now, done)
            return None
        since, base_done = self.baseline
        if total is None or done <= base_done:
            return None
        return (now - since) / (done - base_done) * max(total - done, 0)

    def text(self, done: int, total: int | None) -> str:
        left = self.left_s(done, total)
        return "estimating time left" if left is None else f"about {format_duration(left)} left"


@contextlib.contextmanager
def progress_bar(description: str, total: int | None = None,
                 start: int | None = 0) -> Iterator[Callable[[int, int], None]]:
    """Yields on_progress(done, total) for library code that reports progress; `start`: the
    done count the run begins at (None: unknown until the first report, as on --resume)."""
    console = Console(file=sys.stderr)
    estimate = TimeLeft(start)
    if not console.is_terminal:
        last_line = [estimate.began]

        def log(done: int, total: int) -> None:
            left = estimate.text(done, total)
            if estimate.clock() - last_line[0] >= LOG_EVERY_S:
                last_line[0] = estimate.clock()
                console.print(f"{description}: {done}/{total}, "
                              f"{format_duration(estimate.elapsed_s())} elapsed, {left}",
                              highlight=False, soft_wrap=True)

        yield log
        return
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), TextColumn("{task.fields[left]}"), console=console,
                  transient=True) as progress:
        task = progress.add_task(description, total=total, left="")

        def update(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total, left=estimate.text(done, total))

        yield update
