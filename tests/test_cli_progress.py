"""Progress reporting: the time-left estimate, the log lines a non-terminal gets, durations."""

import io

import pytest

from mastl_cli.cli import progress
from mastl_cli.cli.progress import TimeLeft, format_duration, progress_bar


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_format_duration():
    assert format_duration(0) == "0:00"
    assert format_duration(59.6) == "1:00"
    assert format_duration(3599) == "59:59"
    assert format_duration(3600 + 62) == "1:01:02"
    assert format_duration(50 * 3600) == "50:00:00"


def test_time_left_is_the_mean_rate_since_the_start():
    clock = Clock()
    estimate = TimeLeft(0, clock)
    assert estimate.left_s(0, 10) is None  # nothing done yet: no rate
    clock.now += 20.0
    assert estimate.left_s(2, 10) == pytest.approx(80.0)  # 10 s per item, 8 to go
    clock.now += 10.0
    assert estimate.left_s(5, 10) == pytest.approx(30.0)  # 6 s per item, 5 to go
    assert estimate.left_s(10, 10) == 0.0
    assert estimate.left_s(5, None) is None
    assert estimate.elapsed_s() == pytest.approx(30.0)


def test_a_resumed_run_counts_from_its_first_report():
    clock = Clock()
    estimate = TimeLeft(None, clock)
    clock.now += 50.0  # compilation and the first step: not the rate of the steps after it
    assert estimate.left_s(1000, 3000) is None
    assert estimate.text(1000, 3000) == "estimating time left"
    clock.now += 10.0
    assert estimate.left_s(1100, 3000) == pytest.approx(190.0)
    assert estimate.text(1100, 3000) == "about 3:10 left"


def test_a_log_file_gets_a_line_every_interval(monkeypatch):
    clock = Clock()
    stream = io.StringIO()
    monkeypatch.setattr(progress.sys, "stderr", stream)
    monkeypatch.setattr(progress.time, "monotonic", clock)
    with progress_bar("eval", total=4) as on_progress:
        clock.now += 1.0
        on_progress(1, 4)  # within the first interval: quiet
        clock.now += progress.LOG_EVERY_S
        on_progress(2, 4)
        clock.now += 1.0
        on_progress(3, 4)  # quiet again
    lines = stream.getvalue().splitlines()
    assert lines == [f"eval: 2/4, 0:{1 + progress.LOG_EVERY_S:02.0f} elapsed, about 0:31 left"]
