"""evaluate.cli.LineProgress: a long run is not silent when stderr is not a terminal."""

import io
import time

from evaluate.cli import LineProgress


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def test_a_line_every_twentieth_of_the_episodes_with_the_time_left():
    stream, clock = io.StringIO(), Clock()
    progress = LineProgress(120, stream, clock=clock, timer=False)
    for _ in range(40):
        clock.t += 2.375
        progress.update()
    lines = stream.getvalue().splitlines()
    assert [ln.split()[1] for ln in lines] == ["6/120", "12/120", "18/120", "24/120", "30/120", "36/120"]
    assert lines[-1] == "evaluate: 36/120 episodes, 86 s, about 200 s left"
    for _ in range(80):
        progress.update()
    assert stream.getvalue().splitlines()[-1] == "evaluate: 120/120 episodes, 95 s"
    progress.close()


def test_a_line_every_30_s_when_episodes_are_slow():
    stream, clock = io.StringIO(), Clock()
    progress = LineProgress(1000, stream, clock=clock, timer=False)  # a line every 50 episodes, or 30 s
    clock.t += 10
    progress.update()
    assert stream.getvalue() == ""
    clock.t += 25  # 35 s since the start
    progress.update()
    assert stream.getvalue() == "evaluate: 2/1000 episodes, 35 s, about 17465 s left\n"
    clock.t += 29
    progress.update()
    assert stream.getvalue().count("\n") == 1


def test_the_timer_speaks_while_no_episode_finishes():
    stream = io.StringIO()
    progress = LineProgress(3, stream, interval_s=0.05)
    time.sleep(0.3)
    progress.close()
    lines = stream.getvalue().splitlines()
    assert lines and all(ln.startswith("evaluate: 0/3 episodes, ") for ln in lines), lines
    quiet = len(lines)
    time.sleep(0.1)
    assert len(stream.getvalue().splitlines()) == quiet  # closed: silent
