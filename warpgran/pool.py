"""Clogged states in memory: one hopper world frozen at the moment it clogged, captured from a running batch and
loaded into a slot of another.

The unclogging protocol (SPEC §3) starts every replica from a clogged state. The states are made once
(:func:`warpgran.protocol.make_pool`), kept in the results file and reused for every Gamma, as the paper did. A
vibration batch (:func:`build_slots`) has a fixed number of slots, each a world with room for ``capacity``
grains; a slot whose replica finished takes the next one (:func:`load_state`), so the batch stays full.

It owns the states in memory (:class:`ClogState`, :func:`capture_state`, :func:`load_state`, :func:`clear_slot`)
and the batch (:func:`build_slots`, :func:`slot_domain`, :func:`slot_starts`), not their file format: the
``pool`` and ``checkpoint`` groups are :mod:`warpgran.io`'s (:func:`~warpgran.io.write_pool`,
:func:`~warpgran.io.read_pool`), the one owner of every warpgran file. It imports only numpy and the errors at
module level, so that io imports :class:`ClogState` without loading Warp.

A :class:`ClogState` holds everything the next step reads, so a loaded world continues the clogged world's
dynamics, not a restart of it: positions at t, velocities and spins at t - dt/2, forces and torques at t - dt
(:class:`warpgran.model.State`), the grains' radii, masses and materials, and the tangential spring of every
touching contact (grain-grain, grain-wall-particle and grain-plane), with partners as indices local to the
world. After a load the slot's neighbour lists are rebuilt, carrying the stored springs over by partner.

Slot independence. A replica's trajectory is a function of its clogged state and its Gamma only, bit for bit,
whatever slot, batch or step it starts in: the grains of a slot are loaded in the stored order (the lists and
so the force sums follow the relative order of a world's grains); the neighbour grid is the same for every
slot and set by the scene (:func:`slot_domain`), not by what the batch holds; the wall phase is a function of
the whole steps since the slot's start (:mod:`warpgran.walls`); worlds never read each other's data.
"""

import dataclasses

import numpy as np

from .errors import CapacityError, ConfigError

__all__ = ["ClogState", "slot_starts", "capture_state", "load_state", "clear_slot", "build_slots", "slot_domain"]


@dataclasses.dataclass
class ClogState:
    """One clogged world. Per grain (n of them, in the world's order): ``x`` (n, 2) at t, ``v`` (n, 2) and
    ``omega`` (n,) at t - dt/2, ``f`` (n, 2) and ``torque`` (n,) at t - dt, ``radius``, ``mass`` (n,),
    ``material`` (n,) int32, ``plane_touch`` (n,) int32 bits of the flat walls touched, ``plane_history``
    (n, P, 2) their springs. Contacts (m of them, as listed by the neighbour list of layout ``pair_list``,
    "half" or "full"): ``contact_grain`` (m,) local grain, ``contact_partner`` (m,) local grain j < n or
    n + b for the world's b-th inclined-wall particle, ``contact_history`` (m, 2) the spring s from the
    grain's side (length). ``seed`` of the fill, ``outlet_width`` L, ``arch_grains`` the clogging arch (local
    indices, left to right) and ``arch_angles`` its opening angles (degrees) at the clog, ``time`` the clog's
    time in the run that made it (sqrt(d1/g)). Lengths in d1, times in sqrt(d1/g), masses in m1."""

    seed: int
    outlet_width: float
    x: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    f: np.ndarray
    torque: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    material: np.ndarray
    plane_touch: np.ndarray
    plane_history: np.ndarray
    contact_grain: np.ndarray
    contact_partner: np.ndarray
    contact_history: np.ndarray
    pair_list: str
    arch_grains: np.ndarray
    arch_angles: np.ndarray
    time: float = float("nan")

    @property
    def grain_count(self) -> int:
        return len(self.radius)

    def contacts_for(self, pair_list: str):
        """(grain, partner, history) in the layout ``pair_list``: a half list keeps each grain pair once, on
        the lower index; a full list has it on both grains, the partner's spring being -s (the same relative
        tangential displacement seen from the other side, LAMMPS ``pair gran/hertz/history``)."""
        g, p, h = self.contact_grain, self.contact_partner, self.contact_history
        n = self.grain_count
        if pair_list == self.pair_list:
            return g, p, h
        pair = p < n
        if pair_list == "full":  # half -> full: add the mirror of every grain pair
            return (np.concatenate([g, p[pair]]), np.concatenate([p, g[pair]]),
                    np.concatenate([h, -h[pair]]))
        keep = ~pair | (p > g)  # full -> half
        return g[keep], p[keep], h[keep]


def _world_range(model, w: int) -> tuple[int, int]:
    idx = np.flatnonzero(model.grain_world_np == w)
    if idx.size == 0:
        return 0, 0
    if idx[-1] - idx[0] + 1 != idx.size:
        raise ConfigError(f"world {w}: its grains are not contiguous (build worlds one after another)")
    return int(idx[0]), int(idx[-1]) + 1


def _walls_of(model, w: int, exclude=None) -> np.ndarray:
    walls = model.wall_world_np == w
    if exclude is not None:
        walls &= ~exclude
    return np.flatnonzero(walls)


def slot_starts(model) -> np.ndarray:
    """(R,) index of each world's first grain, for a model whose grains are stored world after world (as
    :func:`build_slots` and :func:`~warpgran.scene.build_fill` make them)."""
    gw = model.grain_world_np
    if gw.size and (np.diff(gw) < 0).any():
        raise ConfigError("the model's grains are not stored world after world")
    return np.searchsorted(gw, np.arange(model.world_count))


def capture_state(sim, w: int, *, exclude_walls=None, seed: int = -1, outlet_width: float = float("nan"),
                  arch_grains=(), arch_angles=()) -> ClogState:
    """The current state of world ``w`` of ``sim`` (a :class:`~warpgran.simulate.Simulator`): its active grains
    in index order and every touching contact. ``exclude_walls`` (B,) bool marks wall particles that are not
    part of the stored geometry (the removed lid); they must not be touched. ``arch_grains`` are indices into
    the world's active grains."""
    m = sim.model
    g0, g1 = _world_range(m, w)
    active = sim.control.grain_active[g0:g1].numpy() != 0
    sel = np.flatnonzero(active)
    n = sel.size
    local = np.full(g1 - g0, -1, dtype=np.int64)
    local[sel] = np.arange(n)
    walls = _walls_of(m, w, exclude_walls)
    wall_local = np.full(m.wall_particle_count, -1, dtype=np.int64)
    wall_local[walls] = np.arange(walls.size)

    def grab(arr, dims):
        a = arr[g0:g1].numpy().astype(np.float64)[sel]
        return a.reshape(n, *dims)

    st = sim.state
    nb = sim.neighbors
    P = m.plane_count
    friction = m.features.friction
    cg, cp, ch = (np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32), np.zeros((0, 2)))
    plane_touch = np.zeros(n, dtype=np.int32)
    plane_history = np.zeros((n, P, 2))
    if friction:
        k_idx, i_all, partner, h_all = nb.range_contacts(g0, g1)
        keep = local[i_all] >= 0  # contacts of active grains, numbered as the state numbers them
        k_idx, i_idx, partner, h_all = k_idx[keep], local[i_all[keep]], partner[keep], h_all[keep]
        is_grain = partner < m.grain_count
        loc = np.empty(partner.size, dtype=np.int64)
        gp = partner[is_grain] - g0
        if gp.size and (gp.min() < 0 or gp.max() >= g1 - g0 or (local[gp] < 0).any()):
            raise ConfigError(f"world {w}: a contact partner is outside the world or inactive (rebuild first)")
        loc[is_grain] = local[gp]
        wb = wall_local[partner[~is_grain] - m.grain_count]
        if (wb < 0).any():
            raise ConfigError(f"world {w}: a grain touches an excluded or foreign wall particle")
        loc[~is_grain] = n + wb
        order = np.lexsort((k_idx, i_idx))  # by grain, then by slot
        cg = i_idx[order].astype(np.int32)
        cp = loc[order].astype(np.int32)
        ch = h_all[order]
        if P:
            plane_touch = nb.plane_touch[g0:g1].numpy()[sel].astype(np.int32)
            ph = np.stack([nb.plane_history[p * m.grain_count + g0: p * m.grain_count + g1].numpy()[sel]
                           for p in range(P)], axis=1).astype(np.float64)
            bits = (plane_touch[:, None] >> np.arange(P)[None]) & 1
            plane_history = np.where(bits[..., None] != 0, ph, 0.0)
    return ClogState(
        seed=int(seed), outlet_width=float(outlet_width),
        x=grab(st.x, (2,)), v=grab(st.v, (2,)), omega=grab(st.omega, ()), f=grab(st.f, (2,)),
        torque=grab(st.torque, ()), radius=m.grain_radius_np[g0:g1][sel].astype(np.float64),
        mass=m.grain_mass_np[g0:g1][sel].astype(np.float64),
        material=m.grain_material_np[g0:g1][sel].astype(np.int32),
        plane_touch=plane_touch, plane_history=plane_history, contact_grain=cg, contact_partner=cp,
        contact_history=ch, pair_list="half" if m.features.half_list else "full",
        arch_grains=np.asarray(arch_grains, dtype=np.int64), arch_angles=np.asarray(arch_angles, dtype=np.float64),
        time=float(sim.time))


def load_state(sim, w: int, state: ClogState) -> None:
    """Put ``state`` into slot ``w`` of ``sim`` (made by :func:`build_slots`): its grains (properties and
    dynamics), its contact springs, every other grain of the slot inactive; the slot's neighbour lists are
    rebuilt at once. The slot's per-grain properties (radius, mass, material) are the one part of a
    :class:`~warpgran.model.Model` that changes during a run: a slot takes a new replica."""
    m = sim.model
    g0, g1 = _world_range(m, w)
    cap = g1 - g0
    n = state.grain_count
    if n > cap:
        raise CapacityError(f"clogged state (seed {state.seed}) has {n} grains but slot {w} holds {cap}; "
                            f"build the slots with capacity >= {n}")
    npf = m.precision.numpy
    P = m.plane_count
    if state.plane_history.shape[1:] != (P, 2):
        raise ConfigError(f"clogged state (seed {state.seed}) has {state.plane_history.shape[1]} flat walls, "
                          f"the model {P}")
    B = _walls_of(m, w).size
    if state.contact_partner.size and state.contact_partner.max() >= n + B:
        raise ConfigError(f"clogged state (seed {state.seed}) touches wall particle "
                          f"{int(state.contact_partner.max()) - n} but slot {w} has {B}")
    m.replace_grains(g0, radius=state.radius, mass=state.mass, material=state.material)
    st = sim.state
    st.x[g0:g0 + n].assign(state.x.astype(m.precision.position_numpy))
    st.v[g0:g0 + n].assign(state.v.astype(npf))
    st.omega[g0:g0 + n].assign(state.omega.astype(npf))
    st.f[g0:g0 + n].assign(state.f.astype(npf))
    st.torque[g0:g0 + n].assign(state.torque.astype(npf))
    active = np.zeros(cap, dtype=np.int32)
    active[:n] = 1
    sim.control.grain_active[g0:g0 + cap].assign(active)
    nb = sim.neighbors
    if m.features.friction:
        g, p, h = state.contacts_for("half" if m.features.half_list else "full")
        walls = _walls_of(m, w)
        partner = (g0 + p).astype(np.int64)
        on_wall = p >= n
        partner[on_wall] = m.grain_count + walls[p[on_wall] - n]
        order = np.argsort(g, kind="stable")
        try:
            nb.set_range_contacts(g0, cap, g[order], partner[order], h[order])
        except CapacityError as e:
            raise CapacityError(f"clogged state (seed {state.seed}): {e}") from None
        if P:
            touch = np.zeros(cap, dtype=np.int32)
            touch[:n] = state.plane_touch
            nb.plane_touch[g0:g0 + cap].assign(touch)
            for q in range(P):
                ph = np.zeros((cap, 2), dtype=npf)
                ph[:n] = state.plane_history[:, q]
                nb.plane_history[q * m.grain_count + g0: q * m.grain_count + g0 + cap].assign(ph)
    else:
        nb.count[g0:g0 + cap].zero_()
    sim.request_rebuild([w])


def clear_slot(sim, w: int) -> None:
    """Empty slot ``w``: every grain inactive (skipped by all kernels), its lists rebuilt (empty)."""
    g0, g1 = _world_range(sim.model, w)
    sim.control.grain_active[g0:g1].zero_()
    sim.request_rebuild([w])


def slot_domain(scene) -> tuple[float, float, float, float]:
    """The neighbour grid of every vibration slot: set by the scene alone (the hopper's width and the fill's top,
    above which no grain ever is), so that the lists, and with them the force sums, do not depend on what else
    a batch holds. Grains outside are clamped to the border cells (exact, :mod:`warpgran.neighbors`)."""
    return (0.0, -2.0, float(scene.hopper.width), float(scene.grains.fill_height[1]) + 2.0)


def build_slots(scene, *, slots: int, capacity: int, device="cpu", pair_list=None, slot_major=None, waveforms=(),
                waveform_modes: int = 0):
    """The model of a vibration batch: ``slots`` worlds of the scene's hopper (no lid, inclined walls that
    vibrate) with room for ``capacity`` grains each, all inactive until :func:`load_state` fills them. The
    placeholder grains have the scene's largest diameter (so the neighbour cells fit every grain).
    ``waveforms``: the lab's wall-motion kinds (:mod:`warpgran.waveforms`), compiled with the walls' cost
    accumulators, and room for ``waveform_modes`` noise modes per slot; empty: the scene's sine."""
    from . import hopper as hp
    from .model import ModelBuilder
    from .scene import _materials, geometry_of

    if not (isinstance(slots, (int, np.integer)) and slots >= 1):
        raise ConfigError(f"slots = {slots!r}: must be an integer >= 1")
    if not (isinstance(capacity, (int, np.integer)) and capacity >= 1):
        raise ConfigError(f"slot capacity = {capacity!r}: must be an integer >= 1 (grains per slot)")
    geom = geometry_of(scene)
    r_max = 0.5 * max(scene.grains.diameters)
    pos, rad = hp.lattice_fill(geom, int(capacity), np.random.default_rng(0), radii=(r_max, r_max), jitter=0.0)
    b = ModelBuilder(materials=_materials(scene), world_count=int(slots))
    for w in range(int(slots)):
        b.add_grains(world=w, positions=pos, radii=rad, masses=(2.0 * rad) ** 3, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=False, moving=True)
    hp.add_side_planes(b, geom)
    b.set_vibration(amplitude=np.zeros(int(slots)), frequency=scene.vibration.frequency,
                    start_step=np.zeros(int(slots)))
    return b.finalize(device, precision=scene.numerics.precision, domain=slot_domain(scene), pair_list=pair_list,
                      slot_major=slot_major,
                      contact_scheme=scene.numerics.contact_scheme, wall_mass=scene.readings.wall_mass,
                      waveforms=tuple(waveforms), wall_costs=bool(waveforms), waveform_modes=int(waveform_modes))

