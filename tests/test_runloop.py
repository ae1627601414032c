"""The host's run loop (warpgran.runloop): triggers, the order and the steps at which observers are called, stopping,
the slot table and the progress lines. A stand-in simulator records the chunks it is asked to run, so the loop's
own logic is tested without Warp; the protocol's bitwise tests (test_protocol, test_crash_safety) test the loop
with the engine."""

import io

import pytest

from warpgran.runloop import Observer, Periodic, Progress, RunLoop, Slots


class FakeSim:
    def __init__(self, steps=0):
        self.steps = steps
        self.chunks = []

    def run(self, n):
        assert n > 0
        self.chunks.append(n)
        self.steps += n


class Record(Observer):
    def __init__(self, name, every, log, stop_at=None, now=False):
        super().__init__(every)
        self.name, self.log, self.stop_at, self.now = name, log, stop_at, now

    def __call__(self, loop):
        self.log.append((loop.sim.steps, self.name))
        if self.stop_at is not None and loop.sim.steps >= self.stop_at:
            loop.stop(now=self.now)


def test_periodic_trigger():
    t = Periodic(4, phase=1)
    assert [n for n in range(12) if t.due(n)] == [1, 5, 9]
    assert [t.next(n) for n in (0, 1, 2, 5, 8)] == [1, 5, 5, 9, 9]
    with pytest.raises(ValueError, match="period"):
        Periodic(0)


def test_observers_called_at_their_steps_in_list_order():
    log = []
    sim = FakeSim(steps=1)  # a batch whose setup step is done: the triggers count from the loop's start
    obs = [Record("every3", 3, log), Record("every2", 2, log, stop_at=7)]
    RunLoop(sim, obs).run()
    # due steps from 1: every2 at 3, 5, 7; every3 at 4, 7; at 7 both, in list order, then the stop
    assert log == [(3, "every2"), (4, "every3"), (5, "every2"), (7, "every3"), (7, "every2")]
    assert sim.chunks == [2, 1, 1, 2]  # to the nearest due step each time, never past one


def test_stop_now_skips_the_observers_after_the_caller():
    log = []
    sim = FakeSim()
    RunLoop(sim, [Record("first", 2, log, stop_at=4, now=True), Record("second", 2, log)]).run()
    assert log == [(2, "first"), (2, "second"), (4, "first")]


def test_run_to_stops_on_the_target_and_calls_observers_due_there():
    log = []
    sim = FakeSim(steps=10)
    loop = RunLoop(sim, [Record("period", 5, log)])
    loop.run_to(10)  # nothing to do
    assert sim.chunks == [] and log == []
    loop.run_to(23)
    assert log == [(15, "period"), (20, "period")] and sim.steps == 23
    loop.run_to(25)
    assert log[-1] == (25, "period") and sim.chunks == [5, 5, 3, 2]


def test_a_trigger_from_start_takes_each_loops_start():
    log = []
    rec = Record("r", 3, log)
    RunLoop(FakeSim(steps=0), [rec]).run_to(3)
    RunLoop(FakeSim(steps=1), [rec]).run_to(4)
    assert log == [(3, "r"), (4, "r")]


def test_slots_table():
    s = Slots.empty(4, stage=2)
    assert s.busy().size == 0 and (s.stage == 2).all() and len(s) == 4
    s.job[[1, 3]] = [7, 8]
    s.start[1] = 10
    assert s.busy().tolist() == [1, 3] and s.elapsed(1, 35) == 25


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_in_a_log_prints_plain_lines_when_the_counts_change():
    out = io.StringIO()
    state = {"done": 0}
    p = Progress(out, "unclog", lambda loop: ((state["done"],), state["done"], 4, "censored 0"), 1, noun="done")
    p(None)
    p(None)  # same counts, within the interval: no line
    state["done"] = 3
    p(None)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in out.getvalue()
    assert lines[0].startswith(" unclog: done 0/4  censored 0  ETA -")
    assert lines[1].startswith(" unclog: done 3/4  censored 0  ETA ")
    p.note(" replica 2: failed")
    assert out.getvalue().splitlines()[-1] == " replica 2: failed"


def test_progress_in_a_log_says_something_every_10_seconds(monkeypatch):
    # a long stage with no count change (a settle, a slow replica) must not leave a log silent for long
    import warpgran.runloop as rl

    clock = {"t": 0.0}
    monkeypatch.setattr(rl.time, "perf_counter", lambda: clock["t"])
    out = io.StringIO()
    p = Progress(out, "pool", lambda loop: ((0,), 0, 4, "settle 4"), 1, noun="accepted")
    p(None)
    clock["t"] = 9.0
    p(None)
    assert len(out.getvalue().splitlines()) == 1
    clock["t"] = 10.5
    p(None)
    assert len(out.getvalue().splitlines()) == 2 and out.getvalue().splitlines()[-1].endswith("[10 s]")


def test_progress_on_a_terminal_is_a_tqdm_bar():
    out = Tty()
    p = Progress(out, "pool", lambda loop: ((1,), 1, 4, "t = 2"), 1, noun="accepted")
    p(None)
    p.close()
    text = out.getvalue()
    assert "\r" in text and "pool: accepted 1/4  t = 2" in text


def test_progress_silent_without_a_stream():
    p = Progress(None, "x", lambda loop: ((0,), 0, None, ""), 1)
    p(None)
    p.note("nothing")
    p.close()


def test_progress_says_it_is_starting_when_no_line_has_come(monkeypatch):
    """A first line that has not come by STARTUP_NOTE_AFTER (the first launch compiling kernels) is preceded by
    one note, once per process (a pool's second batch, as slow to its first line, says nothing: its kernels are
    compiled); a first line in time, or a close, cancels it."""
    monkeypatch.setattr(Progress, "STARTUP_NOTE_AFTER", 0.01)
    monkeypatch.setattr(Progress, "_noted", False)
    out = io.StringIO()
    p = Progress(out, "pool", lambda loop: ((0,), 0, 4, "settle 4"), 1, noun="accepted")
    waiting = p._waiting
    waiting.join(timeout=10)
    p(None)
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith(" pool: starting; the first steps compile this scene's kernels")
    assert lines[1].startswith(" pool: accepted 0/4  settle 4")
    again = io.StringIO()
    second = Progress(again, "pool", lambda loop: ((0,), 0, 4, "settle 4"), 1, noun="accepted")
    second._waiting.join(timeout=10)
    second(None)
    assert again.getvalue().splitlines() == [lines[1]]
    monkeypatch.setattr(Progress, "STARTUP_NOTE_AFTER", 30.0)
    quick = io.StringIO()
    q = Progress(quick, "unclog", lambda loop: ((0,), 0, 4, "censored 0"), 1, noun="done")
    waiting = q._waiting
    q(None)
    q.close()
    waiting.join(timeout=10)  # cancelled: it ends at once, without its note
    assert not waiting.is_alive() and len(quick.getvalue().splitlines()) == 1
    idle = Progress(io.StringIO(), "x", lambda loop: ((0,), 0, None, ""), 1)
    waiting = idle._waiting
    idle.close()
    waiting.join(timeout=10)  # cancelled by the close: it ends at once (uncancelled it would still wait 30 s)
    assert not waiting.is_alive() and idle.stream.getvalue() == ""
