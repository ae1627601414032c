"""Numerical safety: the critical time step of a scene, and the per-world watch that stops a world going bad.

**Critical time step** (:func:`critical_time_step`). A Hertz contact (LAMMPS ``pair gran/hertz/history``,
SPEC §2) has the normal force F = sqrt(R* delta) (kn delta - m* gamma_n v_n), so its stiffness and damping
grow with the overlap delta. At the deepest overlap of an impact at speed v, delta_max = (5 m* v^2 /
(4 kn sqrt(R*)))^(2/5) (elastic Hertz, Johnson, *Contact Mechanics*, 1985, §11.1), the linearised contact is
an oscillator with omega^2 = 1.5 kn sqrt(R* delta_max) / m* and damping rate c = gamma_n sqrt(R* delta_max).
Velocity Verlet (leapfrog) is stable for dt omega < 2 undamped and for dt c < 2 for an explicit dashpot
alone; warpgran uses ``dt_crit = 2 / (c/2 + sqrt(c^2/4 + omega^2))``, which is both limits and their
combination for a damped oscillator. The tangential spring (kt = 2/7 kn) is softer, so the normal contact sets
the limit. The estimate takes the worst pair of the scene (the lightest effective mass) at the largest
impact speed the scene can produce (free fall from the top of the fill, plus the walls' vibration speed).
How well it predicts the measured boundary: ``docs/accuracy.md`` (``tools/stability_map.py``).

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

__all__ = ["critical_time_step", "impact_overlap", "overlap_limit", "contact_duration", "contact_step", "check_time_step", "CriticalStep", "WorldWatch", "Failure", "NONFINITE", "OVERLAP", "ENERGY"]

NONFINITE, OVERLAP, ENERGY = 1, 2, 4
_NAMES = {NONFINITE: "non-finite value", OVERLAP: "overlap", ENERGY: "kinetic energy jump"}


@dataclasses.dataclass(frozen=True)
class CriticalStep:
    """``dt_crit`` (sqrt(d1/g)) of the worst contact; ``v_max`` the impact speed assumed; ``pair`` the material
    pair and radii it came from; ``omega``, ``damping`` of the linearised contact; ``delta_max``."""

    dt_crit: float
    v_max: float
    omega: float
    damping: float
    delta_max: float
    pair: str


def contact_step(kn: float, gamma_n: float, m_eff: float, r_eff: float, v: float) -> tuple[float, float, float, float]:
    """(dt_crit, omega, c, delta_max) of one Hertz contact hit at speed v (module docstring)."""
    v = max(float(v), 1e-12)
    delta = (5.0 * m_eff * v * v / (4.0 * kn * math.sqrt(r_eff))) ** 0.4
    omega = math.sqrt(1.5 * kn * math.sqrt(r_eff * delta) / m_eff)
    c = gamma_n * math.sqrt(r_eff * delta)
    return 2.0 / (0.5 * c + math.sqrt(0.25 * c * c + omega * omega)), omega, c, delta


def contact_duration(kn: float, m_eff: float, r_eff: float, v: float) -> float:
    """Duration of an elastic Hertz impact at speed v, F = k delta^(3/2) with k = kn sqrt(R*):
    t_c = 2.9432 delta_max / v with delta_max = (5 m* v^2 / (4 k))^(2/5) (Johnson 1985, §11.1); the damped
    contact is a little shorter."""
    k = kn * math.sqrt(r_eff)
    v = max(float(v), 1e-12)
    return 2.9432 * (5.0 * m_eff * v * v / (4.0 * k)) ** 0.4 / v


def _pair_cases(scene):
    """(name, material, m*, R*, smaller radius) of every kind of contact the scene can make: each grain size
    against each, against a wall particle (frozen: m* = m) and against a flat plane (R* = R, m* = m)."""
    radii = [0.5 * d for d in scene.grains.diameters]
    wall_r = 0.5 * scene.hopper.wall_diameter
    for ri in radii:
        mi = (2.0 * ri) ** 3
        for rj in radii:
            mj = (2.0 * rj) ** 3
            yield (f"grain-grain R = {ri:g}, {rj:g}", scene.materials.grain_grain, mi * mj / (mi + mj),
                   ri * rj / (ri + rj), min(ri, rj))
        yield (f"grain-wall particle R = {ri:g}", scene.materials.grain_wall, mi, ri * wall_r / (ri + wall_r),
               min(ri, wall_r))
        yield f"grain-plane R = {ri:g}", scene.materials.grain_wall, mi, ri, ri


def critical_time_step(scene, v_max: float | None = None) -> CriticalStep:
    """The estimated critical time step of a scene's contacts (module docstring). ``v_max`` defaults to
    sqrt(2 g h_top) + 2 pi f A_max (h_top the top of the fill)."""
    if v_max is None:
        a = max(scene.vibration.amplitude(g) for g in scene.vibration.gamma)
        v_max = math.sqrt(2.0 * scene.grains.fill_height[1]) + 2.0 * math.pi * scene.vibration.frequency * a
    best = None
    for name, mat, m_eff, r_eff, _ in _pair_cases(scene):
        dt, om, c, d = contact_step(mat.kn, mat.gamma_n, m_eff, r_eff, v_max)
        if best is None or dt < best.dt_crit:
            best = CriticalStep(dt, float(v_max), om, c, d, name)
    return best


def impact_overlap(scene, v_max: float | None = None) -> tuple[float, str]:
    """The deepest overlap an elastic Hertz impact at ``v_max`` (default as :func:`critical_time_step`:
    free fall from the top of the fill plus the wall speed) makes among the scene's pairs, as a fraction of
    the smaller radius (the watch's measure), delta_max = (5 m* v^2 / (4 kn sqrt(R*)))^(2/5); returns
    (fraction, pair). For the paper scene a large grain landing on a wall particle after a fall from
    height 400 overlaps it by 0.39 of the wall particle's radius."""
    if v_max is None:
        v_max = critical_time_step(scene).v_max
    return max((contact_step(mat.kn, mat.gamma_n, m_eff, r_eff, v_max)[3] / r_min, name)
               for name, mat, m_eff, r_eff, r_min in _pair_cases(scene))


def overlap_limit(scene, v_max: float | None = None, *, margin: float = 1.5, floor: float = 0.2) -> float:
    """The watch's overlap limit for a stage of a scene whose largest speed is ``v_max`` (default: the fill's
    free fall): ``margin`` times the deepest physical impact overlap (:func:`impact_overlap`), and at least
    ``floor``. An overlap beyond it is no impact the scene can make: grains passed through each other or a
    step was too large. (A fixed limit of 0.2 stopped every paper fill at t = 19, when the first grains
    dropped from heights up to 400 land at speed ~27, as physics says they overlap by up to 0.39.)"""
    return max(float(floor), float(margin) * impact_overlap(scene, v_max)[0])


def check_time_step(scene, *, margin: float = 2.0):
    """Warn (``UserWarning``) when the scene's dt is within ``margin`` of the estimated critical step; returns
    the :class:`CriticalStep`."""
    import warnings

    crit = critical_time_step(scene)
    if scene.numerics.dt * margin > crit.dt_crit:
        warnings.warn(f"numerics.dt = {scene.numerics.dt:g} is unsafe: the estimated critical time step is "
                      f"{crit.dt_crit:.3g} ({crit.pair} at impact speed {crit.v_max:.3g}); use dt <= "
                      f"{crit.dt_crit / margin:.3g}", stacklevel=2)
    return crit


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
