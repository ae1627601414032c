"""Numerical safety: the per-world watch that stops a world going bad (the critical time step of a scene is
:mod:`warpgran.timestep`).

**Watch** (:class:`WorldWatch`). At every host check, per world and on the device: any non-finite position,
velocity, spin or force of an active grain; the deepest overlap as a fraction of the smaller radius (grain
pairs, wall particles at rest position plus the world's vibration offset, flat walls), now and at every force
evaluation since the last check (the step kernel raises a per-world flag, so a transient deep overlap between
two checks is not missed); a jump of the kinetic
energy by more than ``ke_jump`` over the previous check (above a floor). A world that trips is stopped (its
grains deactivated, so no kernel reads them again and no other world is touched) and reported with the
quantity, its value, the step and a suggested dt.
"""

import dataclasses
import functools
import math

import numpy as np
import warp as wp

from .model import Features, Model, model_arrays_type
from .neighbors import PARTNER_MASK

__all__ = ["WorldWatch", "Failure", "NONFINITE", "OVERLAP", "ENERGY"]

NONFINITE, OVERLAP, ENERGY = 1, 2, 4
_NAMES = {NONFINITE: "non-finite value", OVERLAP: "overlap", ENERGY: "kinetic energy jump"}


@dataclasses.dataclass(frozen=True)
class Failure:
    """A world stopped by the watch: ``world``, ``step``, ``quantity`` (its name), ``value``, ``suggested_dt``
    (half the current dt, or a quarter of the estimated critical step if that is smaller: a rerun should be
    well inside the stable range, docs/accuracy.md)."""

    world: int
    step: int
    quantity: str
    value: float
    suggested_dt: float

    def __str__(self):
        return (f"world {self.world} stopped at step {self.step}: {self.quantity} = {self.value:.3g}; "
                f"rerun with dt <= {self.suggested_dt:.3g}")


@functools.lru_cache(maxsize=None)
def _kernels(features: Features):
    s_t, vec2 = features.precision.scalar, features.precision.vec2
    pvec2 = features.precision.position_vec2
    slot_major = features.slot_major
    moving = features.moving_walls
    has_walls = features.wall_particles
    has_planes = features.planes
    arrays = model_arrays_type(features)

    @wp.kernel(module="unique", enable_backward=False)
    def grain_health(m: arrays, x: wp.array(dtype=pvec2), v: wp.array(dtype=vec2), omega: wp.array(dtype=s_t),
                     f: wp.array(dtype=vec2), grain_active: wp.array(dtype=wp.int32),
                     wall_active: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                     index: wp.array(dtype=wp.int32), wall_offset: wp.array(dtype=wp.float64),
                     bad: wp.array(dtype=wp.int32), overlap: wp.array(dtype=wp.float64)):
        i = wp.tid()
        bad[i] = 0
        overlap[i] = wp.float64(0.0)
        if grain_active[i] == 0:
            return
        xi = x[i]
        vi = v[i]
        fi = f[i]
        finite = wp.isfinite(xi[0]) and wp.isfinite(xi[1]) and wp.isfinite(vi[0]) and wp.isfinite(vi[1])
        finite = finite and wp.isfinite(omega[i]) and wp.isfinite(fi[0]) and wp.isfinite(fi[1])
        if not finite:
            bad[i] = 1
            return
        n = m.grain_radius.shape[0]
        capacity = index.shape[0] // n
        ri = wp.float64(m.grain_radius[i])
        worst = wp.float64(0.0)
        for k in range(count[i]):
            slot = k * n + i
            if wp.static(not slot_major):
                slot = i * capacity + k
            j = index[slot] & PARTNER_MASK
            xj = wp.vec2d(wp.float64(0.0), wp.float64(0.0))
            rj = wp.float64(0.0)
            if j < n:
                if grain_active[j] == 0:
                    continue
                xj = wp.vec2d(wp.float64(x[j][0]), wp.float64(x[j][1]))
                rj = wp.float64(m.grain_radius[j])
            else:
                if wp.static(has_walls):
                    b = j - n
                    if wall_active[b] == 0:
                        continue
                    xj = wp.vec2d(wp.float64(m.wall_position[b][0]), wp.float64(m.wall_position[b][1]))
                    if wp.static(moving):
                        if m.wall_moving[b] != 0:
                            xj = wp.vec2d(xj[0], xj[1] + wall_offset[m.grain_world[i]])
                    rj = wp.float64(m.wall_radius[b])
            d = wp.vec2d(wp.float64(xi[0]), wp.float64(xi[1])) - xj
            depth = ri + rj - wp.length(d)
            worst = wp.max(worst, depth / wp.min(ri, rj))
        if wp.static(has_planes):
            for p in range(m.plane_point.shape[0]):
                dist = wp.float64(wp.dot(vec2(xi - m.plane_point[p]), m.plane_normal[p]))
                worst = wp.max(worst, (ri - dist) / ri)
        overlap[i] = worst

    @wp.kernel(module="unique", enable_backward=False)
    def world_health(grains: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32),
                     bad: wp.array(dtype=wp.int32), overlap: wp.array(dtype=wp.float64),
                     world_bad: wp.array(dtype=wp.int32), world_overlap: wp.array(dtype=wp.float64)):
        w = wp.tid()
        nb = int(0)
        worst = wp.float64(0.0)
        for k in range(offsets[w], offsets[w + 1]):
            i = grains[k]
            nb += bad[i]
            worst = wp.max(worst, overlap[i])
        world_bad[w] = nb
        world_overlap[w] = worst

    @wp.kernel(module="unique", enable_backward=False)
    def stop_worlds(grain_world: wp.array(dtype=wp.int32), stopped: wp.array(dtype=wp.int32),
                    grain_active: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if stopped[grain_world[i]] != 0:
            grain_active[i] = 0

    return grain_health, world_health, stop_worlds


class WorldWatch:
    """The per-world watch of a :class:`~warpgran.simulate.Simulator` (module docstring). ``max_overlap``: the
    deepest allowed overlap as a fraction of the smaller radius (a Hertz contact in a settled pile of the paper's
    materials overlaps by less than 0.05 of a radius); ``ke_jump``: the largest allowed growth of a world's kinetic
    energy from one check to the next, above ``ke_floor`` per grain (M g d1); ``dt_crit`` for the suggestion.
    (At the bottom of the paper's settled pile, about 80 grains deep, contacts overlap by up to 4 % of a
    radius; a deep overlap means grains passed through each other or were placed on top of each other.)

    :meth:`check` returns the new :class:`Failure` list and stops those worlds; ``failed`` (R,) bool."""

    def __init__(self, sim, *, max_overlap: float = 0.2, ke_jump: float = 1e3, ke_floor: float = 1e-2,
                 dt_crit: float | None = None):
        from .events import WorldIndex

        for key, value, lo in (("max_overlap", max_overlap, 0.0), ("ke_jump", ke_jump, 1.0), ("ke_floor", ke_floor, 0.0)):
            if not (math.isfinite(value) and value > lo):
                raise ValueError(f"watch {key} = {value!r}: must be finite and > {lo}")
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
        self._offset = wp.zeros(r, dtype=wp.float64, device=dev)
        self._energy = wp.zeros(r, dtype=wp.float64, device=dev)
        self._active = wp.zeros(r, dtype=wp.int32, device=dev)
        self._stop = wp.zeros(r, dtype=wp.int32, device=dev)
        self.prev_energy = None
        self.failed = np.zeros(r, dtype=bool)
        sim.neighbors.set_overlap_limit(self.max_overlap)
        sim.neighbors.deep_overlap.zero_()

    def _wall_offsets(self):
        ctl, sim = self.sim.control, self.sim
        if ctl.vibration_amplitude is None:
            return
        a = ctl.vibration_amplitude.numpy()
        f = ctl.vibration_frequency.numpy()
        t0 = ctl.vibration_start.numpy()
        r = sim.model.world_count
        a, f, t0 = (np.broadcast_to(q, (r,)) if q.size == 1 else q for q in (a, f, t0))
        since = sim.steps - np.round(t0 / sim.dt)
        self._offset.assign(a * np.sin(2.0 * np.pi * f * since * sim.dt))

    def measure(self):
        """Per-world (non-finite grain count, deepest overlap fraction, kinetic energy, active grains) at the
        current state, and whether a force evaluation since the last call saw an overlap beyond the limit."""
        from .events import world_kinetic_energy

        sim, m = self.sim, self.sim.model
        health, world_health, _ = _kernels(m.features)
        self._wall_offsets()
        st, nb = sim.state, sim.neighbors
        wp.launch(health, dim=m.grain_count, device=m.device,
                  inputs=[m.arrays, st.x, st.v, st.omega, st.f, sim.control.grain_active, sim.control.wall_active,
                          nb.count, nb.index, self._offset], outputs=[self._bad, self._overlap])
        wp.launch(world_health, dim=m.world_count, device=m.device,
                  inputs=[self.index.grains, self.index.offsets, self._bad, self._overlap],
                  outputs=[self._world_bad, self._world_overlap])
        world_kinetic_energy(m, st, sim.control, self.index, energy=self._energy, active_count=self._active)
        deep = nb.deep_overlap.numpy() != 0
        nb.deep_overlap.zero_()
        return (self._world_bad.numpy(), self._world_overlap.numpy(), self._energy.numpy(), self._active.numpy(),
                deep)

    def reset(self, worlds) -> None:
        """Forget the energy history of ``worlds`` (a slot that took a new replica) and clear their failure."""
        worlds = np.atleast_1d(np.asarray(worlds, dtype=np.int64))
        self.failed[worlds] = False
        if self.prev_energy is not None:
            self.prev_energy[worlds] = np.nan

    def check(self) -> list[Failure]:
        bad, overlap, energy, active, deep = self.measure()
        prev = self.prev_energy if self.prev_energy is not None else np.full_like(energy, np.nan)
        floor = self.ke_floor * np.maximum(active, 1)
        jump = np.isfinite(prev) & (energy > self.ke_jump * np.maximum(prev, floor))
        dt = self.sim.dt
        new = []
        for w in np.flatnonzero(~self.failed):
            q = None
            if bad[w] or not np.isfinite(energy[w]):
                q, value = NONFINITE, float(bad[w])
            elif overlap[w] > self.max_overlap or deep[w]:
                # the deepest overlap now, or (if the contact has opened since) the limit it passed
                q, value = OVERLAP, float(max(overlap[w], self.max_overlap))
            elif jump[w]:
                q, value = ENERGY, float(energy[w] / max(prev[w], floor[w]))
            if q is None:
                continue
            suggest = min(0.5 * dt, self.dt_crit / 4.0) if self.dt_crit else 0.5 * dt
            new.append(Failure(int(w), int(self.sim.steps), _NAMES[q], value, suggest))
        self.prev_energy = np.where(np.isfinite(energy), energy, np.nan)
        self.energy, self.active = energy, active
        if new:
            self.stop([f.world for f in new])
        return new

    def stop(self, worlds) -> None:
        """Deactivate every grain of ``worlds`` (their lists are rebuilt empty); other worlds are untouched."""
        m = self.sim.model
        stop = np.zeros(m.world_count, dtype=np.int32)
        stop[np.asarray(worlds, dtype=np.int64)] = 1
        self._stop.assign(stop)
        wp.launch(_kernels(m.features)[2], dim=m.grain_count, device=m.device,
                  inputs=[m.grain_world, self._stop], outputs=[self.sim.control.grain_active])
        self.failed[np.asarray(worlds, dtype=np.int64)] = True
        self.sim.request_rebuild(np.asarray(worlds, dtype=np.int64))
