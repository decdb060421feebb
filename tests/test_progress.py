"""progress.Bar's lines in a log (not a TTY): at most one per LOG_EVERY_S, every step of a small bar, one at the end."""
import io

import pytest

from caevpr.run import progress


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


@pytest.fixture
def log(monkeypatch):
    """The terminal as a log file, and a clock the test moves."""
    out, clock = io.StringIO(), Clock()
    monkeypatch.setattr(progress, "terminal", lambda: out)
    monkeypatch.setattr(progress.time, "monotonic", clock)
    return out, clock


def lines(out: io.StringIO) -> list[str]:
    return out.getvalue().splitlines()


def test_a_long_bar_logs_at_most_every_interval_and_at_the_end(log):
    out, clock = log
    bar = progress.Bar(total=1000, desc="store", unit="img", file=io.StringIO(), mininterval=0, miniters=1)
    assert lines(out) == ["store: 0/1000 img [00:00<?, ?img/s]"]  # the start
    for _ in range(1000):
        clock.now += 0.125  # 125 s in all: a line at 30, 60, 90 and 120 s (an exact binary step)
        bar.update()
    bar.close()
    got = lines(out)
    assert [line.split(" ")[1] for line in got] == ["0/1000", "240/1000", "480/1000", "720/1000", "960/1000", "1000/1000"]
    assert all(line.startswith("store: ") and line.count("\n") == 0 for line in got)


def test_a_small_bar_logs_every_step_once(log):
    out, _ = log
    bar = progress.Bar(total=progress.SMALL, desc="pairs", unit="pair", file=io.StringIO(), mininterval=0, miniters=1)
    for _ in range(progress.SMALL):
        bar.update()
    bar.close()  # the last step was logged already: no second line for it
    assert [line.split(" ")[1] for line in lines(out)] == [f"{n}/{progress.SMALL}" for n in range(progress.SMALL + 1)]


def test_a_bar_inside_an_epoch_is_not_logged(log):
    out, clock = log
    bar = progress.Bar(total=10, desc="batches", file=io.StringIO(), leave=False)
    for _ in range(10):
        clock.now += 60
        bar.update()
    bar.close()
    assert out.getvalue() == ""
