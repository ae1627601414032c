"""Geometry of the quasi-2D hopper of the paper (SPEC §1) and random non-overlapping fills.

The hopper has two vertical flat side walls at x = 0 and x = W and two lower inclined walls, each a line of
frozen, closely spaced, overlapping wall particles, rising at ``angle`` degrees from an outlet centred at
x = W/2, y = 0. The paper does not say how its outlet size L is measured (SPEC §1); ``outlet_reading`` says:

* ``"surface"`` (the default): L is the free width between the surfaces of the two lowest wall particles, whose
  centres sit at x = W/2 -+ (L/2 + r_w), y = 0;
* ``"centre"``: L is the distance between their centres, x = W/2 -+ L/2, a free width of L - d_w.
"""

import dataclasses
import functools
import math

import numpy as np

from .errors import ConfigError

__all__ = ["OUTLET_READINGS", "DEFAULT_OUTLET_READING", "HopperGeometry", "inclined_wall_particles", "random_fill",
           "random_fills", "random_fill_sequential", "close_pairs", "lattice_fill"]

OUTLET_READINGS = ("surface", "centre")
"""How the outlet size L is measured (module docstring): between the two lowest wall particles' surfaces, or
between their centres."""

DEFAULT_OUTLET_READING = "surface"
"""The reading of a scene without ``readings.outlet``: warpgran's geometry before the option (bitwise unchanged)."""


@dataclasses.dataclass(frozen=True)
class HopperGeometry:
    """Hopper dimensions (lengths in small-grain diameters d1).

    ``width`` W between the side planes; ``outlet`` L, free width between wall-particle surfaces (or with
    ``outlet_reading = "centre"`` the distance between the two lowest wall-particle centres, a free width of
    L - d_w: :attr:`free_width`); ``angle`` of the inclined walls to the horizontal (degrees); ``wall_diameter``
    and ``wall_spacing`` of the wall particles (centre-to-centre along the line). The outlet and its two lowest
    wall particles fit inside the side planes, outlet + 2 wall_diameter < width (the rule of scene files; at
    equality the lowest wall particles sit on the side planes).
    """

    width: float = 20.0
    outlet: float = 4.2
    angle: float = 45.0
    wall_diameter: float = 1.0
    wall_spacing: float = 0.25
    outlet_reading: str = DEFAULT_OUTLET_READING

    def __post_init__(self):
        checks = [("width", self.width, 0.0, math.inf), ("outlet", self.outlet, 0.0, self.width),
                  ("angle", self.angle, 0.0, 89.0), ("wall_diameter", self.wall_diameter, 0.0, math.inf),
                  ("wall_spacing", self.wall_spacing, 0.0, math.inf)]
        for name, value, lo, hi in checks:
            if not (math.isfinite(value) and lo < value < hi):
                raise ConfigError(f"hopper {name} = {value!r}: allowed range is ({lo}, {hi})")
        if not self.outlet + 2.0 * self.wall_diameter < self.width:
            raise ConfigError(f"hopper outlet = {self.outlet!r} plus two wall particles of wall_diameter = "
                              f"{self.wall_diameter!r} does not fit in width = {self.width!r} (outlet + 2 "
                              "wall_diameter must be < width)")
        if self.outlet_reading not in OUTLET_READINGS:
            raise ConfigError(f"hopper outlet_reading = {self.outlet_reading!r}: allowed values are "
                              f"{OUTLET_READINGS[0]!r} and {OUTLET_READINGS[1]!r}")
        if not self.free_width > 0.0:
            raise ConfigError(f"hopper outlet = {self.outlet!r} with outlet_reading = 'centre': the free width "
                              f"outlet - wall_diameter = {self.free_width:.6g} must be > 0")

    @property
    def wall_radius(self) -> float:
        return 0.5 * self.wall_diameter

    @property
    def free_width(self) -> float:
        """The outlet's free width between the two lowest wall-particle surfaces: L, or L - d_w when L is read
        centre to centre."""
        return self.outlet if self.outlet_reading == "surface" else self.outlet - self.wall_diameter

    @property
    def outlet_edges(self) -> tuple[float, float]:
        """x of the two lowest wall-particle centres: W/2 -+ (L/2 + r_w), or W/2 -+ L/2 when L is read centre
        to centre."""
        c = 0.5 * self.width
        if self.outlet_reading == "surface":
            h = 0.5 * self.outlet + self.wall_radius
        else:
            h = 0.5 * self.outlet
        return c - h, c + h

    @property
    def wall_top(self) -> float:
        """Height at which the inclined walls meet the side planes (centre line)."""
        return self.outlet_edges[0] * math.tan(math.radians(self.angle))


def inclined_wall_particles(geometry: HopperGeometry) -> np.ndarray:
    """Centres (n, 2) of the wall particles of both inclined walls, from the outlet up to the side walls."""
    left, right = geometry.outlet_edges
    a = math.radians(geometry.angle)
    length = left / math.cos(a)
    s = np.arange(0.0, length + 1e-12, geometry.wall_spacing)
    lhs = np.stack([left - s * math.cos(a), s * math.sin(a)], axis=1)
    rhs = np.stack([right + s * math.cos(a), s * math.sin(a)], axis=1)
    return np.concatenate([lhs, rhs])


def lattice_fill(geometry: HopperGeometry, count: int, rng: np.random.Generator, *, radii=(0.5, 0.6),
                 y0: float | None = None, jitter: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """``count`` grains on a loose square lattice above the inclined walls, 50/50 bidisperse in random order.

    Returns (positions (count, 2), radii (count,)). The lattice pitch is the large diameter plus a gap, so no
    two grains overlap; each row starts above the top of the inclined walls (or at ``y0``).
    """
    r_max = max(radii)
    pitch = 2.0 * r_max + 2.0 * jitter + 0.02
    per_row = int((geometry.width - 2.0 * r_max) // pitch)
    if per_row < 1:
        raise ConfigError(f"hopper width {geometry.width} too small for grains of radius {r_max}")
    base = (geometry.wall_top + geometry.wall_radius + r_max + 0.1) if y0 is None else y0
    k = np.arange(count)
    x = r_max + 0.01 + pitch * (k % per_row) + 0.5 * (geometry.width - 2 * r_max - pitch * (per_row - 1)) - r_max
    y = base + pitch * (k // per_row)
    pos = np.stack([x, y], axis=1) + rng.uniform(-jitter, jitter, size=(count, 2))
    rad = np.where(rng.permutation(count) % 2 == 0, radii[0], radii[1]).astype(np.float64)
    return pos, rad


def random_fill(geometry: HopperGeometry, candidates: int, rng: np.random.Generator, *, radii=(0.5, 0.6),
                y_range=(25.0, 400.0), cutoff: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The paper's fill: ``candidates`` grains dropped uniformly in the container between heights
    ``y_range``, 50/50 bidisperse, then overlaps deleted as LAMMPS ``delete_atoms overlap cutoff`` does: in
    creation order, a candidate is deleted if any candidate not yet deleted lies within ``cutoff`` of it
    (default: the largest diameter). With the paper's 50000 candidates between heights 25 and 400 in W = 20
    this leaves 1550-1650 grains, as the paper reports. Returns (positions, radii) sorted by height.

    The sequential rule has a closed form, used here: candidate i survives exactly when no later candidate
    lies within the cutoff. (A later neighbour is still alive when i is looked at, so i goes; and if i has
    no later neighbour, every earlier neighbour j had i as its later neighbour and went before i was looked
    at.) So one pass over the pairs closer than the cutoff deletes the lower index of each; the tests compare
    it with the sequential loop (:func:`random_fill_sequential`)."""
    rad, x, y, cut = _fill_candidates(geometry, candidates, rng, radii, y_range, cutoff)
    i, j = close_pairs(np.stack([x, y], axis=1), cut)
    alive = np.ones(candidates, dtype=bool)
    alive[np.minimum(i, j)] = False  # the earlier of each close pair goes
    keep = np.flatnonzero(alive)
    keep = keep[np.argsort(y[keep], kind="stable")]
    return np.stack([x[keep], y[keep]], axis=1), rad[keep]


FILL_WORLDS_PER_LAUNCH = 64
"""Fills whose candidates one launch of :func:`random_fills`' kernel takes (a bound on its arrays: 64 paper fills
hold 3.2e6 candidates: about 150 MB of arrays with the hash grid)."""

BORDERLINE = 1e-9
"""Relative band about cutoff^2 inside which :func:`random_fills` leaves a pair's distance to the host's numpy
test: a device's rounding of dx^2 + dy^2 (a fused multiply-add, another order) differs from numpy's by ~1e-16
relative, far inside it, so the kernel decides only pairs that every rounding decides the same way."""


def random_fills(geometry: HopperGeometry, candidates: int, seeds, *, radii=(0.5, 0.6), y_range=(25.0, 400.0),
                 cutoff: float | None = None, device="cpu") -> list:
    """:func:`random_fill` of each of ``seeds`` (``numpy.random.default_rng(seed)``), the same grains bit for bit,
    with the overlap rule on a Warp device: a list of (positions, radii), one per seed.

    The candidates are drawn by numpy exactly as :func:`random_fill` draws them; the closed form of the deletion
    rule (a candidate survives when no later candidate of its fill lies within the cutoff) is one hash-grid
    query per candidate in one kernel over the fills of a launch (:data:`FILL_WORLDS_PER_LAUNCH`), each fill
    binned apart from the others. A pair whose squared distance is within :data:`BORDERLINE` of cutoff^2 is
    decided on the host by numpy's arithmetic, so the survivors do not depend on the device's rounding. Cost
    (tools/bench_fill.py, 2 cores, 2026-12-24): 64 paper fills (5e4 candidates each) in 1.6 s, a share of the seeds
    per thread, against 6.5 s for random_fill in two threads (docs/performance.md)."""
    from .runtime import init_warp

    wp = init_warp()
    dev = wp.get_device(device)
    seeds = list(seeds)
    out = []
    if candidates < 1:  # nothing to bin: the empty fills random_fill gives
        return [random_fill(geometry, candidates, np.random.default_rng(s), radii=radii, y_range=y_range,
                            cutoff=cutoff) for s in seeds]
    for first in range(0, len(seeds), FILL_WORLDS_PER_LAUNCH):
        drawn = [_fill_candidates(geometry, candidates, np.random.default_rng(s), radii, y_range, cutoff)
                 for s in seeds[first:first + FILL_WORLDS_PER_LAUNCH]]
        cut = drawn[0][3]
        x = np.concatenate([d[1] for d in drawn])
        y = np.concatenate([d[2] for d in drawn])
        world = np.repeat(np.arange(len(drawn), dtype=np.int32), candidates)
        # each fill binned in its own strip of x, a cutoff and more apart (the distances use x and y themselves)
        shift = (geometry.width + 2.0 * cut + 1.0) * world
        bins = np.stack([x + shift, y, np.zeros_like(x)], axis=1).astype(np.float32)
        search = float(cut) * 1.001 + 1e-3  # float32 bins: a margin over the float64 cutoff; a superset only
        # a table of one cell per cell of the strip (fewer would hash several cells to one and scan them all)
        span = bins.max(axis=0) - bins.min(axis=0)
        grid = wp.HashGrid(int(span[0] / search) + 2, int(span[1] / search) + 2, 1, device=dev)
        points = wp.array(bins, dtype=wp.vec3, device=dev)
        grid.build(points, search)
        dead = wp.zeros(len(x), dtype=wp.int32, device=dev)
        border = wp.zeros(len(x), dtype=wp.int32, device=dev)
        c2 = float(cut) * float(cut)
        wp.launch(_later_neighbour_kernel(), dim=len(x), device=dev,
                  inputs=[grid.id, points, wp.array(x, dtype=wp.float64, device=dev),
                          wp.array(y, dtype=wp.float64, device=dev), wp.array(world, dtype=wp.int32, device=dev),
                          search, c2 * (1.0 - BORDERLINE), c2 * (1.0 + BORDERLINE)],
                  outputs=[dead, border])
        dead_np, border_np = dead.numpy().astype(bool), border.numpy().astype(bool)
        for k, (rad, xk, yk, _) in enumerate(drawn):
            lo = k * candidates
            alive = _survivors(xk, yk, dead_np[lo:lo + candidates], border_np[lo:lo + candidates], cut)
            keep = np.flatnonzero(alive)
            keep = keep[np.argsort(yk[keep], kind="stable")]
            out.append((np.stack([xk[keep], yk[keep]], axis=1), rad[keep]))
    return out


def _survivors(x, y, dead, borderline, cut) -> np.ndarray:
    """The candidates of one fill that survive: not ``dead`` (a later candidate within the cutoff, decided by the
    kernel), and, for those the kernel left ``borderline``, no later candidate within the cutoff by numpy's test
    (random_fill's arithmetic: (d * d).sum() < cut * cut). A bool array per candidate."""
    alive = ~np.asarray(dead, dtype=bool)
    for i in np.flatnonzero(np.asarray(borderline, dtype=bool) & alive):  # rare: a pair within BORDERLINE
        d = np.stack([x[i + 1:] - x[i], y[i + 1:] - y[i]], axis=1)
        alive[i] = not ((d * d).sum(axis=1) < cut * cut).any()
    return alive


@functools.lru_cache(maxsize=None)
def _later_neighbour_kernel():
    """The kernel of :func:`random_fills` (made at first use: this module imports no Warp otherwise)."""
    import warp as wp

    @wp.kernel(enable_backward=False)
    def later_neighbour(grid: wp.uint64, bins: wp.array(dtype=wp.vec3), x: wp.array(dtype=wp.float64),
                        y: wp.array(dtype=wp.float64), world: wp.array(dtype=wp.int32), search: float,
                        cut2_below: wp.float64, cut2_above: wp.float64,
                        dead_out: wp.array(dtype=wp.int32), borderline_out: wp.array(dtype=wp.int32)):
        # candidate i: dead if a later candidate of its fill is within the cutoff for every rounding (squared
        # distance below cut2_below), borderline if one is within the band left to the host
        i = wp.tid()
        query = wp.hash_grid_query(grid, bins[i], search)
        j = int(0)
        while wp.hash_grid_query_next(query, j):
            if j > i and world[j] == world[i]:
                dx = x[i] - x[j]
                dy = y[i] - y[j]
                d2 = dx * dx + dy * dy
                if d2 < cut2_below:
                    dead_out[i] = 1
                elif d2 < cut2_above:
                    borderline_out[i] = 1

    return later_neighbour


def random_fill_sequential(geometry: HopperGeometry, candidates: int, rng: np.random.Generator, *,
                           radii=(0.5, 0.6), y_range=(25.0, 400.0), cutoff: float | None = None):
    """:func:`random_fill` by the literal sequential rule of LAMMPS ``delete_atoms overlap`` (a loop over the
    candidates in creation order against all not yet deleted, O(candidates^2)): the brute-force twin of the
    tests."""
    rad, x, y, cut = _fill_candidates(geometry, candidates, rng, radii, y_range, cutoff)
    alive = np.ones(candidates, dtype=bool)
    for i in range(candidates):
        near = alive.copy()
        near[i] = False
        if ((x[near] - x[i]) ** 2 + (y[near] - y[i]) ** 2 < cut * cut).any():
            alive[i] = False
    keep = np.flatnonzero(alive)
    keep = keep[np.argsort(y[keep], kind="stable")]
    return np.stack([x[keep], y[keep]], axis=1), rad[keep]


def _fill_candidates(geometry, candidates, rng, radii, y_range, cutoff):
    rad = np.where(rng.random(candidates) < 0.5, radii[0], radii[1]).astype(np.float64)
    x = rng.uniform(rad, geometry.width - rad)
    y = rng.uniform(y_range[0], y_range[1], size=candidates)
    cut = 2.0 * max(radii) if cutoff is None else float(cutoff)
    return rad, x, y, cut


def close_pairs(points: np.ndarray, cut: float) -> tuple[np.ndarray, np.ndarray]:
    """All pairs of ``points`` (n, 2) closer than ``cut`` (squared distance < cut^2), each once, by a cell
    list of side ``cut`` in numpy: points sorted by cell; each point's candidates are the later points of its
    own cell and all points of 4 forward neighbour cells (a half stencil, expanded with ``np.repeat``).
    Returns two int64 arrays (i, j) of indices into ``points``, i != j, in no particular order."""
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    c = np.floor((p - p.min(axis=0)) / cut).astype(np.int64)
    nx = int(c[:, 0].max()) + 3  # one empty cell of padding on each side
    ny = int(c[:, 1].max()) + 3
    cell = (c[:, 1] + 1) * nx + (c[:, 0] + 1)
    order = np.argsort(cell, kind="stable")
    cs, ps = cell[order], p[order]
    counts = np.bincount(cs, minlength=nx * ny)
    begin = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(n) - begin[cs]  # position of each sorted point in its cell
    # own cell, later points only; then the cells right, up-left, up, up-right: all points
    first = np.stack([begin[cs] + rank + 1] + [begin[cs + o] for o in (1, nx - 1, nx, nx + 1)], axis=1)
    length = np.stack([counts[cs] - rank - 1] + [counts[cs + o] for o in (1, nx - 1, nx, nx + 1)], axis=1)
    length, first = length.ravel(), first.ravel()
    rep = np.repeat(np.arange(n * 5), length)
    a = rep // 5
    b = first[rep] + (np.arange(len(rep)) - np.repeat(np.cumsum(length) - length, length))
    d = ps[a] - ps[b]
    close = (d * d).sum(axis=1) < cut * cut
    return order[a[close]], order[b[close]]


GRAIN, WALL = 0, 1
"""Material ids of the paper scene: grains and walls (wall particles and side planes)."""


def paper_materials():
    """Material table of the paper (SPEC §1): id 0 grains (mu = 0.8 among themselves), id 1 walls (mu = 0.5
    against grains); the wall-wall entry is never used (wall particles do not interact)."""
    from .materials import MaterialTable, paper_grain_contact, paper_wall_contact

    table = MaterialTable(2)
    table.set(GRAIN, GRAIN, paper_grain_contact())
    table.set(GRAIN, WALL, paper_wall_contact())
    table.set(WALL, WALL, paper_wall_contact())
    return table


def lid_wall_particles(geometry: HopperGeometry) -> np.ndarray:
    """Centres of a row of wall particles that closes the outlet (y = 0, between the two lowest wall
    particles, same spacing), used while filling and settling."""
    left, right = geometry.outlet_edges
    n = max(1, int(round((right - left) / geometry.wall_spacing)))
    xs = np.linspace(left, right, n + 1)[1:-1]
    return np.stack([xs, np.zeros_like(xs)], axis=1)


def add_hopper(builder, geometry: HopperGeometry, *, world: int, lid: bool, moving: bool = True) -> np.ndarray:
    """Add one world's wall particles (inclined walls, moving when ``moving``; the static lid when ``lid``).
    Returns the lid's wall-particle indices (empty without a lid), to open it with
    :meth:`warpgran.simulate.Simulator.remove_wall_particles`."""
    builder.add_wall_particles(world=world, positions=inclined_wall_particles(geometry),
                               radii=geometry.wall_radius, material=WALL, moving=moving)
    if lid:
        return builder.add_wall_particles(world=world, positions=lid_wall_particles(geometry),
                                          radii=geometry.wall_radius, material=WALL, moving=False)
    return np.array([], dtype=np.int64)


def add_side_planes(builder, geometry: HopperGeometry) -> None:
    """The two vertical side walls x = 0 and x = W (shared by all worlds)."""
    builder.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0), material=WALL)
    builder.add_plane(point=(geometry.width, 0.0), normal=(-1.0, 0.0), material=WALL)
