"""kitti_io.progress: whole log lines at a steady interval without a terminal, a bar on one, silence when off."""
from __future__ import annotations

import io

import pytest
from tqdm import tqdm

from kitti_io.progress import LogLineProgress, progress


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = FakeClock()
    monkeypatch.setattr("tqdm.std.time", c)
    monkeypatch.setattr(tqdm, "monitor_interval", 0)  # no monitor thread with its own clock
    monkeypatch.setenv("VPC_PROGRESS_SECONDS", "10")
    return c


def test_piped_output_gets_one_whole_line_per_interval_and_a_last_one(clock):
    out = io.StringIO()
    bar = progress(total=100, desc="register pairs", unit="pair", file=out)
    assert isinstance(bar, LogLineProgress)
    for i in range(100):  # one pair per second: 100 s of work, an interval of 10 s
        clock.t += 1.0
        bar.update()
    bar.close()
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert all(line.startswith("register pairs: ") for line in lines)
    # A line when at least 10 s have passed since the last one: at 10, 20, ..., 100 s, and none at the start.
    assert 9 <= len(lines) <= 11, lines
    assert lines[-1].startswith("register pairs: 100/100 pair (100%)")
    assert "1.00pair/s" in lines[-1] and "ETA" in lines[-1]
    assert "elapsed 01:40" in lines[-1]


def test_work_shorter_than_one_interval_prints_nothing(clock):
    out = io.StringIO()
    for _ in progress(range(5), desc="crops", unit="frame", file=out):
        clock.t += 1.0
    assert out.getvalue() == ""


def test_postfix_and_an_unknown_total(clock):
    out = io.StringIO()
    bar = progress(iter(range(30)), desc="train", unit="step", file=out)
    for _ in bar:
        clock.t += 1.0
        bar.set_postfix({"total": "0.12"})
    lines = out.getvalue().splitlines()
    assert lines and all("step" in line and "elapsed" in line for line in lines)
    assert lines[-1].startswith("train: 30 step") and lines[-1].endswith("total=0.12")


def test_off_is_silent_and_a_terminal_gets_a_bar(clock):
    out = io.StringIO()
    bar = progress(total=3, desc="x", file=out, progress=False)
    bar.update(3)
    bar.close()
    assert out.getvalue() == ""

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    bar = progress(total=3, desc="x", file=tty)
    assert not isinstance(bar, LogLineProgress)
    bar.update(3)
    bar.close()
    assert "\r" in tty.getvalue() and "3/3" in tty.getvalue()
