"""The device side of a run: steps in chunks (the host's loop around it is :mod:`warpgran.runloop`). One step is

    1. half-kick, drift              (fused with 3 and 4 in :func:`warpgran.integrate.step`, LAMMPS order)
    2. move walls                    (wall particles are placed by their motion law, tabulated per chunk)
    3. forces                        (pairs with tangential history, flat walls, gravity; quasi-2D)
    4. half-kick
    5. rebuild neighbours where the skin is used up (per world; :mod:`warpgran.neighbors`)

The steps are captured in a graph of ``graph_steps`` steps, the rebuild as a conditional node (a CUDA graph
on the GPU; Warp's launch recording on the CPU, the same code), so a run costs one graph launch per chunk and
no host synchronisation inside it. After each chunk the host checks the neighbour capacity (one small copy of
the per-world overflow counters, :mod:`warpgran.neighbors`): a plain simulator raises
:class:`~warpgran.errors.CapacityError` on overflow; one with a :class:`~warpgran.guards.WorldWatch` attached
(``watch``, set by the watch) retires the overflowing worlds alone and reports them at its next check. Inside a
graph the conditional rebuild cannot stop a world, and reading the counters after every rebuild would cost a
host synchronisation per rebuild; a world whose list was truncated has wrong forces from that build on, but
worlds share no list entry, so retiring it at the end of the chunk (at most ``graph_steps`` steps later)
leaves every other world bitwise as it would be. A remainder shorter than a chunk runs eagerly.
"""


import functools
import math
import numbers

import numpy as np
import warp as wp

from . import _check
from .errors import ConfigError
from .integrate import step
from .model import Control, Model, State
from .neighbors import NeighborList
from .walls import WallCost, WallMotion

__all__ = ["Simulator"]


@wp.kernel(enable_backward=False)
def _advance_clock(steps: int, clock_out: wp.array(dtype=wp.int64)):
    clock_out[0] = clock_out[0] + wp.int64(steps)


DT_MAX = 1.0
"""The time step is below 1 sqrt(d1/g): in one step of 1 a grain at rest falls g dt^2 / 2 = half its
diameter, so no contact can be resolved (the stable steps of the paper's contacts are ~1e-3 or less)."""


LAUNCH = {"float32": (128, 64), "float64": (128, 96), "mixed": (128, 72)}
"""The step kernel's launch on CUDA per precision, (threads per block, register cap): the fastest of those
timed at R = 1000 worlds of the paper scene on an H100 (docs/performance.md, 2026-12-24; engine.json): float32
6.44e9 grain-steps/s against 5.56e9 with blocks of 256 and no cap (the launch used before), mixed 5.93e9 against
5.00e9, float64 3.49e9 against 3.30e9 with blocks of 128 and no cap. A cap trades registers for resident warps
(the kernel waits on memory latency) until its spills cost more. The launch changes only how registers are
allocated, not the arithmetic (tools/bench_gpu_ab.py records each launch's final state to compare). On the CPU
neither value is used."""


class Simulator:
    """Advances a :class:`~warpgran.model.Model`'s worlds in time.

    ``dt`` time step (time units sqrt(d1/g)), a real number (not a bool) with 0 < dt < :data:`DT_MAX`;
    ``neighbor_capacity`` neighbour slots per grain, an integer with capacity x grains < 2^31 (int32 slot
    indices); ``skin`` extra search distance (length), 0 < skin <= the domain's larger side (a larger skin
    lists no more pairs in a world of grains inside the domain and only delays rebuilds);
    ``graph_steps`` steps per captured graph (even; on the CPU the largest even
    divisor of it up to 50, since recording is slow and replaying cheap there).
    ``block_dim`` and ``max_registers`` tune the step kernel's launch on CUDA (docs/performance.md): None takes the
    precision's measured best (:data:`LAUNCH`), ``max_registers = 0`` no cap.
    ``graph``: capture chunks of ``graph_steps`` steps and replay them (CUDA graphs with a conditional node
    for the rebuild; on the CPU Warp's launch recording, which removes the per-launch Python cost); default
    on where supported. The same captured code runs on the CPU in the tests.
    ``state`` and ``control`` default to the builder's initial ones. ``self.state`` is the current state
    (positions at ``self.time``). ``watch``: the :class:`~warpgran.guards.WorldWatch` attached to this
    simulator (None until one is made for it), which then takes over the capacity check (module docstring).
    """

    def __init__(self, model: Model, *, dt: float, neighbor_capacity: int = 32, skin: float = 0.1,
                 state: State | None = None, control: Control | None = None, graph_steps: int = 50,
                 block_dim: int | None = None, max_registers: int | None = None, graph: bool | None = None):
        dt = _check.real("dt", dt, f"finite and > 0, below {DT_MAX:g} (time step in sqrt(d1/g))")
        if not (math.isfinite(dt) and 0.0 < dt < DT_MAX):
            raise ConfigError(f"dt = {dt!r}: must be finite and > 0, below {DT_MAX:g} (time step in sqrt(d1/g): "
                              f"in a step of {DT_MAX:g} a grain at rest falls half its diameter)")
        if isinstance(graph_steps, bool) or not (isinstance(graph_steps, numbers.Integral) and graph_steps >= 2
                                                 and graph_steps % 2 == 0):
            raise ConfigError(f"graph_steps = {graph_steps!r}: must be an even integer >= 2")
        self.model = model
        self.dt = dt
        self.control = control if control is not None else model.control()
        self.neighbors = NeighborList(model, capacity=neighbor_capacity, skin=skin)
        self.state = state if state is not None else model.state()
        self._spare = model.state()
        self.clock = wp.zeros(1, dtype=wp.int64, device=model.device)
        if not model.device.is_cuda:
            # recording a CPU graph costs about 1 ms per launch (Warp packs every argument once) while a replay
            # is nearly free: record a short chunk (the largest even divisor of graph_steps up to 50) and replay
            # it; the chunking does not change the arithmetic of any step
            graph_steps = max(d for d in range(2, min(graph_steps, 50) + 1, 2) if graph_steps % d == 0)
        self.wall_motion = WallMotion(model, steps=graph_steps)
        self.wall_cost = WallCost(model)  # the walls' work and motion per world (Features.wall_costs; else dummies)
        self.steps = 0  # host copy of the clock: step index n of self.state.x
        self.graph_steps = graph_steps
        best_block, best_cap = LAUNCH[model.precision.value]
        block_dim = _check.integer("block_dim", best_block if block_dim is None else block_dim, 1, 1024,
                                   " (threads per CUDA block)")
        max_registers = _check.integer("max_registers", best_cap if max_registers is None else max_registers, 0,
                                       255, " (registers per thread of the step kernel on CUDA; 0: no cap)")
        self._launch = {"block_dim": int(block_dim), "max_registers": int(max_registers) or None}
        self._graphs = {}  # one per starting buffer: an odd eager chunk leaves the state in the other one
        self._recorded = {}
        if graph is None:
            graph = wp.is_conditional_graph_supported() if model.device.is_cuda else True
        self._use_graph = bool(graph)
        self.watch = None

    @property
    def time(self) -> float:
        """Time of ``state.x`` (velocities are half a step earlier)."""
        return self.steps * self.dt

    # -- one step -------------------------------------------------------------------------------------------
    def _rebuild(self):
        self.neighbors.rebuild(self.state.x, self.control)

    def _step(self, substep: int, setup: bool = False):
        if setup or self._use_graph:
            step(self.model, self.state, self._spare, self.control, self.neighbors, wall_motion=self.wall_motion,
                 wall_work=self.wall_cost.grain_work, substep=substep, dt=self.dt, setup=setup, **self._launch)
        else:
            # eager path: replay recorded launches (packing the kernel arguments anew each step would cost as
            # much as the step itself for a small world on the CPU)
            key = id(self.state)
            if key not in self._recorded:
                self._recorded[key] = step(self.model, self.state, self._spare, self.control, self.neighbors,
                                           wall_motion=self.wall_motion, wall_work=self.wall_cost.grain_work,
                                           substep=substep, dt=self.dt, record=True, **self._launch)
            for cmd in self._recorded[key]:
                cmd.set_param_by_name("motion_row", substep * self.model.world_count)
                cmd.launch()
        self.state, self._spare = self._spare, self.state
        # bind the positions now: inside a graph the body is replayed long after the Python buffer swap
        wp.capture_if(self.neighbors.rebuild_any,
                      on_true=functools.partial(self.neighbors.rebuild, self.state.x, self.control))

    def setup(self) -> None:
        """Perform the setup force evaluation now (what the first :meth:`run` does, step 1), if not done yet:
        a batch whose slots are filled later starts its clock first, so that every slot is loaded into a
        running simulation the same way."""
        if self.steps == 0:
            self._check_vibration()
            self._setup()

    def _setup(self):
        self.neighbors.request_rebuild()
        self._rebuild()
        self.wall_motion.tabulate(self.control, dt=self.dt, steps=1, clock=self.clock)
        self._step(0, setup=True)
        self.wall_cost.fold(self.wall_motion, 1)
        wp.launch(_advance_clock, dim=1, inputs=[1], outputs=[self.clock], device=self.model.device)
        self.steps = 1

    def deactivate(self, grains) -> None:
        """Remove grains (indices) from their worlds: every kernel skips them from now on and their worlds'
        neighbour lists are rebuilt at once. ``grains``: an index or a list of them, integers in 0 .. N - 1
        (a negative index is refused, not counted from the end)."""
        grains = _check.indices("deactivate grains", grains, self.model.grain_count, "grains")
        self.control.deactivate(grains)
        self.request_rebuild(np.unique(self.model.grain_world_np[grains]))

    def remove_wall_particles(self, walls) -> None:
        """Take wall particles (indices) out of their worlds, e.g. the lid that closes the outlet while a
        hopper fills; their worlds' neighbour lists are rebuilt at once. ``walls``: an index or a list of them,
        integers in 0 .. B - 1."""
        walls = _check.indices("remove_wall_particles walls", walls, self.model.wall_particle_count,
                               "wall particles")
        active = self.control.wall_active.numpy()
        active[walls] = 0
        self.control.wall_active.assign(active)
        self.request_rebuild(np.unique(self.model.wall_world_np[walls]))

    def request_rebuild(self, worlds=None) -> None:
        """Rebuild the neighbour lists of ``worlds`` (all by default) before the next step, e.g. after
        grains were deactivated or moved by hand. ``worlds``: None, a world id or a list of them, integers in
        0 .. world_count - 1."""
        if worlds is not None:
            worlds = _check.indices("request_rebuild worlds", worlds, self.model.world_count, "worlds")
        self.neighbors.request_rebuild(worlds)
        self._rebuild()

    # -- runs -----------------------------------------------------------------------------------------------
    def run(self, steps: int) -> None:
        """Advance ``steps`` steps (the first call also performs LAMMPS's setup force evaluation, counted as
        step 1 of the run: it computes the forces at t = 0 and moves the grains to t = dt)."""
        steps = _check.integer("steps", steps, 0)
        self._check_vibration()
        if steps and self.steps == 0:
            self._setup()
            steps -= 1
        dev = self.model.device
        while steps:
            chunk = min(steps, self.graph_steps)
            if self._use_graph and chunk == self.graph_steps:
                key = id(self.state)
                if key not in self._graphs:
                    self._graphs[key] = self._capture()
                wp.capture_launch(self._graphs[key])
            else:
                self.wall_motion.tabulate(self.control, dt=self.dt, steps=chunk, clock=self.clock)
                for k in range(chunk):
                    self._step(k)
                self.wall_cost.fold(self.wall_motion, chunk)
                wp.launch(_advance_clock, dim=1, inputs=[chunk], outputs=[self.clock], device=dev)
            self.steps += chunk
            steps -= chunk
            self._check_capacity()

    def _check_capacity(self):
        """After a chunk: a neighbour-capacity overflow raises, or with a watch retires those worlds alone."""
        if self.watch is None:
            self.neighbors.check_overflow()
        else:
            self.watch.retire_overflow()

    def _check_vibration(self):
        """Wall particles are binned at rest, so their amplitude must stay inside the skin."""
        amp = self.control.vibration_amplitude
        if amp is None:
            return
        a = amp.numpy()
        if a.size and float(np.abs(a).max()) >= self.neighbors.skin:
            w = int(np.argmax(np.abs(a)))
            raise ConfigError(f"vibration amplitude of world {w} = {float(a[w])!r}: must be smaller than the "
                              f"neighbour skin {self.neighbors.skin} (raise the skin)")

    def _capture(self):
        # buffers alternate within the graph; an even chunk leaves self.state where it started
        first = self.state
        with wp.ScopedCapture(device=self.model.device, force_module_load=True) as capture:
            self.wall_motion.tabulate(self.control, dt=self.dt, clock=self.clock)
            for k in range(self.graph_steps):
                self._step(k)
            self.wall_cost.fold(self.wall_motion, self.graph_steps)
            wp.launch(_advance_clock, dim=1, inputs=[self.graph_steps], outputs=[self.clock], device=self.model.device)
        assert self.state is first
        return capture.graph

    def synchronize(self) -> None:
        wp.synchronize_device(self.model.device)
