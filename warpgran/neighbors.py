"""Cell-list neighbour search per world, the skin and rebuild policy, and the history carried over rebuilds.

Algorithm (Allen & Tildesley, *Computer Simulation of Liquids*, 2nd ed., §5.3, with a Verlet skin):

1. every particle (active grains, then the wall particles still present, at their rest positions) gets the key
   ``world * cells_per_world + cy * nx + cx`` of the cell it lies in; positions outside the world's
   ``domain`` are clamped to the border cells, which keeps the search exact (clamping is monotone, so
   particles closer than one cell stay in the same or adjacent cells) at the cost of speed;
2. a stable radix sort of (key, particle index) groups the particles by cell, each cell a contiguous range;
3. each grain of a world that needs a rebuild scans the 3 x 3 cells around it and lists every particle
   closer than R_i + R_j + skin (with a half list only partners j > i), in the fixed order of the sorted
   cells, so the list (and with it the order of the force sums) depends only on the world's own
   configuration;
4. for each listed partner the tangential history of the old list is looked up by partner id and carried
   over; a new partner starts with zero history.

A world's lists stay valid until one of its grains has moved more than ``min(skin / 2, skin - A_w)`` from
where it was at the last rebuild (A_w: the world's vibration amplitude, since wall particles are binned at
their rest positions); the step kernel raises the world's flag, and only flagged worlds rebuild their lists
(the sort is global, the list building and the history carry-over are per world).

Capacities are fixed: ``capacity`` neighbour slots per grain. A grain with more candidates raises the
world's overflow counter to the number it needed (the list keeps the first ``capacity``: that world's forces
are wrong from that build on). The host reads the counters after every chunk of steps
(:meth:`NeighborList.overflowed`): a plain :class:`~warpgran.simulate.Simulator` turns an overflow into
:class:`CapacityError`; one with a :class:`~warpgran.guards.WorldWatch` retires the overflowing worlds alone and
reports them (:meth:`~warpgran.guards.WorldWatch.retire_overflow`), since worlds never share a list.

Per-slot storage is slot-major on CUDA (``index[k * N + i]`` for slot k of grain i: threads of consecutive
grains read consecutive words) and grain-major on the CPU (``index[i * K + k]``), see
:class:`~warpgran.model.Features`; :meth:`NeighborList.slot_table` returns either as a (K, N) array.
"""


import functools
import math

import numpy as np
import warp as wp

from . import _check
from .errors import CapacityError, ConfigError
from .model import Control, Features, Model, control_arrays_type, model_arrays_type

__all__ = ["NeighborList", "neighbor_arrays_type", "cell_grid_type", "list_funcs"]

TOUCHING = wp.constant(1 << 30)
"""Flag bit of a neighbour-list entry whose pair touched at the last force evaluation (its history is valid);
a pair that is not flagged starts from zero history, so separation needs no write to the history."""
PARTNER_MASK = wp.constant((1 << 30) - 1)
"""The partner id bits of a neighbour-list entry."""


@functools.lru_cache(maxsize=None)
def list_funcs(features: Features):
    """The neighbour-list word format for kernels, owned here alone: ``(slot, partner, touching_entry)``.

    ``slot(i, k, n, capacity)`` is the index of grain i's k-th entry (slot-major k n + i on CUDA, grain-major
    i capacity + k on the CPU: :class:`~warpgran.model.Features` ``slot_major``); ``partner(entry)`` the partner
    id of an entry (grain j < n, or n + b for wall particle b); ``touching_entry(j)`` the entry of partner j
    flagged as touching (its history valid). An entry is touching exactly when it differs from its partner."""
    slot_major = features.slot_major

    @wp.func
    def slot(i: int, k: int, n: int, capacity: int):
        if wp.static(slot_major):
            return k * n + i
        return i * capacity + k

    @wp.func
    def partner(entry: int):
        return entry & PARTNER_MASK

    @wp.func
    def touching_entry(j: int):
        return j | TOUCHING

    return slot, partner, touching_entry


@functools.lru_cache(maxsize=None)
def neighbor_arrays_type(features: Features):
    """The ``wp.struct`` that carries a :class:`NeighborList`'s arrays into kernels (``neighbors.arrays``).

    The force evaluation updates the histories and touching flags in place and raises the watch's records, so
    the step and force kernels take it among their outputs (``neighbors_out``); the list build reads the old
    lists from it (``neighbors_in``) and the commit writes the new ones into it (``neighbors_out``)."""
    vec2 = features.precision.vec2
    pvec2 = features.precision.position_vec2

    @wp.struct
    class NeighborArrays:
        count: wp.array(dtype=wp.int32)
        index: wp.array(dtype=wp.int32)
        history: wp.array(dtype=vec2)
        plane_history: wp.array(dtype=vec2)
        plane_touch: wp.array(dtype=wp.int32)
        x_ref: wp.array(dtype=pvec2)
        # the watch's records (warpgran.guards), per world, 0 while nothing was seen; maxima by atomic_max, which
        # is order-independent, so they are the same in every run:
        # deep_overlap[w], the deepest overlap (fraction of the smaller radius) of a contact of w beyond
        # overlap_limit at any force evaluation (set in warpgran.contact);
        # pass_through[w], the largest one-step displacement |x(n+1) - x(n)| of a grain of w as a fraction of its
        # radius, where it exceeded 1, and pass_speed[w] the largest speed |v| of such a grain (set in
        # warpgran.integrate.make_kick_drift)
        deep_overlap: wp.array(dtype=wp.float64)
        # overlap_limit[w], world w's fraction of the smaller radius beyond which deep_overlap records: a device array,
        # not a struct scalar, because a captured graph keeps a struct's fields as they were at the capture
        overlap_limit: wp.array(dtype=features.precision.scalar)
        pass_through: wp.array(dtype=wp.float64)
        pass_speed: wp.array(dtype=wp.float64)

    return NeighborArrays


@functools.lru_cache(maxsize=None)
def cell_grid_type(features: Features):
    """The ``wp.struct`` of a :class:`NeighborList`'s cell grid (``neighbors.grid``): ``origin`` (x, y) of each
    world's domain and ``inv_cell`` (cells per length in x and y; position precision), ``nx`` x ``ny`` cells per
    world, and ``sentinel`` = R nx ny, the key of a particle that is in no cell. Fixed when the list is made."""
    pvec2 = features.precision.position_vec2

    @wp.struct
    class CellGrid:
        origin: pvec2
        inv_cell: pvec2
        nx: int
        ny: int
        sentinel: int

    return CellGrid


@functools.lru_cache(maxsize=None)
def _kernels(features: Features):
    s_t = features.precision.scalar
    vec2 = features.precision.vec2
    p_t = features.precision.position_scalar
    pvec2 = features.precision.position_vec2
    friction = features.friction
    half = features.half_list

    slot_of, partner_of, _ = list_funcs(features)
    ModelArrays = model_arrays_type(features)
    ControlArrays = control_arrays_type(features)
    NeighborArrays = neighbor_arrays_type(features)
    CellGrid = cell_grid_type(features)

    @wp.kernel(module="unique", enable_backward=False)
    def cell_keys(
        m: ModelArrays, control: ControlArrays, x: wp.array(dtype=pvec2), grid: CellGrid,
        keys_out: wp.array(dtype=wp.int32), values_out: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        n = x.shape[0]
        pos = pvec2(p_t(0.0), p_t(0.0))
        w = int(0)
        if p < n:
            if control.grain_active[p] == 0:
                keys_out[p] = grid.sentinel
                values_out[p] = p
                return
            pos = x[p]
            w = m.grain_world[p]
        else:
            if control.wall_active[p - n] == 0:  # a removed wall particle (an opened lid) is nobody's partner
                keys_out[p] = grid.sentinel
                values_out[p] = p
                return
            pos = m.wall_position[p - n]
            w = m.wall_world[p - n]
        fx = wp.clamp((pos[0] - grid.origin[0]) * grid.inv_cell[0], p_t(0.0), p_t(grid.nx - 1))
        fy = wp.clamp((pos[1] - grid.origin[1]) * grid.inv_cell[1], p_t(0.0), p_t(grid.ny - 1))
        keys_out[p] = (w * grid.ny + int(fy)) * grid.nx + int(fx)
        values_out[p] = p

    @wp.kernel(module="unique", enable_backward=False)
    def cell_ranges(keys: wp.array(dtype=wp.int32), count: int, sentinel: int,
                    cell_start_out: wp.array(dtype=wp.int32), cell_end_out: wp.array(dtype=wp.int32)):
        t = wp.tid()
        k = keys[t]
        if k == sentinel:
            return
        if t == 0:
            cell_start_out[k] = t
        elif keys[t - 1] != k:
            cell_start_out[k] = t
        if t == count - 1:
            cell_end_out[k] = t + 1
        elif keys[t + 1] != k:
            cell_end_out[k] = t + 1

    @wp.kernel(module="unique", enable_backward=False)
    def build_lists(
        m: ModelArrays, control: ControlArrays, x: wp.array(dtype=pvec2), grid: CellGrid, skin: s_t,
        sorted_values: wp.array(dtype=wp.int32), cell_start: wp.array(dtype=wp.int32),
        cell_end: wp.array(dtype=wp.int32), world_rebuild: wp.array(dtype=wp.int32), neighbors_in: NeighborArrays,
        capacity: int,
        new_count_out: wp.array(dtype=wp.int32), new_index_out: wp.array(dtype=wp.int32),
        new_history_out: wp.array(dtype=vec2), overflow_out: wp.array(dtype=wp.int32),
    ):
        i = wp.tid()
        w = m.grain_world[i]
        if world_rebuild[w] == 0:
            return
        n = x.shape[0]
        if control.grain_active[i] == 0:
            new_count_out[i] = 0
            return
        xi = x[i]
        ri = m.grain_radius[i]
        nx = grid.nx
        ny = grid.ny
        cx = int(wp.clamp((xi[0] - grid.origin[0]) * grid.inv_cell[0], p_t(0.0), p_t(nx - 1)))
        cy = int(wp.clamp((xi[1] - grid.origin[1]) * grid.inv_cell[1], p_t(0.0), p_t(ny - 1)))
        found = int(0)
        n_old = neighbors_in.count[i]
        for gy in range(wp.max(cy - 1, 0), wp.min(cy + 2, ny)):
            for gx in range(wp.max(cx - 1, 0), wp.min(cx + 2, nx)):
                cell = (w * ny + gy) * nx + gx
                for t in range(cell_start[cell], cell_end[cell]):
                    p = sorted_values[t]
                    if p == i:
                        continue
                    if wp.static(half):
                        if p < i:  # the pair belongs to the lower index (wall particles, p >= N, always to i)
                            continue
                    xp = pvec2(p_t(0.0), p_t(0.0))
                    rp = s_t(0.0)
                    if p < n:
                        xp = x[p]
                        rp = m.grain_radius[p]
                    else:
                        xp = m.wall_position[p - n]
                        rp = m.wall_radius[p - n]
                    d = vec2(xi - xp)
                    cut = ri + rp + skin
                    if wp.dot(d, d) < cut * cut:
                        if found < capacity:
                            slot = slot_of(i, found, n, capacity)
                            new_index_out[slot] = p
                            if wp.static(friction):
                                h = vec2(s_t(0.0), s_t(0.0))
                                for k in range(n_old):
                                    old = slot_of(i, k, n, capacity)
                                    entry = neighbors_in.index[old]
                                    if partner_of(entry) == p:
                                        if entry != p:  # touching: carry the history and its flag
                                            h = neighbors_in.history[old]
                                            new_index_out[slot] = entry
                                new_history_out[slot] = h
                        found += 1
        if found > capacity:
            wp.atomic_max(overflow_out, w, found)
            found = capacity
        new_count_out[i] = found

    @wp.kernel(module="unique", enable_backward=False)
    def commit_lists(
        m: ModelArrays, world_rebuild: wp.array(dtype=wp.int32), x: wp.array(dtype=pvec2),
        new_count: wp.array(dtype=wp.int32), new_index: wp.array(dtype=wp.int32), new_history: wp.array(dtype=vec2),
        neighbors_out: NeighborArrays,
    ):
        i = wp.tid()
        if world_rebuild[m.grain_world[i]] == 0:
            return
        n = x.shape[0]
        c = new_count[i]
        neighbors_out.count[i] = c
        capacity = neighbors_out.index.shape[0] // n
        for k in range(c):
            slot = slot_of(i, k, n, capacity)
            neighbors_out.index[slot] = new_index[slot]
            if wp.static(friction):
                neighbors_out.history[slot] = new_history[slot]
        neighbors_out.x_ref[i] = x[i]

    @wp.kernel(module="unique", enable_backward=False)
    def clear_flags(world_rebuild_out: wp.array(dtype=wp.int32), rebuild_any_out: wp.array(dtype=wp.int32),
                    rebuilds_out: wp.array(dtype=wp.int64)):
        w = wp.tid()
        world_rebuild_out[w] = 0
        if w == 0:
            rebuild_any_out[0] = 0
            rebuilds_out[0] = rebuilds_out[0] + wp.int64(1)

    return cell_keys, cell_ranges, build_lists, commit_lists, clear_flags


class NeighborList:
    """Per-grain neighbour lists (grains and wall particles within R_i + R_j + skin) with tangential history.

    Arrays (N grains, K = ``capacity``, P planes; real arrays in the model's precision, ``x_ref`` in its position
    precision):

    * ``count`` (N,) int32, number of listed partners; ``index`` (K*N,) int32, partner of slot k of grain i
      (layout: :class:`~warpgran.model.Features` ``slot_major``): a grain index j < N, or N + b for wall
      particle b;
    * ``history`` (K*N,) vec2, tangential displacement s of each slot from the grain's side (length), and
      ``plane_history`` (P*N,) vec2 per grain and flat wall; both None when the model has no friction;
    * ``x_ref`` (N,) vec2, positions at each world's last rebuild;
    * ``arrays``: count, index, history, plane_history, plane_touch, x_ref and the watch's records in one
      ``wp.struct`` (:func:`neighbor_arrays_type`); ``grid``: the cell grid (:func:`cell_grid_type`);
    * ``world_rebuild`` (R,) int32 flags, ``rebuild_any`` (1,) int32, ``overflow`` (R,) int32 (the largest
      candidate count seen above the capacity, 0 if none);
    * the watch's records (R,) float64, 0 while nothing was seen (:class:`~warpgran.guards.WorldWatch` reads and
      clears them): ``deep_overlap`` the deepest contact overlap beyond ``overlap_limit`` (fraction of the
      smaller radius), ``pass_through`` the largest one-step displacement beyond a grain's radius (in radii)
      and ``pass_speed`` that grain's speed.
    """

    def __init__(self, model: Model, *, capacity: int, skin: float):
        # slot k of grain i is at k * N + i or i * K + k: K x N slots must have int32 indices
        most = max(1, _check.INT32_MAX // max(1, model.grain_count))
        capacity = _check.integer("neighbour capacity", capacity, 1, most,
                                  f" (slots per grain; capacity x {model.grain_count} grains must stay below 2^31)")
        xmin, ymin, xmax, ymax = model.domain
        side = max(xmax - xmin, ymax - ymin)
        skin = _check.real("skin", skin, "finite and > 0 (extra search distance, length)")
        if not (math.isfinite(skin) and 0.0 < skin <= side):
            raise ConfigError(f"skin = {skin!r}: must be finite and > 0, at most the domain's larger side {side:g} "
                              "(extra search distance, length)")
        self.model = model
        self.capacity = capacity
        self.skin = skin
        p = model.precision
        n, r, dev = model.grain_count, model.world_count, model.device
        r_grain = float(model.grain_radius_np.max())
        r_wall = float(model.wall_radius_np.max()) if model.wall_particle_count else 0.0
        self.cell_size = max(2.0 * r_grain, r_grain + r_wall) + self.skin
        self.nx = max(1, int((xmax - xmin) // self.cell_size))
        self.ny = max(1, int((ymax - ymin) // self.cell_size))
        if r * self.nx * self.ny >= _check.INT32_MAX:
            nx, ny = (f"{v}" if v < 10**9 else f"{v:.3g}" for v in (self.nx, self.ny))  # one line for a huge domain
            raise ConfigError(f"neighbour grid of {r} worlds x {nx} x {ny} cells exceeds int32 keys; "
                              "use a smaller domain or fewer worlds per batch")
        self.origin = p.position_vec2(xmin, ymin)
        self.inv_cell = p.position_vec2(self.nx / (xmax - xmin), self.ny / (ymax - ymin))
        self.particle_count = n + model.wall_particle_count
        self.sentinel = r * self.nx * self.ny
        self.grid = cell_grid_type(model.features)()
        for name in ("origin", "inv_cell", "nx", "ny", "sentinel"):
            setattr(self.grid, name, getattr(self, name))
        friction = model.features.friction
        k = self.capacity

        def hist(size):
            return wp.zeros(size, dtype=p.vec2, device=dev) if friction else None

        self.count = wp.zeros(n, dtype=wp.int32, device=dev)
        self.index = wp.zeros(k * n, dtype=wp.int32, device=dev)
        self.history = hist(k * n)
        self.plane_history = hist(model.plane_count * n) if model.plane_count else None
        self.plane_touch = wp.zeros(n, dtype=wp.int32, device=dev) if (friction and model.plane_count) else None
        if model.plane_count > 30:
            raise ConfigError(f"plane count = {model.plane_count}: at most 30 flat walls (one flag bit each)")
        self._new_count = wp.zeros(n, dtype=wp.int32, device=dev)
        self._new_index = wp.zeros(k * n, dtype=wp.int32, device=dev)
        self._new_history = hist(k * n)
        self._keys = wp.zeros(2 * self.particle_count, dtype=wp.int32, device=dev)
        self._values = wp.zeros(2 * self.particle_count, dtype=wp.int32, device=dev)
        self._cell_start = wp.zeros(self.sentinel, dtype=wp.int32, device=dev)
        self._cell_end = wp.zeros(self.sentinel, dtype=wp.int32, device=dev)
        self.x_ref = wp.zeros(n, dtype=p.position_vec2, device=dev)
        self.world_rebuild = wp.ones(r, dtype=wp.int32, device=dev)
        self.rebuild_any = wp.ones(1, dtype=wp.int32, device=dev)
        self.overflow = wp.zeros(r, dtype=wp.int32, device=dev)
        self.deep_overlap = wp.zeros(r, dtype=wp.float64, device=dev)
        self.pass_through = wp.zeros(r, dtype=wp.float64, device=dev)
        self.pass_speed = wp.zeros(r, dtype=wp.float64, device=dev)
        self._overlap_limit = wp.zeros(r, dtype=p.scalar, device=dev)
        self.arrays = neighbor_arrays_type(model.features)()
        self.arrays.overlap_limit = self._overlap_limit
        for name in ("count", "index", "history", "plane_history", "plane_touch", "x_ref", "deep_overlap",
                     "pass_through", "pass_speed"):
            setattr(self.arrays, name, getattr(self, name))
        self.set_overlap_limit(0.2)
        self._rebuilds = wp.zeros(1, dtype=wp.int64, device=dev)

    def set_overlap_limit(self, fraction: float, worlds=None) -> None:
        """The overlap (fraction of the smaller radius) above which a force evaluation records a world's deepest
        overlap in ``deep_overlap`` (R,) float64 (read and cleared by :class:`warpgran.guards.WorldWatch`): of
        every world, or of ``worlds`` only (a slot that took a replica of another wall speed). ``overlap_limit``
        (R,) holds them on the host. Written into a device array, so graphs captured before the change see it."""
        if worlds is None:
            self.overlap_limit = np.full(self.model.world_count, float(fraction))
            self._overlap_limit.fill_(self.model.precision.scalar(fraction))
            return
        self.overlap_limit[np.asarray(worlds, dtype=np.int64)] = float(fraction)
        self._overlap_limit.assign(self.overlap_limit)  # (converted to the array's precision)

    @property
    def rebuild_count(self) -> int:
        """Number of rebuild passes so far (counted on the device, so exact inside graphs; a host sync)."""
        return int(self._rebuilds.numpy()[0])

    def request_rebuild(self, worlds=None) -> None:
        """Flag worlds (all by default) to rebuild their lists before the next force evaluation."""
        flags = self.world_rebuild.numpy()
        if worlds is None:
            flags[:] = 1
        else:
            flags[np.asarray(worlds, dtype=np.int64)] = 1
        self.world_rebuild.assign(flags)
        self.rebuild_any.fill_(1)

    def rebuild(self, x: wp.array, control: Control) -> None:
        """Rebuild the lists of every flagged world for positions ``x`` and clear the flags (device only, no
        host synchronisation: safe inside a CUDA graph)."""
        m = self.model
        cell_keys, cell_ranges, build_lists, commit_lists, clear_flags = _kernels(m.features)
        dev = m.device
        count = self.particle_count
        wp.launch(cell_keys, dim=count, device=dev, inputs=[m.arrays, control.arrays, x, self.grid],
                  outputs=[self._keys, self._values])
        wp.utils.radix_sort_pairs(self._keys, self._values, count)
        self._cell_start.zero_()
        self._cell_end.zero_()
        wp.launch(cell_ranges, dim=count, device=dev, inputs=[self._keys, count, self.sentinel],
                  outputs=[self._cell_start, self._cell_end])
        wp.launch(build_lists, dim=m.grain_count, device=dev,
                  inputs=[m.arrays, control.arrays, x, self.grid, m.precision.scalar(self.skin), self._values,
                          self._cell_start, self._cell_end, self.world_rebuild, self.arrays, self.capacity],
                  outputs=[self._new_count, self._new_index, self._new_history, self.overflow])
        wp.launch(commit_lists, dim=m.grain_count, device=dev,
                  inputs=[m.arrays, self.world_rebuild, x, self._new_count, self._new_index, self._new_history],
                  outputs=[self.arrays])
        wp.launch(clear_flags, dim=m.world_count, device=dev, inputs=[],
                  outputs=[self.world_rebuild, self.rebuild_any, self._rebuilds])

    def overflowed(self) -> np.ndarray:
        """Host copy of ``overflow`` (R,): per world the most partners a grain needed at a list build since the
        counter was last cleared where that exceeded the capacity, else 0 (one small copy, a host
        synchronisation)."""
        return self.overflow.numpy().copy()

    def clear_overflow(self, worlds) -> None:
        """Zero the overflow counters of ``worlds`` (retired by the watch; a world that takes a new state starts
        clean)."""
        over = self.overflow.numpy()
        over[np.asarray(worlds, dtype=np.int64)] = 0
        self.overflow.assign(over)

    def check_overflow(self) -> None:
        """Raise :class:`CapacityError` if any world overflowed its neighbour capacity (host synchronisation)."""
        over = self.overflowed()
        bad = np.flatnonzero(over)
        if bad.size:
            w = int(bad[0])
            raise CapacityError(
                f"neighbour capacity exceeded in world {w} (and {bad.size - 1} other worlds): a grain had "
                f"{int(over[w])} partners within R_i + R_j + skin but capacity is {self.capacity} slots; "
                f"raise the capacity (or reduce the skin {self.skin}) and rerun")

    def slot_table(self, name: str = "index") -> np.ndarray:
        """Host copy of a per-slot array (``index`` or ``history``) as (K, N) or (K, N, 2), whatever the layout;
        ``index`` holds partner ids (flag bits removed)."""
        n, k = self.model.grain_count, self.capacity
        a = getattr(self, name).numpy()
        if name == "index":
            a = a & int(PARTNER_MASK)
        if self.model.features.slot_major:
            return a.reshape(k, n, *a.shape[1:])
        return np.swapaxes(a.reshape(n, k, *a.shape[1:]), 0, 1)

    def grain_range_slots(self, name: str, start: int, stop: int) -> np.ndarray:
        """Host copy of per-slot array ``name`` (``index`` raw, flag bits kept, or ``history``) for grains
        ``start .. stop-1`` as (K, n) or (K, n, 2), copying only that range from the device."""
        n, k = self.model.grain_count, self.capacity
        arr = getattr(self, name)
        if self.model.features.slot_major:
            return np.stack([arr[s * n + start: s * n + stop].numpy() for s in range(k)])
        a = arr[start * k: stop * k].numpy()
        return np.swapaxes(a.reshape(stop - start, k, *a.shape[1:]), 0, 1)

    def set_grain_range_slots(self, name: str, start: int, values: np.ndarray) -> None:
        """Write (K, n[, 2]) ``values`` into per-slot array ``name`` for grains ``start .. start+n-1``."""
        n, k = self.model.grain_count, self.capacity
        arr = getattr(self, name)
        values = np.ascontiguousarray(values)
        stop = start + values.shape[1]
        if self.model.features.slot_major:
            for s in range(k):
                arr[s * n + start: s * n + stop].assign(values[s])
        else:
            arr[start * k: stop * k].assign(
                np.ascontiguousarray(np.swapaxes(values, 0, 1)).reshape(-1, *values.shape[2:]))

    def range_contacts(self, start: int, stop: int):
        """The touching contacts of grains ``start .. stop-1`` (host): ``(slot, grain, partner, history)``, each
        (c,) (grain relative to ``start``; history (c, 2) float64), in no particular order."""
        count = self.count[start:stop].numpy()
        raw = self.grain_range_slots("index", start, stop)
        hist = self.grain_range_slots("history", start, stop).astype(np.float64)
        k = np.arange(self.capacity)[:, None]
        touching = (k < count[None]) & ((raw & int(TOUCHING)) != 0)
        slot, grain = np.nonzero(touching)
        return slot, grain, raw[slot, grain] & int(PARTNER_MASK), hist[slot, grain]

    def set_range_contacts(self, start: int, grains: int, grain: np.ndarray, partner: np.ndarray,
                           history: np.ndarray) -> None:
        """Make ``grain`` (relative to ``start``, sorted) touch ``partner`` with ``history`` in the lists of
        grains ``start .. start + grains - 1``, which hold nothing else (their counts are set to match); each
        grain's contacts take its slots in the order given."""
        count = np.bincount(grain, minlength=grains).astype(np.int32)
        if count.size and count.max() > self.capacity:
            raise CapacityError(f"a grain has {int(count.max())} contacts but the neighbour capacity is "
                                f"{self.capacity} slots")
        first = np.concatenate([[0], np.cumsum(count)])[grain]
        slot = np.arange(grain.size) - first
        index = np.zeros((self.capacity, grains), dtype=np.int32)
        hist = np.zeros((self.capacity, grains, 2), dtype=self.model.precision.numpy)
        index[slot, grain] = partner | int(TOUCHING)
        hist[slot, grain] = history
        self.count[start:start + grains].assign(count)
        self.set_grain_range_slots("index", start, index)
        self.set_grain_range_slots("history", start, hist)

    def contact_histories(self) -> list[dict[int, np.ndarray]]:
        """Per grain, the tangential history of every pair that touched at the last force evaluation,
        keyed by partner (grain j, or N + b for wall particle b)."""
        n, k = self.model.grain_count, self.capacity
        raw = self.index.numpy()
        raw = raw.reshape(k, n) if self.model.features.slot_major else raw.reshape(n, k).T
        hist = self.slot_table("history")
        count = self.count.numpy()
        out = []
        for i in range(n):
            out.append({int(raw[s, i] & int(PARTNER_MASK)): hist[s, i] for s in range(count[i])
                        if raw[s, i] & ~int(PARTNER_MASK)})
        return out

    def pairs(self) -> list[set[int]]:
        """Host copy of every grain's listed partners (for tests and analysis)."""
        count = self.count.numpy()
        index = self.slot_table("index")
        return [set(index[: count[i], i].tolist()) for i in range(self.model.grain_count)]
