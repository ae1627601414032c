"""Numerical safety: the per-world watch that stops a world going bad (the critical time step of a scene is
:mod:`warpgran.timestep`).

**Watch** (:class:`WorldWatch`). Many worlds run in one batch; a world that goes bad is retired alone (its
grains deactivated, so no kernel reads them again; worlds share no list entry, so every other world goes on
bitwise as it would without it) and reported as a :class:`Failure` with the quantity, the value seen, the limit,
the likely cause and, only where the time step plausibly caused it, a smaller dt. What it watches, per world:

* non-finite values: any non-finite position, velocity, spin or force of an active grain, or kinetic energy
  (at each host check);
* a grain stepping farther than its own radius in one step, the sufficient test for two grains passing through
  each other unseen (recorded inside the step kernel at every step, :func:`warpgran.integrate.make_kick_drift`;
  the value is the largest displacement in radii, with the grain's speed);
* deep overlaps: the deepest overlap as a fraction of the smaller radius (grain pairs, wall particles at rest
  position plus the world's vibration offset, flat walls) at the check, and the deepest one beyond the limit
  at any force evaluation since the last check (an atomic max per world in the force kernel,
  :mod:`warpgran.contact`, so a transient contact that has opened again is reported with the overlap it
  reached, not with the limit);
* a jump of the kinetic energy by more than ``ke_jump`` over the previous check (above a floor);
* neighbour-capacity overflow: a grain with more partners than the list holds (its list is truncated and its
  world's forces wrong from that build on); the simulator asks the watch after every chunk of steps
  (:meth:`WorldWatch.retire_overflow`) instead of raising :class:`~warpgran.errors.CapacityError`.

The likely cause (:func:`diagnose`): the time step is suspected when dt exceeds the safe fraction
:data:`~warpgran.timestep.STRICT_FACTOR` of the estimated critical step ``dt_crit``
(:func:`warpgran.timestep.critical_time_step`), or when no estimate was given. For a
one-step displacement, an overlap or a capacity overflow with dt inside that bound, the cause names what else
does it (grains placed on top of each other or crowded, a wall driven into grains, a state loaded wrong) and no
smaller dt is suggested. Non-finite values and energy jumps are the symptoms of an unstable integration: they
always come with a smaller dt, and the cause says whether dt or something else is the likelier source.
"""

import dataclasses
import functools
import math

import numpy as np
import warp as wp

from .errors import ConfigError
from .model import Features, Model, control_arrays_type, model_arrays_type, state_arrays_type
from .neighbors import list_funcs, neighbor_arrays_type
from .timestep import STRICT_FACTOR
from .walls import WallMotion, motion_type

__all__ = ["WorldWatch", "Failure", "diagnose", "NONFINITE", "OVERLAP", "ENERGY", "PASS_THROUGH", "CAPACITY"]

NONFINITE, OVERLAP, ENERGY, PASS_THROUGH, CAPACITY = 1, 2, 4, 8, 16
_NAMES = {NONFINITE: "non-finite value", OVERLAP: "overlap", ENERGY: "kinetic energy jump",
          PASS_THROUGH: "one-step displacement", CAPACITY: "neighbour capacity"}
_UNITS = {"non-finite value": "grains", "overlap": "of the smaller radius", "kinetic energy jump": "x",
          "one-step displacement": "radii", "neighbour capacity": "partners"}


@dataclasses.dataclass(frozen=True)
class Failure:
    """A world retired by the watch: ``world``, ``step`` (the host check that saw it), ``quantity`` (its
    name: ``non-finite value``, ``one-step displacement``, ``overlap``, ``kinetic energy jump`` or
    ``neighbour capacity``), ``value`` (what was seen: non-finite grains, displacement in radii, overlap as a
    fraction of the smaller radius, energy growth factor, partners a grain needed), ``suggested_dt`` (a dt to
    rerun with, half the current one or the safe fraction of the estimated critical step if that is smaller; NaN where
    dt is not the likely cause), ``limit`` (the value's limit; NaN for non-finite values) and ``cause`` (the
    likely cause, one sentence, :func:`diagnose`). ``str()`` is the one-line report."""

    world: int
    step: int
    quantity: str
    value: float
    suggested_dt: float
    limit: float = math.nan
    cause: str = ""

    def __str__(self):
        unit = _UNITS.get(self.quantity, "")
        value = f"{self.value:.3g}" + ("x" if unit == "x" else f" {unit}" if unit else "")
        limit = f" (limit {self.limit:.3g})" if math.isfinite(self.limit) else ""
        cause = f"; likely cause: {self.cause}" if self.cause else ""
        rerun = f"; rerun with dt <= {self.suggested_dt:.3g}" if math.isfinite(self.suggested_dt) else ""
        return f"world {self.world} stopped at step {self.step}: {self.quantity} = {value}{limit}{cause}{rerun}"


def diagnose(quantity: int, value: float, *, dt: float, dt_crit: float | None, speed: float = math.nan,
             capacity: int | None = None) -> tuple[str, float]:
    """``(cause, suggested_dt)`` of a failure (module docstring): ``quantity`` one of the flags, ``value`` as in
    :class:`Failure`, ``speed`` the grain's speed for a one-step displacement, ``capacity`` the list's slots.
    dt is suspected when ``dt > STRICT_FACTOR dt_crit`` (or ``dt_crit`` is None), and for non-finite values and
    energy jumps whatever dt; ``suggested_dt`` is then min(dt / 2, STRICT_FACTOR dt_crit), else NaN.

    Why that fraction: at and below :data:`warpgran.timestep.STRICT_FACTOR` (0.15) of the estimate every case of
    the stability map (docs/accuracy.md) is stable and keeps its energy within 1 %, so the integration alone
    does not blow a contact of the scene up; a deep overlap, a pass-through or a crowded list there has another
    source (the paper scene's dt = 1e-4 is 0.068 of its dt_crit)."""
    known = dt_crit is not None and math.isfinite(dt_crit) and dt_crit > 0.0
    suspect = not known or dt > STRICT_FACTOR * dt_crit
    if not known:
        dt_note = f"dt = {dt:.3g} (no critical-step estimate given)"
    elif suspect:
        dt_note = f"dt = {dt:.3g} is above {STRICT_FACTOR:g} of the estimated critical step {dt_crit:.3g}"
    else:
        dt_note = f"dt = {dt:.3g} is {dt_crit / dt:.3g}x inside the estimated critical step {dt_crit:.3g}"
    if quantity == NONFINITE:
        cause = (f"the integration went unstable ({dt_note})" if suspect else
                 f"a value became non-finite although {dt_note}: grains placed exactly on top of each other, a "
                 "non-finite value loaded into the state, or a contact stiffer or faster than the estimate")
        suspect = True
    elif quantity == ENERGY:
        cause = (f"the integration is gaining energy ({dt_note})" if suspect else
                 f"the kinetic energy grew {value:.3g}x in one check although {dt_note}: a deep overlap released "
                 "(grains placed on top of each other), a wall driven into grains, or a contact stiffer or faster "
                 "than the estimate")
        suspect = True
    elif quantity == PASS_THROUGH:
        moved = (f"a grain stepped farther than its radius at speed {speed:.3g}, so it can pass through a partner "
                 "unseen")
        cause = (f"{moved}: an unstable integration, or a step too long for that speed ({dt_note})" if suspect else
                 f"{moved}, a speed no contact of the scene makes while {dt_note}: a grain placed or set moving by "
                 "hand (a state loaded wrong) or flung by a deep overlap released")
    elif quantity == OVERLAP:
        cause = (f"contacts too stiff or impacts too fast for the time step: grains ran into each other deeper "
                 f"than any impact of the scene ({dt_note})" if suspect else
                 f"an overlap deeper than any impact of the scene makes while {dt_note}: grains placed on top of "
                 "each other, or pressed together by a wall driven into them or a state loaded wrong")
    elif quantity == CAPACITY:
        cap = f"{capacity} slots" if capacity is not None else "the capacity"
        cause = (f"grains crowded together: a grain had {value:.0f} partners within R_i + R_j + skin but the "
                 f"neighbour list holds {cap}, so the world's forces were wrong from that list build on: "
                 + (f"grains placed on top of each other, squeezed by a wall or crushed by an unstable integration "
                    f"({dt_note})" if suspect else
                    f"grains placed on top of each other or squeezed by a wall ({dt_note})")
                 + "; raise numerics.neighbor_capacity (or reduce the skin) if the packing is sound")
    else:
        raise ValueError(f"unknown watch quantity {quantity!r}")
    suggest = (min(0.5 * dt, STRICT_FACTOR * dt_crit) if known else 0.5 * dt) if suspect else math.nan
    return cause, suggest


@functools.lru_cache(maxsize=None)
def _kernels(features: Features):
    vec2 = features.precision.vec2
    slot_of, partner_of, _ = list_funcs(features)
    moving = features.moving_walls
    has_walls = features.wall_particles
    has_planes = features.planes
    ModelArrays = model_arrays_type(features)
    ControlArrays = control_arrays_type(features)
    StateArrays = state_arrays_type(features)
    NeighborArrays = neighbor_arrays_type(features)
    mvec = motion_type(features)

    @wp.kernel(module="unique", enable_backward=False)
    def grain_health(m: ModelArrays, control: ControlArrays, state_in: StateArrays, neighbors_in: NeighborArrays,
                     wall_motion: wp.array(dtype=mvec),
                     bad_out: wp.array(dtype=wp.int32), overlap_out: wp.array(dtype=wp.float64)):
        i = wp.tid()
        bad_out[i] = 0
        overlap_out[i] = wp.float64(0.0)
        if control.grain_active[i] == 0:
            return
        x = state_in.x
        xi = x[i]
        vi = state_in.v[i]
        fi = state_in.f[i]
        finite = wp.isfinite(xi[0]) and wp.isfinite(xi[1]) and wp.isfinite(vi[0]) and wp.isfinite(vi[1])
        finite = finite and wp.isfinite(state_in.omega[i]) and wp.isfinite(fi[0]) and wp.isfinite(fi[1])
        if not finite:
            bad_out[i] = 1
            return
        n = m.grain_radius.shape[0]
        index = neighbors_in.index
        capacity = index.shape[0] // n
        ri = wp.float64(m.grain_radius[i])
        worst = wp.float64(0.0)
        for k in range(neighbors_in.count[i]):
            j = partner_of(index[slot_of(i, k, n, capacity)])
            xj = wp.vec2d(wp.float64(0.0), wp.float64(0.0))
            rj = wp.float64(0.0)
            if j < n:
                if control.grain_active[j] == 0:
                    continue
                xj = wp.vec2d(wp.float64(x[j][0]), wp.float64(x[j][1]))
                rj = wp.float64(m.grain_radius[j])
            else:
                if wp.static(has_walls):
                    b = j - n
                    if control.wall_active[b] == 0:
                        continue
                    xj = wp.vec2d(wp.float64(m.wall_position[b][0]), wp.float64(m.wall_position[b][1]))
                    if wp.static(moving):
                        if m.wall_moving[b] != 0:
                            xj = wp.vec2d(xj[0], xj[1] + wp.float64(wall_motion[m.grain_world[i]][0]))
                    rj = wp.float64(m.wall_radius[b])
            d = wp.vec2d(wp.float64(xi[0]), wp.float64(xi[1])) - xj
            depth = ri + rj - wp.length(d)
            worst = wp.max(worst, depth / wp.min(ri, rj))
        if wp.static(has_planes):
            for p in range(m.plane_point.shape[0]):
                dist = wp.float64(wp.dot(vec2(xi - m.plane_point[p]), m.plane_normal[p]))
                worst = wp.max(worst, (ri - dist) / ri)
        overlap_out[i] = worst

    @wp.kernel(module="unique", enable_backward=False)
    def world_health(grains: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32),
                     bad: wp.array(dtype=wp.int32), overlap: wp.array(dtype=wp.float64),
                     world_bad_out: wp.array(dtype=wp.int32), world_overlap_out: wp.array(dtype=wp.float64)):
        w = wp.tid()
        nbad = int(0)
        worst = wp.float64(0.0)
        for k in range(offsets[w], offsets[w + 1]):
            i = grains[k]
            nbad += bad[i]
            worst = wp.max(worst, overlap[i])
        world_bad_out[w] = nbad
        world_overlap_out[w] = worst

    @wp.kernel(module="unique", enable_backward=False)
    def stop_worlds(m: ModelArrays, stopped: wp.array(dtype=wp.int32), grain_active_out: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if stopped[m.grain_world[i]] != 0:
            grain_active_out[i] = 0

    return grain_health, world_health, stop_worlds


class WorldWatch:
    """The per-world watch of a :class:`~warpgran.simulate.Simulator` (module docstring); making one attaches it
    (``sim.watch``), so that a neighbour-capacity overflow retires the world instead of raising.

    ``max_overlap``: the deepest allowed overlap as a fraction of the smaller radius (the protocol gives each
    stage :func:`warpgran.timestep.overlap_limit`: 1.5x the deepest impact the stage can make, at least 0.2; a
    Hertz contact in a settled pile of the paper's materials overlaps by less than 0.05 of a radius, up to 4 %
    at the bottom of the paper's settled pile, about 80 grains deep); ``ke_jump``: the largest allowed growth of
    a world's kinetic energy from one check to the next, above ``ke_floor`` per grain (M g d1); ``dt_crit``
    (the estimated critical step) for the cause and the suggestion (:func:`diagnose`).

    :meth:`check` returns the new :class:`Failure` list (capacity overflows retired since the last check
    first) and retires those worlds; ``failed`` (R,) bool."""

    def __init__(self, sim, *, max_overlap: float = 0.2, ke_jump: float = 1e3, ke_floor: float = 1e-2,
                 dt_crit: float | None = None):
        from .events import WorldIndex

        for key, value, lo in (("max_overlap", max_overlap, 0.0), ("ke_jump", ke_jump, 1.0),
                               ("ke_floor", ke_floor, 0.0)):
            if not (math.isfinite(value) and value > lo):
                raise ConfigError(f"watch {key} = {value!r}: must be finite and > {lo}")
        self.sim = sim
        m: Model = sim.model
        self.max_overlap, self.ke_jump, self.ke_floor = float(max_overlap), float(ke_jump), float(ke_floor)
        self.dt_crit = dt_crit
        self.index = WorldIndex(m)
        n, r, dev = m.grain_count, m.world_count, m.device
        self._bad = wp.zeros(n, dtype=wp.int32, device=dev)
        self._overlap = wp.zeros(n, dtype=wp.float64, device=dev)
        self._world_bad = wp.zeros(r, dtype=wp.int32, device=dev)
        self._world_overlap = wp.zeros(r, dtype=wp.float64, device=dev)
        self._motion = WallMotion(m, steps=1)  # the walls' offsets at the check, from warpgran.walls' own law
        self._energy = wp.zeros(r, dtype=wp.float64, device=dev)
        self._active = wp.zeros(r, dtype=wp.int32, device=dev)
        self._stop = wp.zeros(r, dtype=wp.int32, device=dev)
        self.prev_energy = None
        self.failed = np.zeros(r, dtype=bool)
        self._pending: list[Failure] = []
        nb = sim.neighbors
        nb.set_overlap_limit(self.max_overlap)
        self.overlap_limit = np.full(r, self.max_overlap)  # per world: set_overlap_limit changes a slot's
        for record in (nb.deep_overlap, nb.pass_through, nb.pass_speed):
            record.zero_()
        sim.watch = self

    def _wall_offsets(self):
        """Tabulate the walls' offsets at the current step (warpgran.walls: the law the step kernel uses)."""
        sim = self.sim
        self._motion.tabulate(sim.control, dt=sim.dt, steps=1, clock=sim.clock)

    def measure(self) -> dict[str, np.ndarray]:
        """Per world (R,) host arrays: ``bad`` non-finite grains, ``overlap`` the deepest overlap fraction now,
        ``energy`` kinetic energy, ``active`` active grains, and the step kernels' records since the last call
        (then cleared): ``deep`` the deepest overlap beyond the limit, ``passed`` the largest one-step
        displacement beyond a grain's radius (radii) and ``speed`` that grain's speed (0 where none)."""
        from .events import world_kinetic_energy

        sim, m = self.sim, self.sim.model
        health, world_health, _ = _kernels(m.features)
        self._wall_offsets()
        st, nb = sim.state, sim.neighbors
        wp.launch(health, dim=m.grain_count, device=m.device,
                  inputs=[m.arrays, sim.control.arrays, st.arrays, nb.arrays, self._motion.table],
                  outputs=[self._bad, self._overlap])
        wp.launch(world_health, dim=m.world_count, device=m.device,
                  inputs=[self.index.grains, self.index.offsets, self._bad, self._overlap],
                  outputs=[self._world_bad, self._world_overlap])
        world_kinetic_energy(m, st, sim.control, self.index, energy=self._energy, active_count=self._active)
        out = dict(bad=self._world_bad.numpy(), overlap=self._world_overlap.numpy(), energy=self._energy.numpy(),
                   active=self._active.numpy())
        for key, record in (("deep", nb.deep_overlap), ("passed", nb.pass_through), ("speed", nb.pass_speed)):
            out[key] = record.numpy().copy()  # on the CPU numpy() is a view of the array zeroed next
            record.zero_()
        return out

    def set_overlap_limit(self, worlds, fraction: float) -> None:
        """World ``worlds``' overlap limit (fraction of the smaller radius; ``max_overlap`` for every world at first):
        a slot that takes a replica of a gentler or a sharper wall motion is watched by its own limit, whatever the
        other slots run, so a replica's failure does not depend on its batch."""
        if not (math.isfinite(fraction) and fraction > 0.0):
            raise ConfigError(f"watch overlap limit = {fraction!r}: must be finite and > 0")
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        self.overlap_limit[worlds] = float(fraction)
        self.sim.neighbors.set_overlap_limit(float(fraction), worlds)

    def reset(self, worlds) -> None:
        """Forget the energy history of ``worlds`` (a slot that took a new replica) and clear their failure."""
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        self.failed[worlds] = False
        if self.prev_energy is not None:
            self.prev_energy[worlds] = np.nan

    def _failure(self, w, q, value, limit, **kw) -> Failure:
        cause, suggest = diagnose(q, value, dt=self.sim.dt, dt_crit=self.dt_crit, **kw)
        return Failure(int(w), int(self.sim.steps), _NAMES[q], float(value), suggest, float(limit), cause)

    def retire_overflow(self) -> list[Failure]:
        """Retire every running world whose neighbour list overflowed since the last call (the simulator calls
        this after every chunk of steps; one small copy): a truncated list makes that world's forces wrong from
        its build on, while no other world reads it. The failures are returned and also kept for the next
        :meth:`check`. The counters are cleared (also those of worlds already retired, so a slot that takes a
        new replica starts clean)."""
        nb = self.sim.neighbors
        over = nb.overflowed()
        hit = np.flatnonzero(over)
        if not hit.size:
            return []
        new = [self._failure(w, CAPACITY, over[w], nb.capacity, capacity=nb.capacity)
               for w in hit if not self.failed[w]]
        nb.clear_overflow(hit)
        if new:
            self.stop([f.world for f in new])
            self._pending.extend(new)
        return new

    def check(self) -> list[Failure]:
        """Measure every running world (module docstring), retire those that trip and return their failures,
        after those of :meth:`retire_overflow` since the last check. One failure per world, the first of:
        one-step displacement, non-finite value, overlap, kinetic energy jump (a grain flung through another
        usually also overlaps it deeply, gains energy and may end non-finite: the step that was too long came
        first, and a non-finite grain cannot record one)."""
        self.retire_overflow()
        new, self._pending = self._pending, []
        mes = self.measure()
        bad, overlap, energy, active, deep = (mes[k] for k in ("bad", "overlap", "energy", "active", "deep"))
        passed, speed = mes["passed"], mes["speed"]
        prev = self.prev_energy if self.prev_energy is not None else np.full_like(energy, np.nan)
        floor = self.ke_floor * np.maximum(active, 1)
        jump = np.isfinite(prev) & (energy > self.ke_jump * np.maximum(prev, floor))
        for w in np.flatnonzero(~self.failed):
            if passed[w] > 0.0:
                new.append(self._failure(w, PASS_THROUGH, passed[w], 1.0, speed=float(speed[w])))
            elif bad[w] or not np.isfinite(energy[w]):
                new.append(self._failure(w, NONFINITE, bad[w], math.nan))
            elif overlap[w] > self.overlap_limit[w] or deep[w] > 0.0:
                # the deepest overlap seen: now, or at a force evaluation since the last check
                new.append(self._failure(w, OVERLAP, max(overlap[w], deep[w]), self.overlap_limit[w]))
            elif jump[w]:
                new.append(self._failure(w, ENERGY, energy[w] / max(prev[w], floor[w]), self.ke_jump))
        self.prev_energy = np.where(np.isfinite(energy), energy, np.nan)
        self.energy, self.active = energy, active
        fresh = [f.world for f in new if not self.failed[f.world]]
        if fresh:
            self.stop(fresh)
        return new

    def stop(self, worlds) -> None:
        """Deactivate every grain of ``worlds`` (their lists are rebuilt empty, theirs only, so no other world's
        list changes); other worlds are untouched."""
        m = self.sim.model
        stop = np.zeros(m.world_count, dtype=np.int32)
        stop[np.asarray(worlds, dtype=np.int64)] = 1
        self._stop.assign(stop)
        wp.launch(_kernels(m.features)[2], dim=m.grain_count, device=m.device,
                  inputs=[m.arrays, self._stop], outputs=[self.sim.control.grain_active])
        self.failed[np.asarray(worlds, dtype=np.int64)] = True
        self.sim.request_rebuild(np.asarray(worlds, dtype=np.int64))
