"""The host's run loop: a batch of worlds advanced chunk by chunk, with observers called on their periods.

HOOMD-blue's ``Simulation.run`` with its triggers is the model (each operation is called at the steps its
trigger fires on). Here the device runs whole chunks of steps (:meth:`warpgran.simulate.Simulator.run`: one
graph launch per chunk, no host synchronisation inside), so the loop advances to the nearest step at which
some observer is due and then calls every due observer, in list order::

    loop = RunLoop(sim, [watch, unclogging, checkpoint, rebuild, progress])
    loop.run()              # until an observer calls loop.stop()
    loop.run_to(step)       # or up to a given step (a replay's frames)

The list order is part of the algorithm: the watch retires a bad world before the stage logic reads it, the
stage logic changes slots before the lists are rebuilt, and so on. Observers see the loop: ``loop.sim``, the
batch's :class:`Slots` table ``loop.slots``, and ``loop.failures`` (the watch's failures of this check, by
world). Making the pool, the unclogging with recycled slots, replay (:mod:`warpgran.protocol`) and
``warpgran settle`` are this loop with different observers.

Chunking does not change a trajectory: a step's arithmetic is the same in a graph, a recorded launch or an
eager one (:mod:`warpgran.simulate`); what an observer does at a step (rebuild the lists, load a slot) is part of
the trajectory, so a run is reproduced by calling the same observers at the same steps.
"""

import dataclasses
import math
import shutil
import sys
import threading
import time

import numpy as np

__all__ = ["Periodic", "Observer", "RunLoop", "Slots", "Rebuild", "Watch", "KineticEnergy", "Progress"]


class Periodic:
    """Due at steps n = phase + k period (k >= 0). ``phase`` None: the step at which the loop starts."""

    def __init__(self, period: int, phase: int | None = None):
        if not (isinstance(period, (int, np.integer)) and period >= 1):
            raise ValueError(f"trigger period = {period!r}: must be an integer >= 1 (steps)")
        self.period, self.phase = int(period), phase
        self.from_start = phase is None  # the phase is set by each loop the trigger is used in

    def due(self, step: int) -> bool:
        return step >= self.phase and (step - self.phase) % self.period == 0

    def next(self, step: int) -> int:
        """The first step after ``step`` at which the trigger is due."""
        if step < self.phase:
            return self.phase
        return self.phase + ((step - self.phase) // self.period + 1) * self.period


class Observer:
    """Called by a :class:`RunLoop` at the steps its ``trigger`` is due (``__call__(loop)``). Subclasses set
    ``trigger`` (a :class:`Periodic`, or ``every`` steps from the loop's start)."""

    trigger: Periodic

    def __init__(self, every: int):
        self.trigger = Periodic(every)

    def __call__(self, loop: "RunLoop") -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Called once when the loop ends (a progress bar's last line)."""


class RunLoop:
    """Advances ``sim`` and calls ``observers`` (module docstring). ``slots`` is the batch's table, if it has
    one. An observer ends the loop with :meth:`stop` (the remaining due observers of that step still run)."""

    def __init__(self, sim, observers, slots: "Slots | None" = None):
        self.sim = sim
        self.observers = list(observers)
        self.slots = slots
        self.failures: dict = {}
        self._stopped = False
        self._skip_rest = False
        for o in self.observers:
            if o.trigger.from_start:
                o.trigger.phase = int(sim.steps)

    def stop(self, *, now: bool = False) -> None:
        """End the loop after this step's due observers; ``now``: skip the ones after the caller (an abandoned
        batch, whose results are dropped, must not write anything more)."""
        self._stopped = True
        self._skip_rest = self._skip_rest or now

    @property
    def stopped(self) -> bool:
        return self._stopped

    def run(self) -> None:
        """Run until an observer calls :meth:`stop`, then close every observer."""
        try:
            while not self._stopped:
                self._advance(min(o.trigger.next(self.sim.steps) for o in self.observers))
        finally:
            self.close()

    def run_to(self, step: int) -> None:
        """Run up to step ``step`` (not past it), calling the observers due on the way and at ``step``."""
        while self.sim.steps < step and not self._stopped:
            due = [o.trigger.next(self.sim.steps) for o in self.observers]
            self._advance(min(due + [int(step)]))

    def _advance(self, target: int) -> None:
        self.sim.run(target - self.sim.steps)
        self.failures = {}
        for o in self.observers:
            if o.trigger.due(self.sim.steps):
                o(self)
                if self._skip_rest:
                    break

    def close(self) -> None:
        for o in self.observers:
            o.close()


@dataclasses.dataclass
class Slots:
    """The batch's table: a row per slot (world). ``job`` what it holds (a replica or a fill seed's index; -1
    empty), ``stage`` its stage (the protocol's :class:`~warpgran.protocol.Stage`), ``start`` the step at which
    its job began (its clock: :meth:`elapsed`), ``mark`` and ``mark_count`` the time (sqrt(d1/g)) and the count
    of the last event a stage watches (a fill's last exit), ``series`` a per-slot list (the arch angles
    recorded so far, or None)."""

    job: np.ndarray
    stage: np.ndarray
    start: np.ndarray
    mark: np.ndarray
    mark_count: np.ndarray
    series: list

    @classmethod
    def empty(cls, count: int, *, stage: int = 0) -> "Slots":
        return cls(job=np.full(count, -1, dtype=np.int64), stage=np.full(count, int(stage), dtype=np.int64),
                   start=np.zeros(count, dtype=np.int64), mark=np.zeros(count),
                   mark_count=np.zeros(count, dtype=np.int64), series=[None] * count)

    def __len__(self) -> int:
        return len(self.job)

    def busy(self) -> np.ndarray:
        """Indices of the slots that hold a job."""
        return np.flatnonzero(self.job >= 0)

    def elapsed(self, w: int, steps: int) -> int:
        """Steps since slot ``w``'s job began."""
        return int(steps - self.start[w])


class Rebuild(Observer):
    """Rebuilds every world's neighbour lists: called at every check of the unclogging, it makes a replica's
    trajectory a function of its state at the checks, so a checkpoint continues it bitwise."""

    def __call__(self, loop):
        loop.sim.request_rebuild()


class Watch(Observer):
    """Runs the :class:`~warpgran.guards.WorldWatch`: retires the worlds that went bad and puts their failures in
    ``loop.failures`` (by world) for the observers after it; ``on_failure(world, failure)`` is called for each."""

    def __init__(self, watch, every: int, on_failure=None):
        super().__init__(every)
        self.watch = watch
        self.on_failure = on_failure

    def __call__(self, loop):
        loop.failures = {f.world: f for f in self.watch.check()}
        if self.on_failure is not None:
            for w, f in loop.failures.items():
                self.on_failure(w, f)


class KineticEnergy(Observer):
    """Each world's kinetic energy, translation and rotation (:func:`warpgran.events.world_kinetic_energy`, M g d1),
    into ``energy`` (R,) float64 at every look; ``on_record(time, energy)`` is called with it, and the loop stops
    when ``until(time, energy)`` is true."""

    def __init__(self, sim, every: int, *, on_record=None, until=None):
        import warp as wp

        from .events import WorldIndex

        super().__init__(every)
        m = sim.model
        self.sim, self.on_record, self.until = sim, on_record, until
        self.index = WorldIndex(m)
        self._energy = wp.zeros(m.world_count, dtype=wp.float64, device=m.device)
        self._active = wp.zeros(m.world_count, dtype=wp.int32, device=m.device)
        self.energy = np.full(m.world_count, np.nan)

    def __call__(self, loop):
        from .events import world_kinetic_energy

        sim = self.sim
        world_kinetic_energy(sim.model, sim.state, sim.control, self.index, energy=self._energy,
                             active_count=self._active)
        self.energy = self._energy.numpy().copy()
        if self.on_record is not None:
            self.on_record(sim.time, self.energy)
        if self.until is not None and self.until(sim.time, self.energy):
            loop.stop()


def eta(done: int, total: int, wall: float) -> str:
    """Remaining time at the rate so far, as text."""
    if done == 0 or done >= total:
        return "ETA -"
    s = wall / done * (total - done)
    return "ETA " + (f"{s / 3600:.1f} h" if s > 5400 else f"{s / 60:.1f} min" if s > 90 else f"{s:.0f} s")


class Progress(Observer):
    """The progress of a batch on ``stream``: a live tqdm bar on a terminal (count, rate and ETA); in a log (not
    a terminal) one plain line when the counts change or every ``log_interval`` seconds (10: a log that says
    nothing for longer looks like a hung run), since tqdm's carriage returns would make a log one long line.
    ``status(loop)`` returns (key, done, total, text): the counts whose change makes a new log line, the count
    done (None: no count) of ``total`` (None: open-ended) and the line's other figures; the line reads
    "WHAT: NOUN done/total  TEXT  ETA [wall time]". ``stream`` None: silent; a callable
    ``sink(what, key, done, total, text)`` (no ``write``): every line handed to it instead. ``startup_note``: if
    no line has come :attr:`STARTUP_NOTE_AFTER` seconds after the start (the first launch compiling the kernels),
    one line says so."""

    def __init__(self, stream, what: str, status, every: int, *, noun: str = "", log_interval: float = 10.0,
                 t0: float | None = None, startup_note: bool = True):
        super().__init__(every)
        if stream == "stderr":  # the process's stderr now (a default bound at import would outlive a redirection)
            stream = sys.stderr
        self.stream, self.what, self.status = stream, what, status
        self.noun = f"{noun} " if noun else ""
        # a callable without write() is a sink: sink(what, key, done, total, text) takes every line (a sweep's
        # workers send them to the client, warpgran.sweep)
        self.sink = callable(stream) and not hasattr(stream, "write")
        self.tty = not self.sink and stream is not None and hasattr(stream, "isatty") and stream.isatty()
        self.log_interval = float(log_interval)
        self.t0 = time.perf_counter() if t0 is None else t0  # perf_counter() at the work's start
        self._last, self._last_key = -math.inf, None
        self._bar = None
        # the first line comes at the first check, after the first launch has compiled the scene's kernels where
        # Warp's cache lacks them: a minute or more of silence on a fresh machine. A line of its own says so if
        # none has come by then (once per process; cancelled by the first line and by close)
        self._lock = threading.Lock()
        self._started = False
        self._waiting = None
        if startup_note and stream is not None and not self.sink and self.STARTUP_NOTE_AFTER is not None:
            self._waiting = threading.Timer(self.STARTUP_NOTE_AFTER, self._startup_note)
            self._waiting.daemon = True
            self._waiting.start()

    STARTUP_NOTE_AFTER = 10.0
    """Seconds without a first line after which :class:`Progress` says it is starting (None: never)."""

    _noted = False
    """Whether a :class:`Progress` of this process has said it is starting: said once per process, since the
    kernels a first launch compiles are compiled for the process (a pool's later batches, whose first check may
    also take more than STARTUP_NOTE_AFTER, compile nothing)."""

    def _startup_note(self) -> None:
        with self._lock:
            if self._started or Progress._noted:
                return
            self._started = True
            Progress._noted = True
            print(f" {self.what}: starting; the first steps compile this scene's kernels where Warp's cache lacks "
                  f"them (once per machine and code version) [{self.elapsed():.0f} s]", file=self.stream, flush=True)

    def _first_line(self) -> None:
        if self._waiting is not None:
            self._waiting.cancel()
            self._waiting = None
        with self._lock:  # a note being printed ends before the first line
            self._started = True

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def __call__(self, loop):
        self.show(*self.status(loop))

    def show(self, key, done: int, total: int | None, text: str) -> None:
        if self.stream is None:
            return
        if self._waiting is not None:
            self._first_line()
        if self.sink:
            self.stream(self.what, key, done, total, text)
            return
        if self.tty:
            if self._bar is None:
                from tqdm import tqdm

                # the terminal's width, or 120 columns where it reports none (a bare pty says 0, and tqdm would
                # then cut the line to nothing)
                width = shutil.get_terminal_size((120, 24)).columns
                self._bar = tqdm(desc=f" {self.what}", total=total, file=self.stream, ncols=width if width > 0 else 120,
                                 bar_format="{desc}")
                self._bar.start_t = time.time() - self.elapsed()  # tqdm's clock is time.time: count from t0
            # the figures as literal text in the format (tqdm would put ", " before a postfix)
            literal = text.replace("{", "{{").replace("}", "}}")
            count = "" if done is None else "{n}/{total}  " if total is not None else "{n}  "
            self._bar.bar_format = "{desc}: " + self.noun + count + f"{literal} " + \
                ("[{elapsed}<{remaining}]" if total is not None else "[{elapsed}]")
            self._bar.total = total
            self._bar.n = done or 0
            self._bar.refresh()
            return
        wall = self.elapsed()
        if key != self._last_key or wall - self._last > self.log_interval:
            count = "" if done is None else f"{done}/{total}  " if total is not None else f"{done}  "
            end = f"  {eta(done, total, wall)}" if total is not None else ""
            print(f" {self.what}: {self.noun}{count}{text}{end} [{wall:.0f} s]", file=self.stream, flush=True)
            self._last, self._last_key = wall, key

    def note(self, text: str) -> None:
        """A line of its own (a failure), above a terminal's live bar."""
        if self.stream is None or self.sink:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self._waiting is not None:
            self._first_line()
        if self._bar is not None:
            self._bar.close()
            self._bar = None
