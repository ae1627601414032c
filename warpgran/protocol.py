"""The clog-unclog protocol (SPEC §3): a pool of clogged states, then the unclogging of each under vibration.

Each stage is the run loop of :mod:`warpgran.runloop` with the stage's observers, called at every check in this
order: the watch (:class:`~warpgran.runloop.Watch`), the stage's logic (:class:`_Fill`, or :class:`_Unclogging`
and :class:`_Checkpoint`), the lists' rebuild (unclogging only) and the progress line.

**Making the pool** (:func:`make_pool`), one world per fill seed, all in one batch, each world with its own
stage and clock; the host looks at the worlds every ``check_steps`` steps (small per-world arrays computed on
the device, :mod:`warpgran.events`):

1. SETTLE -- filled (the scene's random drop) with the outlet closed by a lid, until the world's kinetic
   energy is below ``protocol.settle_kinetic_energy`` or the time passes ``protocol.settle_time``;
2. FLOW -- the lid is removed; grains below the outlet (y < -exit_depth) leave the world; clogged when no
   grain has left for ``protocol.clog_time`` and the kinetic energy is below ``protocol.clog_kinetic_energy``,
   or when no grain has left for ``protocol.clog_time_max`` whatever the kinetic energy (with gamma_t = 0 the
   tangential springs of an arrested pile can ring above the threshold for good: without this bound one such
   world would hold up its whole batch); a clog with fewer than ``protocol.min_grains`` grains left is
   rejected; an accepted one is captured
   (:class:`~warpgran.pool.ClogState`) with its clogging arch (:mod:`warpgran.arches`).

Batches are repeated with the next seeds until the pool has the requested number of states. Every fill
world's trajectory depends on its seed alone (the neighbour grid is the scene's, stages change at the same
checks in any batch), so the pool for seeds 1..n is the same whatever the batch size.

**Unclogging** (:func:`run_vibration`): a batch of ``slots`` worlds; each :class:`Replica` (a pool state, a
Gamma, a censoring time) is loaded into a free slot, whose inclined walls vibrate at (f, Gamma) from that
step on, until the first grain centre passes below the outlet (y < 0; the unclogging time in periods,
resolved to one check interval) or ``t_max_periods`` (right-censored). A finished slot takes the next replica
at once, so the batch stays full (recycling); Gammas mix freely in one batch. A replica's result is bitwise
independent of its slot and batch (:mod:`warpgran.pool`). With ``record_angles`` the host looks once per
vibration period and records the arch's opening angles (a stroboscopic series, frame 0 at the start).

**Failures.** Every batch (pool and unclogging) has a :class:`~warpgran.guards.WorldWatch`, with the stage's
overlap limit (:func:`~warpgran.timestep.overlap_limit`: the fill's impacts in the pool, the walls' vibration
while unclogging). A world that goes bad (non-finite values, a grain stepping farther than its radius, an
overlap beyond the limit, an energy jump, a neighbour list over capacity) is retired alone at the next check
(a capacity overflow at the end of the chunk of steps that saw it, instead of a
:class:`~warpgran.errors.CapacityError` that would end every world of the batch) and reported with the value
seen and the likely cause; the other worlds go on bitwise unchanged. A fill world that fails counts as neither
accepted nor rejected; a failed replica is a row with ``failed`` set, and its slot takes the next replica.
"""

import dataclasses
import enum
import math
import time
from collections import deque

import numpy as np
import warp as wp

from .arches import chain_gap, find_arch, opening_angles
from .errors import ConfigError, RunError
from .events import count_below, remove_below
from .guards import WorldWatch
from .io import wall_cost_fields
from .timestep import check_time_step, overlap_limit
from .pool import ClogState, build_slots, capture_state, clear_slot, load_state, slot_starts
from .runloop import Observer, Progress, Rebuild, RunLoop, Slots, Watch
from .scene import Scene, build_fill, geometry_of
from .simulate import Simulator

__all__ = ["Stage", "Replica", "make_pool", "run_vibration", "count_work", "replicas_for", "lab_replicas",
           "check_excursions", "replay"]


class Stage(enum.IntEnum):
    SETTLE = 0
    FLOW = 1
    CLOGGED = 2
    REJECTED = 3
    FAILED = 4  # stopped by the watch (warpgran.guards)


@dataclasses.dataclass(frozen=True)
class Replica:
    """One unclogging run: pool state ``state`` (index into the pool list) vibrated at ``gamma`` until it
    unclogs or ``t_max_periods`` periods have passed; in a lab (:func:`run_vibration` with ``waveforms``) its
    walls follow waveform ``waveform`` of the lab instead, and ``gamma`` is that waveform's nominal RMS
    acceleration (NaN for a ramp), for the record only."""

    state: int
    gamma: float
    t_max_periods: float
    waveform: int = -1


def lab_replicas(pool_size: int, waveforms, t_max_periods: float) -> list[Replica]:
    """Every pool state under every waveform of a lab, waveform-major (the same states for all: paired
    comparisons), censored at ``t_max_periods``."""
    return [Replica(k, float(w.rms_acceleration), float(t_max_periods), j) for j, w in enumerate(waveforms)
            for k in range(pool_size)]


def replicas_for(scene: Scene, pool_size: int, gammas) -> list[Replica]:
    """Every pool state at every Gamma, Gamma-major, censored at the scene's ``t_max_periods``."""
    return [Replica(k, float(g), scene.protocol.t_max_periods) for g in gammas for k in range(pool_size)]


def flow_arrested(prot, quiet: float, kinetic_energy: float) -> bool:
    """Whether a flowing world has clogged: no exit for ``quiet`` (sqrt(d1/g)) longer than ``prot.clog_time``
    with its total kinetic energy below ``prot.clog_kinetic_energy``, or longer than ``prot.clog_time_max``
    whatever the energy (with gamma_t = 0 an arch's tangential springs can ring on above the threshold for good,
    and such a world would hold up its whole batch)."""
    return quiet > prot.clog_time and (kinetic_energy < prot.clog_kinetic_energy or quiet > prot.clog_time_max)


def count_work(counters: dict | None, sim, build_seconds: float = 0.0) -> None:
    """Add a finished batch's work to ``counters`` (nothing when None): ``batches``, ``steps`` (its steps, the
    setup step included), ``grain_steps`` (steps times the grains launched, inactive ones included: the measure
    of the engine benchmarks), ``rebuilds`` (neighbour-list rebuild passes, the setup's included), ``worlds``,
    and ``build_seconds``, the host's time building the batch's model and simulator (s)."""
    if counters is None:
        return
    work = {"batches": 1, "steps": sim.steps, "grain_steps": sim.steps * sim.model.grain_count,
            "rebuilds": sim.neighbors.rebuild_count, "worlds": sim.model.world_count}
    for key, value in work.items():
        counters[key] = counters.get(key, 0) + int(value)
    counters["build_seconds"] = counters.get("build_seconds", 0.0) + float(build_seconds)


def make_pool(scene: Scene, *, count: int | None = None, first_seed: int = 1, slots: int = 64, device="cpu",
              check_steps=1000, exit_depth: float = 1.0, on_batch=None, progress="stderr", pair_list=None,
              max_seeds=None, on_failure=None, should_stop=None, seed_count: int | None = None, interrupted=None,
              counters: dict | None = None):
    """Clogged states of ``count`` accepted clogs (fill seeds ``first_seed``, ``first_seed`` + 1, ... in order,
    rejected ones skipped), in batches of at most ``slots`` worlds. Or, with ``seed_count`` instead of
    ``count``, the accepted clogs of exactly the seeds ``first_seed`` .. ``first_seed + seed_count - 1`` (the
    paper's way: fill so many hoppers, keep those that clogged with enough grains; one batch when
    ``seed_count <= slots``, so no small last batch waits on its slowest world). Returns ``(states,
    rejected)`` where ``rejected`` lists (seed, grains_left) of the rejected clogs. ``on_batch(states,
    rejected)`` is called after each batch with that batch's results (to save them as they come), and just before
    it ``on_failure(seed, failure)`` for each of the batch's fill worlds the watch stopped (:mod:`warpgran.guards`;
    it counts as neither accepted nor rejected; an abandoned batch's are not reported, as its seeds are filled
    again). ``max_seeds`` (default 10 count + 10) bounds the seeds tried;
    ``should_stop()``, asked before each batch, ends the pool early (the states so far are returned);
    ``interrupted()``, asked at every check, abandons the batch in hand at once (none of its seeds counts as
    tried, so a resumed run fills them again: a signal need not wait for a batch that may take an hour).
    ``counters`` (a dict) gets each batch's work added, an abandoned one's included (:func:`count_work`)."""
    if (count is None) == (seed_count is None):
        raise ConfigError("make_pool: give exactly one of count (accepted clogs) and seed_count (fill seeds)")
    size, name = (count, "count") if count is not None else (seed_count, "seed_count")
    if not (isinstance(size, (int, np.integer)) and size >= 1):
        raise ConfigError(f"pool {name} = {size!r}: must be an integer >= 1")
    max_seeds = (10 * count + 10 if max_seeds is None else max_seeds) if count is not None else seed_count
    states, rejected = [], []
    seed = first_seed
    t0 = time.perf_counter()
    while (len(states) < count) if count is not None else (seed < first_seed + seed_count):
        if should_stop is not None and should_stop():
            break
        if count is None:  # the next slots seeds of the range
            batch, need = min(slots, first_seed + seed_count - seed), None
        else:
            if seed - first_seed >= max_seeds:
                raise RunError(f"only {len(states)} of {count} clogs accepted from {max_seeds} fill seeds "
                               f"({len(rejected)} rejected with fewer than protocol.min_grains = "
                               f"{scene.protocol.min_grains} grains left, the others stopped by the numerical watch)")
            need = count - len(states)
            # expect the rejection fraction seen so far (at least one world more than needed)
            tried = len(states) + len(rejected)
            frac = (len(states) / tried) if tried else 1.0
            batch = int(min(slots, max(need + 1, math.ceil(need / max(frac, 0.1)))))
        seeds = list(range(seed, seed + batch))
        seed += batch
        made = _clog_batch(scene, seeds, device, check_steps, exit_depth, (progress, t0), len(states), count, pair_list,
                           need=need, on_failure=on_failure, interrupted=interrupted, counters=counters)
        if made is None:
            break
        got, rej, failed = made
        states.extend(got)
        rejected.extend(rej)
        if on_failure is not None:
            for s, failure in failed:
                on_failure(s, failure)
        if on_batch is not None:
            on_batch(got, rej)
    return states, rejected


class _Fill(Observer):
    """The pool's stages at every check (module docstring, 1-2), for the worlds of one batch (a slot per fill
    seed, ``loop.slots``): the lid removed when a world has settled, exits counted while it flows, a clog
    rejected or captured with its arch, the finished worlds deactivated; the loop stops when every world has
    finished, or when the first seeds hold ``need`` accepted clogs."""

    def __init__(self, scene, sim, seeds, lid, watch, exit_depth, every, need=None, on_failure=None, note=print):
        super().__init__(every)
        self.scene, self.sim, self.seeds, self.lid, self.watch = scene, sim, seeds, lid, watch
        self.exit_depth, self.need, self.on_failure, self.note = exit_depth, need, on_failure, note
        self.geometry = geometry_of(scene)
        self.exits = wp.zeros(sim.model.world_count, dtype=wp.int32, device=sim.model.device)
        self.accepted, self.rejected, self.failures = {}, [], []

    def failed(self, w, failure) -> None:
        """A world the watch stopped: neither accepted nor rejected (kept with the batch's results)."""
        self.slots.stage[w] = Stage.FAILED
        self.failures.append((self.seeds[w], failure))
        self.note(f" fill seed {self.seeds[w]}: {failure}")

    def enough(self) -> bool:
        if self.need is None:
            return False
        unfinished = np.flatnonzero(self.slots.stage < Stage.CLOGGED)
        first_open = unfinished[0] if unfinished.size else len(self.slots)
        return sum(1 for w in self.accepted if w < first_open) >= self.need

    def __call__(self, loop):
        sim, model, prot, stage = self.sim, self.sim.model, self.scene.protocol, self.slots.stage
        now = sim.time
        ke, left = self.watch.energy, self.watch.active
        if (stage == Stage.FLOW).any():
            remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=-self.exit_depth, exits=self.exits)
        ex = self.exits.numpy()
        last_exit, last_exits = self.slots.mark, self.slots.mark_count
        x = on = None
        done_worlds = []
        for w in range(len(stage)):
            if stage[w] == Stage.SETTLE and (ke[w] < prot.settle_kinetic_energy or now >= prot.settle_time):
                sim.remove_wall_particles(np.flatnonzero(self.lid & (model.wall_world_np == w)))
                stage[w], last_exit[w], last_exits[w] = Stage.FLOW, now, ex[w]
            elif stage[w] == Stage.FLOW:
                if ex[w] > last_exits[w]:
                    last_exit[w], last_exits[w] = now, ex[w]
                elif flow_arrested(prot, now - last_exit[w], ke[w]):
                    if left[w] < prot.min_grains:
                        stage[w] = Stage.REJECTED
                        self.rejected.append((self.seeds[w], int(left[w])))
                        done_worlds.append(w)
                        continue
                    if x is None:
                        x = sim.state.x.numpy().astype(np.float64)
                        on = sim.control.grain_active.numpy() != 0
                    sel = np.flatnonzero((model.grain_world_np == w) & on)
                    walls = (model.wall_world_np == w) & ~self.lid
                    arch = find_arch(x[sel], model.grain_radius_np[sel], model.wall_position_np[walls],
                                     model.wall_radius_np[walls], outlet_center=self.geometry.width / 2)
                    # arch.grains index the world's active grains, the order capture_state stores them in
                    self.accepted[w] = capture_state(sim, w, exclude_walls=self.lid, seed=self.seeds[w],
                                                     outlet_width=self.scene.hopper.outlet, arch_grains=arch.grains,
                                                     arch_angles=arch.angles)
                    stage[w] = Stage.CLOGGED
                    done_worlds.append(w)
        if done_worlds:
            # a finished world's grains leave every kernel: the batch's tail costs only the worlds still going
            # (worlds never read each other, so the others' trajectories are unchanged, bit for bit)
            sim.deactivate(np.flatnonzero(np.isin(model.grain_world_np, done_worlds)))
        if not (stage < Stage.CLOGGED).any() or self.enough():
            loop.stop()


class _Interrupted(Observer):
    """Abandons the batch at once when ``interrupted()`` turns true (nothing after it runs at that check)."""

    def __init__(self, interrupted, every):
        super().__init__(every)
        self.interrupted, self.hit = interrupted, False

    def __call__(self, loop):
        if self.interrupted():
            self.hit = True
            loop.stop(now=True)


def _clog_batch(scene, seeds, device, check_steps, exit_depth, progress, done_before, target, pair_list, need=None,
                on_failure=None, interrupted=None, counters=None):
    """Fill, settle, open and clog one world per seed; the accepted states in seed order and the rejected
    and the failed ((seed, Failure) pairs) (None when ``interrupted()`` turned true at a check). With ``need``, stop as
    soon as the first seeds, in order up to the first unfinished one, hold ``need`` accepted clogs (the rest of the
    batch is dropped: the pool is the first ``need`` accepted seeds). ``progress`` is (stream, perf_counter() at the
    pool's start)."""
    build_start = time.perf_counter()
    model, lid_walls = build_fill(scene, seeds=seeds, device=device, pair_list=pair_list)
    num = scene.numerics
    check_steps = max(2, (int(check_steps) // 2) * 2)
    sim = Simulator(model, dt=num.dt, skin=num.skin, neighbor_capacity=num.neighbor_capacity, graph_steps=check_steps)
    build_seconds = time.perf_counter() - build_start
    lid = np.zeros(model.wall_particle_count, dtype=bool)
    lid[lid_walls] = True
    # the fill's grains land at free-fall speed: the overlap limit allows the deepest impact such a fall makes
    watch = WorldWatch(sim, dt_crit=check_time_step(scene).dt_crit, max_overlap=overlap_limit(scene))
    slots = Slots.empty(model.world_count, stage=Stage.SETTLE)
    slots.job[:] = np.arange(model.world_count)

    def status(loop):
        counts = {s.name.lower(): int((slots.stage == s).sum()) for s in Stage}
        done = done_before + len(fill.accepted)  # (clogs beyond the need are dropped at the end)
        return (tuple(counts.values()), min(done, target) if target else done, target,
                f"t = {sim.time:7.1f}  " + "  ".join(f"{k} {v}" for k, v in counts.items())
                + f"  ({model.grain_count * sim.steps / max(bar.elapsed(), 1e-9):.2e} grain-steps/s)")

    bar = Progress(progress[0], f"pool L={scene.hopper.outlet:g}", status, check_steps, noun="accepted", t0=progress[1])
    fill = _Fill(scene, sim, seeds, lid, watch, exit_depth, check_steps, need=need, on_failure=on_failure,
                 note=bar.note)
    fill.slots = slots
    stop = _Interrupted(interrupted or (lambda: False), check_steps)
    loop = RunLoop(sim, [stop, Watch(watch, check_steps, on_failure=fill.failed), fill, bar], slots=slots)
    loop.run()
    count_work(counters, sim, build_seconds)
    if stop.hit:
        return None
    order = sorted(fill.accepted)
    rejected, failures = fill.rejected, fill.failures
    if need is not None and len(order) >= need:
        order = order[:need]
        rejected = [(s, n) for s, n in rejected if s < seeds[order[-1]]]
        failures = [(s, f) for s, f in failures if s < seeds[order[-1]]]
    return [fill.accepted[w] for w in order], rejected, failures


def _empty_batch(scene, slots, capacity, device, pair_list, graph_steps, waveforms=None) -> Simulator:
    """A running simulation of empty vibration slots (:func:`~warpgran.pool.build_slots`), its setup step
    done, so that every replica is loaded into it the same way, whenever it comes. ``waveforms``: a lab's
    (their kinds compiled in, with the walls' cost accumulators)."""
    num = scene.numerics
    kinds, modes = (), 0
    if waveforms:
        kinds = sorted({w.kind.value for w in waveforms})
        modes = max([int(w.params.get("modes", 0)) for w in waveforms] + [0])
    model = build_slots(scene, slots=slots, capacity=capacity, device=device, pair_list=pair_list, waveforms=kinds,
                        waveform_modes=modes)
    sim = Simulator(model, dt=num.dt, skin=num.skin, neighbor_capacity=num.neighbor_capacity, graph_steps=graph_steps)
    sim.control.grain_active.zero_()
    sim.setup()
    return sim


def run_vibration(scene: Scene, pool: list[ClogState], replicas: list[Replica], *, slots: int = 64, device="cpu",
                  writer=None, check_steps: int | None = None, record_angles: bool = False, progress="stderr",
                  pair_list=None, pool_rows=None, resume_from: dict | None = None, should_stop=None,
                  on_checkpoint=None, waveforms=None, counters: dict | None = None) -> list[dict]:
    """Vibrate each replica's clogged state until it unclogs or is censored, ``slots`` worlds at a time with
    recycling. Returns one dict per replica (in order) and appends each to ``writer`` as it finishes
    (``pool_state``: ``pool_rows[state]``, the state's row in the file's pool; default the index itself).

    ``check_steps``: steps between the host's looks (default, and required with ``record_angles``: one
    vibration period, which must then be a whole number of steps).

    Every world's neighbour lists are rebuilt at every check, so that a replica's trajectory is a function of
    its state at the checks: ``should_stop()`` (called after each check) ends the run early, and every
    running replica is handed to ``on_checkpoint(k, state, elapsed_steps, series, cost)`` (its current
    :class:`~warpgran.pool.ClogState`; ``cost`` its walls' cost so far, :class:`~warpgran.walls.WallCost`'s row,
    or None outside a lab); ``resume_from`` {replica index: (state, elapsed_steps, series[, cost])}
    continues such replicas, bitwise as if never stopped. Unfinished replicas are None in the returned list.

    **The lab** (``waveforms``, a list of :class:`~warpgran.waveforms.Waveform`): each replica's walls follow
    ``waveforms[replica.waveform]`` from its start (the noise realised from the state's fill seed), and its row
    gets the walls' cost up to its end: ``wall_work`` (m1 g d1), ``rms_acceleration``, ``peak_acceleration`` (g)
    and ``peak_velocity`` (sqrt(g d1)) of the wall motion over its steps (:mod:`warpgran.walls`).

    ``counters`` (a dict) gets the batch's work added (:func:`count_work`)."""
    spp = scene.steps_per_period  # whole and even (validated on load)
    if record_angles and check_steps not in (None, spp):
        raise ConfigError(f"check_steps = {check_steps}: with record_angles it must be one period ({spp})")
    check_steps = spp if check_steps is None else int(check_steps)
    if check_steps % 2:
        raise ConfigError(f"check_steps = {check_steps}: must be even (the step alternates two state buffers)")
    for r in replicas:
        looks = r.t_max_periods * spp / check_steps
        if not (math.isfinite(looks) and abs(looks - round(looks)) < 1e-9):
            raise ConfigError(f"replica t_max_periods = {r.t_max_periods}: must be a whole number of looks (one "
                              f"every {check_steps / spp:g} periods): a replica is followed to the first look at "
                              "or past it")
        if not (0 <= r.state < len(pool)):
            raise ConfigError(f"replica state = {r.state}: must index the pool (0 .. {len(pool) - 1})")
        if waveforms is not None:
            if not (0 <= r.waveform < len(waveforms) and r.t_max_periods > 0):
                raise ConfigError(f"replica waveform = {r.waveform}, t_max_periods = {r.t_max_periods}: need 0 .. "
                                  f"{len(waveforms) - 1} and > 0")
        elif not (r.gamma >= 0 and r.t_max_periods > 0 and r.waveform < 0):
            raise ConfigError(f"replica gamma = {r.gamma}, t_max_periods = {r.t_max_periods}: need >= 0 and > 0"
                              + (" (a waveform needs the lab's waveforms)" if r.waveform >= 0 else ""))
    if not replicas:
        return []
    S = int(min(slots, len(replicas)))
    capacity = max(pool[r.state].grain_count for r in replicas)
    if waveforms is not None:
        check_excursions(scene, pool, replicas, waveforms)
    build_start = time.perf_counter()
    sim = _empty_batch(scene, S, capacity, device, pair_list, check_steps, waveforms)
    build_seconds = time.perf_counter() - build_start
    # from a clog the fastest contact is a vibrating wall's (2 pi f A; a waveform's peak speed): each slot gets the
    # limit of its replica's wall speed when it starts (_Unclogging.start_next), an empty slot the floor's
    watch = WorldWatch(sim, dt_crit=check_time_step(scene).dt_crit, max_overlap=overlap_limit(scene, 0.0))
    slots = Slots.empty(S)
    unclogging = _Unclogging(scene, sim, watch, pool, replicas, slots, check_steps, writer=writer,
                             record_angles=record_angles, pool_rows=pool_rows, resume_from=resume_from,
                             waveforms=waveforms)

    def status(loop):
        u, wall = unclogging, max(bar.elapsed(), 1e-9)
        return ((u.done, u.censored), u.done, len(replicas),
                f"censored {u.censored}  running {slots.busy().size}  {u.done / wall * 60:.3g} replicas/min"
                f"  ({sim.model.grain_count * sim.steps / wall:.2e} slot-grain-steps/s)")

    bar = Progress(progress, f"unclog L={scene.hopper.outlet:g}", status, check_steps, noun="done")
    unclogging.note = bar.note
    observers = [Watch(watch, check_steps), unclogging,
                 _Checkpoint(unclogging, check_steps, should_stop, on_checkpoint), Rebuild(check_steps), bar]
    loop = RunLoop(sim, observers, slots=slots)
    unclogging.fill_slots()
    loop.run()
    count_work(counters, sim, build_seconds)
    return unclogging.results


class _Unclogging(Observer):
    """The unclogging of the replicas in the batch's slots (module docstring), at every check: a frame of each
    running replica's arch angles (``record_angles``), then each replica that unclogged (a grain centre below
    y = 0), reached its censoring time or failed is written and its slot takes the next replica (recycling); the
    loop stops when every slot is empty. ``results`` one dict per replica, None while unfinished."""

    def __init__(self, scene, sim, watch, pool, replicas, slots, every, *, writer=None, record_angles=False,
                 pool_rows=None, resume_from=None, waveforms=None):
        super().__init__(every)
        self.waveforms = waveforms
        self.scene, self.sim, self.watch, self.pool, self.replicas, self.slots = (
            scene, sim, watch, pool, replicas, slots)
        self.writer, self.record_angles, self.pool_rows = writer, record_angles, pool_rows
        self.resume_from = resume_from or {}
        self.spp = scene.steps_per_period
        model = sim.model
        self.g0 = slot_starts(model)
        self.below = wp.zeros(len(slots), dtype=wp.int32, device=model.device)
        self.amplitude = np.zeros(len(slots))
        # each slot's last sound look: the steps its replica had run when the watch last found it sound and it was
        # still clogged, and (a lab) its walls' cost then; a failed replica is censored there (healthy_until)
        self.sound_steps = np.zeros(len(slots), dtype=np.int64)
        self.sound_cost = np.zeros((len(slots), 4))
        self.queue = deque(range(len(replicas)))
        self.results: list = [None] * len(replicas)
        self.done = self.censored = 0
        self.note = print

    def fill_slots(self) -> None:
        """Load the first replicas into every slot and start their vibration."""
        for w in range(len(self.slots)):
            self.start_next(w)
        self._set_vibration()

    def _set_vibration(self) -> None:
        # each slot's walls vibrate from the step its replica began (warpgran.walls: the phase counts whole steps);
        # a lab's slots are set one by one as they start (start_next)
        if self.waveforms is None:
            self.sim.control.set_vibration(self.amplitude, self.scene.vibration.frequency, self.slots.start)

    def start_next(self, w: int) -> None:
        """Slot ``w`` takes the next replica in the queue (a checkpointed one goes on from where it stopped), or
        is emptied when none is left."""
        sim, slots = self.sim, self.slots
        if not self.queue:
            slots.job[w] = -1
            slots.series[w] = None
            clear_slot(sim, w)
            self.amplitude[w] = 0.0
            if self.waveforms is not None:
                sim.control.set_waveform(w, None, start_step=sim.steps)
            return
        k = self.queue.popleft()
        r = self.replicas[k]
        st = self.pool[r.state]
        elapsed_steps = 0
        cost = (0.0, 0.0, 0.0, 0.0)
        if k in self.resume_from:
            current, elapsed_steps, saved, *rest = self.resume_from[k]
            if rest and rest[0] is not None:
                cost = tuple(rest[0])
            load_state(sim, w, current)
            slots.series[w] = [np.asarray(f) for f in saved] if self.record_angles else None
        else:
            load_state(sim, w, st)
            slots.series[w] = [opening_angles(st.x[st.arch_grains])] if self.record_angles else None
        self.watch.reset(w)
        # the slot's own overlap limit, from its replica's fastest wall (a batch's other slots may run sharper ones)
        speed = (2.0 * math.pi * self.scene.vibration.frequency * self.scene.vibration.amplitude(r.gamma)
                 if self.waveforms is None else self.waveforms[r.waveform].peak_velocity_bound(st.seed))
        self.watch.set_overlap_limit(w, overlap_limit(self.scene, speed))
        slots.job[w], slots.start[w] = k, sim.steps - int(elapsed_steps)
        self.sound_steps[w], self.sound_cost[w] = int(elapsed_steps), cost  # a pool or checkpoint state is sound
        if self.waveforms is None:
            self.amplitude[w] = self.scene.vibration.amplitude(r.gamma)
        else:
            sim.control.set_waveform(w, self.waveforms[r.waveform], start_step=int(slots.start[w]), fill_seed=st.seed)
            sim.wall_cost.reset(w, cost)

    def __call__(self, loop):
        sim, slots, g0 = self.sim, self.slots, self.g0
        count_below(sim.model, sim.state, sim.control, y_line=0.0, count=self.below)
        below = self.below.numpy() > 0
        x = sim.state.x.numpy().astype(np.float64) if self.record_angles else None
        cost = sim.wall_cost.read() if self.waveforms is not None else None
        changed = False
        for w in slots.busy():
            k = int(slots.job[w])
            r = self.replicas[k]
            st = self.pool[r.state]
            elapsed = slots.elapsed(w, sim.steps) / self.spp
            fail = loop.failures.get(w)
            if self.record_angles and fail is None:
                slots.series[w].append(opening_angles(x[g0[w] + st.arch_grains]))
            if fail is not None or below[w] or elapsed >= r.t_max_periods - 1e-9:
                self._finish(w, k, elapsed, unclogged=bool(below[w]) and fail is None, fail=fail, x=x, cost=cost)
                self.start_next(w)
                changed = True
            else:
                self.sound_steps[w] = slots.elapsed(w, sim.steps)
                if cost is not None:
                    self.sound_cost[w] = cost[w]
        if changed:
            self._set_vibration()
        if not slots.busy().size:
            loop.stop()

    def _finish(self, w, k, elapsed, *, unclogged, fail, x, cost=None) -> None:
        """Write replica ``k`` (in slot ``w``) and keep its row in ``results``. A failed replica's row says how long
        it was followed: ``healthy_until``, the periods at the look before the one at which the watch stopped it (it
        was sound and clogged then, and the failure came after), with the walls' cost up to that look in a lab."""
        r = self.replicas[k]
        st = self.pool[r.state]
        gap = math.nan
        if unclogged and len(st.arch_grains) >= 2:  # the arch's grains now: this slot's positions only
            a, b = int(self.g0[w]), int(self.g0[w]) + st.grain_count
            xw = x[a:b] if x is not None else self.sim.state.x[a:b].numpy().astype(np.float64)
            gap = chain_gap(xw[st.arch_grains], st.radius[st.arch_grains])
        row = dict(gamma=r.gamma, outlet_width=st.outlet_width, unclog_time=elapsed if unclogged else math.nan,
                   censored=not unclogged and fail is None, failed=fail is not None,
                   grains_left=st.grain_count, arch_size=len(st.arch_grains), t_max=r.t_max_periods, seed=st.seed,
                   pool_state=int(self.pool_rows[r.state]) if self.pool_rows is not None else r.state, unclog_gap=gap,
                   healthy_until=self.sound_steps[w] / self.spp if fail is not None else math.nan)
        if self.waveforms is not None:
            if fail is not None:
                steps, cost_w = int(self.sound_steps[w]), self.sound_cost[w]
            else:
                steps = self.slots.elapsed(w, self.sim.steps)
                cost_w = cost[w] if cost is not None else self.sim.wall_cost.read()[w]
            row.update(waveform=r.waveform, **{k: float(v) for k, v in wall_cost_fields(cost_w, steps).items()})
        angles = np.asarray(self.slots.series[w]) if self.record_angles else None
        if self.writer is not None:
            self.writer.add_replica(angles=st.arch_angles, series=angles, failure=fail, **row)
        if fail is not None:
            self.note(f" replica {k} (pool state {row['pool_state']}, Gamma {r.gamma:g}): {fail}")
        self.results[k] = dict(row, angles=st.arch_angles, series=angles, slot=w, failure=fail)
        self.done += 1
        self.censored += row["censored"]


class _Checkpoint(Observer):
    """When ``should_stop()`` turns true at a check: every running replica's current state is handed to
    ``on_checkpoint(k, state, elapsed_steps, series)`` and the run ends at once (the lists are not rebuilt: the
    saved states are those a resumed run loads, and it rebuilds them on loading)."""

    def __init__(self, unclogging, every, should_stop, on_checkpoint):
        super().__init__(every)
        self.u, self.should_stop, self.on_checkpoint = unclogging, should_stop, on_checkpoint

    def __call__(self, loop):
        if self.should_stop is None or not self.should_stop():
            return
        u, slots = self.u, self.u.slots
        for w in slots.busy():
            k = int(slots.job[w])
            st = u.pool[u.replicas[k].state]
            now_state = capture_state(u.sim, w, seed=st.seed, outlet_width=st.outlet_width,
                                      arch_grains=st.arch_grains, arch_angles=st.arch_angles)
            if self.on_checkpoint is not None:
                cost = u.sim.wall_cost.read()[w] if u.waveforms is not None else None
                self.on_checkpoint(k, now_state, slots.elapsed(w, u.sim.steps), slots.series[w], cost)
        loop.stop(now=True)


def check_excursions(scene, pool, replicas, waveforms) -> None:
    """Every lab replica's wall excursion inside the neighbour skin (the wall particles are binned at rest),
    refused before anything runs in one line naming the waveform."""
    skin = scene.numerics.skin
    for r in replicas:
        wf = waveforms[r.waveform]
        a = wf.excursion(pool[r.state].seed)
        if not a < skin:
            raise ConfigError(f"waveform {wf.name!r}: its walls move up to {a:.4g} d1 "
                              f"(fill seed {pool[r.state].seed}), "
                              f"not inside numerics.skin = {skin:g}: lower its level or raise the skin")


def replay(scene: Scene, state: ClogState, gamma: float, times, *, device="cpu", waveforms=None, waveform: int = -1,
           progress=None):
    """Run one replica again from its clogged state, alone in a batch of one slot, and yield ``(t, sim)`` at
    each of ``times`` (periods since the start of vibration, in increasing order; ``sim`` holds the state at
    t in slot 0). The walls follow the scene's sine at ``gamma``, or in a lab ``waveforms[waveform]`` (every
    waveform of the lab is compiled in, as in the lab's batch; :func:`warpgran.io.replica_scene` reads both from
    a results file). The trajectory is bitwise the original one where the original ran on the same kind of
    device with the same precision (slot independence, :mod:`warpgran.pool`): a replica's snapshots and its
    collapse can be recovered from the pool without storing positions. It is :func:`run_vibration`'s loop with
    the same rebuild at every period (its checks are once per period by default) and no other observer but,
    with ``progress`` (a stream, "stderr", or None), a line every 10 s of the periods replayed (:class:`Progress`:
    a replica that unclogged after 1e4 periods takes minutes to reach on the CPU)."""
    spp = scene.steps_per_period
    lab = waveforms is not None and waveform >= 0
    if lab and not 0 <= waveform < len(waveforms):
        raise ConfigError(f"replay waveform = {waveform}: must index the {len(waveforms)} waveforms")
    sim = _empty_batch(scene, 1, state.grain_count, device, None, spp, waveforms if lab else None)
    load_state(sim, 0, state)
    s0 = sim.steps
    if lab:
        sim.control.set_waveform(0, waveforms[waveform], start_step=s0, fill_seed=state.seed)
    else:
        sim.control.set_vibration(np.array([scene.vibration.amplitude(gamma)]), scene.vibration.frequency,
                                  np.array([s0]))
    times = [float(t) for t in times]
    last = max(times, default=0.0)
    goal = [0.0]  # the next frame's time

    def status(loop):
        done = int((sim.steps - s0) // spp)
        return None, done, int(math.ceil(last)), f"periods (next frame at {goal[0]:g})"

    bar = Progress(progress, "replay", status, spp, noun="") if progress is not None else None
    loop = RunLoop(sim, [Rebuild(spp)] + ([bar] if bar is not None else []))
    try:
        for t in times:
            target = s0 + int(round(t * spp))
            if target < sim.steps:
                raise ConfigError(f"replay times must increase: {t} periods is before the current "
                                  f"{(sim.steps - s0) / spp:g}")
            goal[0] = t
            loop.run_to(target)
            yield (sim.steps - s0) / spp, sim
    finally:
        if bar is not None:
            bar.close()
