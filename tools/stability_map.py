"""Stability map of the time integration: for which dt each kind of contact stays stable, and how the
boundary compares with warpgran.timestep's estimate, case by case.

Every case runs warpgran's own engine (float64 unless named), with its dt = s x (the case's estimate) for
s = 0.05, 0.10, ..., 2.00, and each (case, s) in 16 variants run side by side as 16 worlds of one batch:

- ``collision``: two grains (radii 0.5 and 0.5 x ratio, mass (2R)^3, no gravity) approach at speed v,
  head-on (mu = 0) or with an impact parameter of half the radius sum (mu = 10: they roll and slide). The 16
  variants are the touch phase: the first overlapping step falls at a fraction (w + 1/2)/16 of a step.
- ``wall_line``: a grain falls at speed v onto a straight line of fixed wall particles (radius 0.5, centres
  0.25 apart, as in the paper's hopper), touching several at once; variants: 4 touch phases x 4 lateral
  offsets along the line.
- ``squeezed``: a light grain (m = 1) hit from both sides at once by two grains of mass M at speed v.
- ``column``: a column of n grains (radius 0.5) on a floor under gravity, the top one of mass M, the others
  m = 1; persistent loaded contacts. Variants: every contact starts at rest at q times its static overlap,
  q = (w + 1/2)/8 (q = 0.06 ... 1.94: loaded suddenly, or released from a compression).
- ``deep_overlap``: two grains at rest overlapping by q of the smaller radius (one world).
- ``paper_pile``: the settled paper hopper (tools/data, 1600 grains) made conservative (gamma = mu = 0) with
  its lid taken away, so that it slumps and flows for 1 time unit; and the same pile with the paper's
  materials vibrating at Gamma = 14 for 5 periods (dt relative to the scene's estimate, ``warpgran check
  scenes/hopper_paper.toml``, followed up to 10 x).

The estimate of a case is warpgran.timestep.network_step on the case's own contacts, found the way
critical_time_step finds the scene's: impact overlaps from the impact speed (bounded by the energy of
both grains where two hit one), static overlaps from the weight carried, the wall particles within reach of
the impact's depth, Gershgorin over each grain's contacts.

Energy E(t): kinetic (translation and rotation, full-step velocities) + Hertz elastic (2/5) kn sqrt(R*)
delta^(5/2) of every normal contact + gravitational; the tangential springs' energy is not counted (the
frictional cases are not conservative anyway). E_in: the energy put in (the kinetic energy of the approach;
for a column or a deep overlap, E(0) - E(equilibrium): what can oscillate).

- **loose**: no non-finite value, no overlap deeper than the smaller radius, no pass-through (head-on
  grains swapping order), and E(t) - E_ref <= 0.5 E_in at every step (E_ref = E_in for impacts, E(0) for
  columns and deep overlaps).
- **strict** (cases without friction, where the contact law itself conserves or dissipates energy): loose,
  and E(t) - E_ref <= 0.01 E_in at every step during and after the contact (this counts the integrator's
  bounded energy error as well as any growth). A frictional contact is left out: LAMMPS's tangential spring,
  force kt sqrt(R* delta) times a shear history that starts at the first overlapping step, is not
  conservative (an oblique sticking collision at mu = 10 ends with up to 1.2 % more energy than it started
  with at s = 0.1, depending on the touch phase), so energy growth there does not measure the integrator.

The boundary of a case (for each criterion) is the largest s at which every variant passes at that s and at
every smaller s; ``stable_above`` lists the s above the boundary at which every variant passes again (a
boundary that is not sharp). Combinations whose impact overlap would exceed the smaller radius (a soft
contact hit so fast that the grains pass through each other in exact arithmetic too) are kept in the file
but left out of the boundary statistics.

Writes docs/benchmarks/stability_map.json and prints a summary.

    python tools/stability_map.py [--quick] [--families collision column ...] [--part K N]
    python tools/stability_map.py --merge part0.json part1.json   (the parts of a run on two cores)
"""

import argparse
import datetime
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpgran as wg
from warpgran.integrate import full_step
from warpgran.io import write_whole
from warpgran.materials import ContactParameters, MaterialTable
from warpgran.scene import load_scene
from warpgran.timestep import (Contact, contact_duration, critical_time_step, impact_overlap_of, load_overlap,
                               network_step, wall_line_contacts)

ROOT = Path(__file__).resolve().parents[1]
FACTORS = [round(0.05 + 0.05 * k, 2) for k in range(40)]  # 0.05 ... 2.00
VARIANTS = 16
STRICT, LOOSE = 0.01, 0.5
# steps per run at most: an instability of the stiffest mode shows within a few hundred steps; a strongly
# overdamped contact (gamma_n = 5e4) would otherwise take ~5000 steps at s = 0.1 to let go
MAX_STEPS = 1500
WALL_R, WALL_SPACING = 0.5, 0.25


def materials(kn, gamma_n, mu):
    mats = MaterialTable(1)
    mats.set(0, 0, ContactParameters(kn=kn, kt=2.0 * kn / 7.0, gamma_n=gamma_n, gamma_t=0.0, mu=mu))
    return mats


class Batch:
    """The energy and health of every world of a small batch (equal grain and wall counts per world)."""

    def __init__(self, sim, kn, gravity):
        m = sim.model
        self.sim, self.kn, self.gravity = sim, kn, gravity
        self.r = m.grain_radius_np.astype(np.float64)
        self.m = m.grain_mass_np.astype(np.float64)
        self.worlds = m.world_count
        self.n = m.grain_count // self.worlds
        self.wx = m.wall_position_np.astype(np.float64).reshape(self.worlds, -1, 2) if m.wall_particle_count else None
        self.wr = m.wall_radius_np.astype(np.float64).reshape(self.worlds, -1) if m.wall_particle_count else None

    def measure(self):
        """Per world: (E, deepest overlap / smaller radius, all finite) at the state's previous full step."""
        sim = self.sim
        snap = full_step(sim.model, sim.state, sim.dt)
        x = snap["x"].reshape(self.worlds, self.n, 2)
        v = snap["v"].reshape(self.worlds, self.n, 2)
        w = snap["omega"].reshape(self.worlds, self.n)
        r = self.r.reshape(self.worlds, self.n)
        m = self.m.reshape(self.worlds, self.n)
        finite = np.isfinite(x).all(axis=(1, 2)) & np.isfinite(v).all(axis=(1, 2)) & np.isfinite(w).all(axis=1)
        e = 0.5 * (m * (v * v).sum(axis=2)).sum(axis=1) + 0.2 * (m * r * r * w * w).sum(axis=1)
        if self.gravity:
            e = e + (m * x[:, :, 1]).sum(axis=1)
        deep = np.zeros(self.worlds)
        for i, j in itertools.combinations(range(self.n), 2):
            dist = np.linalg.norm(x[:, i] - x[:, j], axis=1)
            delta = np.maximum(r[:, i] + r[:, j] - dist, 0.0)
            rs = r[:, i] * r[:, j] / (r[:, i] + r[:, j])
            e = e + 0.4 * self.kn * np.sqrt(rs) * delta**2.5
            deep = np.maximum(deep, delta / np.minimum(r[:, i], r[:, j]))
        if self.wx is not None:
            d = x[:, :, None, :] - self.wx[:, None, :, :]
            dist = np.linalg.norm(d, axis=3)
            delta = np.maximum(r[:, :, None] + self.wr[:, None, :] - dist, 0.0)
            rs = r[:, :, None] * self.wr[:, None, :] / (r[:, :, None] + self.wr[:, None, :])
            e = e + (0.4 * self.kn * np.sqrt(rs) * delta**2.5).sum(axis=(1, 2))
            deep = np.maximum(deep, (delta / np.minimum(r[:, :, None], self.wr[:, None, :])).max(axis=(1, 2)))
        if self.gravity:  # the floor y = 0
            delta = np.maximum(r - x[:, :, 1], 0.0)
            e = e + (0.4 * self.kn * np.sqrt(r) * delta**2.5).sum(axis=1)
            deep = np.maximum(deep, (delta / r).max(axis=1))
        e = np.where(finite, e, np.inf)
        return e, deep, finite, x


def run_batch(sim, steps, e_ref, e_in, kn, gravity, head_on=None, conservative=True):
    """Step ``sim`` ``steps`` times, measuring each world every step; returns per-world dicts."""
    batch = Batch(sim, kn, gravity)
    worst = np.full(batch.worlds, -np.inf)
    deepest = np.zeros(batch.worlds)
    finite = np.ones(batch.worlds, dtype=bool)
    for _ in range(min(steps, MAX_STEPS)):
        sim.run(1)
        e, deep, ok, x = batch.measure()
        worst = np.maximum(worst, np.where(ok, e - e_ref, np.inf))
        deepest = np.maximum(deepest, np.where(ok, deep, np.inf))
        finite &= ok
        if not finite.any():
            break
    passed = np.zeros(batch.worlds, dtype=bool)
    if head_on is not None:  # (i, j): grain i must stay at smaller x than grain j
        i, j = head_on
        passed = ~(x[:, i, 0] < x[:, j, 0])
    growth = worst / e_in
    loose = finite & (deepest < 1.0) & ~passed & (growth <= LOOSE)
    strict = loose & (growth <= STRICT) if conservative else np.zeros_like(loose)
    return {"growth": [float(g) if math.isfinite(g) else None for g in growth],
            "deepest": [float(d) if math.isfinite(d) else None for d in deepest],
            "loose": loose.tolist(), "strict": strict.tolist() if conservative else None}


def collision(kn, gamma_n, mu, v, ratio, precision):
    r1, r2 = 0.5, 0.5 * ratio
    m1, m2 = (2 * r1) ** 3, (2 * r2) ** 3
    m_eff, r_eff = m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2)
    delta = impact_overlap_of(kn, m_eff, r_eff, v)
    est = network_step([(m1, [Contact(kn, gamma_n, m_eff, r_eff, delta, m2)]),
                        (m2, [Contact(kn, gamma_n, m_eff, r_eff, delta, m1)])])[0]
    t_c = contact_duration(kn, m_eff, r_eff, v)
    offset = 0.5 * (r1 + r2) if mu > 0 else 0.0
    along = math.sqrt((r1 + r2) ** 2 - offset**2)

    def run(dt):
        b = wg.ModelBuilder(materials=materials(kn, gamma_n, mu), world_count=VARIANTS, gravity=(0.0, 0.0))
        for w in range(VARIANTS):
            gap = v * dt * (1.0 + (w + 0.5) / VARIANTS)
            b.add_grains(world=w, positions=[[0.0, 0.0], [along + gap, offset]], radii=[r1, r2],
                         masses=[m1, m2], velocities=[[m2 / (m1 + m2) * v, 0.0], [-m1 / (m1 + m2) * v, 0.0]])
        span = 4.0 * (r1 + r2) + 2.0 * v * (4.0 * t_c + 8.0 * dt)
        model = b.finalize("cpu", precision=precision, domain=(-span, -span, span, span))
        sim = wg.Simulator(model, dt=dt, skin=0.5 * (r1 + r2), neighbor_capacity=4, graph=False)
        e_in = 0.5 * m_eff * v * v
        steps = int(math.ceil(3.0 * t_c / dt)) + 6
        return run_batch(sim, steps, e_in, e_in, kn, False, head_on=(0, 1) if mu == 0 else None,
                         conservative=mu == 0)

    return est, run, {"delta_max_per_radius": delta / min(r1, r2)}


def wall_line(kn, gamma_n, v, radius, precision):
    m = (2 * radius) ** 3
    r_eff = radius * WALL_R / (radius + WALL_R)
    delta = impact_overlap_of(kn, m, r_eff, v)
    count = wall_line_contacts(radius, WALL_R, WALL_SPACING, delta)
    est = network_step([(m, [Contact(kn, gamma_n, m, r_eff, delta, math.inf, count)])])[0]
    t_c = contact_duration(kn, m, r_eff, v)
    xs = np.arange(-12, 13) * WALL_SPACING

    def run(dt):
        b = wg.ModelBuilder(materials=materials(kn, gamma_n, 0.0), world_count=VARIANTS, gravity=(0.0, 0.0))
        for w in range(VARIANTS):
            phase, lateral = (w // 4 + 0.5) / 4, (w % 4) / 4 * WALL_SPACING
            y0 = radius + WALL_R + v * dt * (1.0 + phase)
            b.add_grains(world=w, positions=[[lateral, y0]], radii=[radius], masses=[m], velocities=[[0.0, -v]])
            b.add_wall_particles(world=w, positions=np.stack([xs, np.zeros_like(xs)], axis=1),
                                 radii=np.full(xs.size, WALL_R))
        span = 6.0 + 2.0 * v * (4.0 * t_c + 8.0 * dt)
        model = b.finalize("cpu", precision=precision, domain=(-span, -span, span, span))
        sim = wg.Simulator(model, dt=dt, skin=0.5, neighbor_capacity=16, graph=False)
        e_in = 0.5 * m * v * v
        return run_batch(sim, int(math.ceil(3.0 * t_c / dt)) + 6, e_in, e_in, kn, False)

    return est, run, {"delta_max_per_radius": delta / min(radius, WALL_R), "wall_contacts": count}


def squeezed(kn, gamma_n, v, mass, precision):
    r = 0.5
    m_eff, r_eff = mass / (mass + 1.0), 0.5 * r
    delta = impact_overlap_of(kn, 2.0 * mass, r_eff, v)  # one contact can hold at most the whole energy M v^2
    est = network_step([(1.0, [Contact(kn, gamma_n, m_eff, r_eff, delta, mass, 2)]),
                        (mass, [Contact(kn, gamma_n, m_eff, r_eff, delta, 1.0)])])[0]
    t_c = contact_duration(kn, 2.0 * mass, r_eff, v)

    def run(dt):
        b = wg.ModelBuilder(materials=materials(kn, gamma_n, 0.0), world_count=VARIANTS, gravity=(0.0, 0.0))
        for w in range(VARIANTS):
            gap = v * dt * (1.0 + (w + 0.5) / VARIANTS)
            b.add_grains(world=w, positions=[[-2 * r - gap, 0.0], [0.0, 0.0], [2 * r + gap, 0.0]],
                         radii=[r, r, r], masses=[mass, 1.0, mass], velocities=[[v, 0.0], [0.0, 0.0], [-v, 0.0]])
        span = 8.0 + 2.0 * v * (6.0 * t_c + 8.0 * dt)
        model = b.finalize("cpu", precision=precision, domain=(-span, -span, span, span))
        sim = wg.Simulator(model, dt=dt, skin=0.5, neighbor_capacity=4, graph=False)
        e_in = mass * v * v
        return run_batch(sim, int(math.ceil(5.0 * t_c / dt)) + 6, e_in, e_in, kn, False, head_on=(0, 1))

    return est, run, {"delta_max_per_radius": delta / r}


def column(kn, gamma_n, n, mass, precision):
    r = 0.5
    masses = np.ones(n)
    masses[-1] = mass
    carried = np.cumsum(masses[::-1])[::-1]  # load on the contact below grain k: the weight of k and above
    d_floor = load_overlap(kn, r, carried[0])
    d_pairs = [load_overlap(kn, 0.5 * r, carried[k]) for k in range(1, n)]
    rows = []
    for k in range(n):
        cts = []
        below = Contact(kn, gamma_n, masses[k], r, d_floor) if k == 0 else Contact(
            kn, gamma_n, masses[k] * masses[k - 1] / (masses[k] + masses[k - 1]), 0.5 * r, d_pairs[k - 1],
            masses[k - 1])
        cts.append(below)
        if k + 1 < n:
            cts.append(Contact(kn, gamma_n, masses[k] * masses[k + 1] / (masses[k] + masses[k + 1]), 0.5 * r,
                               d_pairs[k], masses[k + 1]))
        rows.append((masses[k], cts))
    est, lam, _ = network_step(rows)
    period = 2.0 * math.pi / math.sqrt(lam)
    # equilibrium heights and energy
    y_eq = np.empty(n)
    y_eq[0] = r - d_floor
    for k in range(1, n):
        y_eq[k] = y_eq[k - 1] + 2 * r - d_pairs[k - 1]

    def energy_at(y):
        e = (masses * y).sum() + 0.4 * kn * math.sqrt(r) * max(r - y[0], 0.0) ** 2.5
        for k in range(1, n):
            e += 0.4 * kn * math.sqrt(0.5 * r) * max(2 * r - (y[k] - y[k - 1]), 0.0) ** 2.5
        return e

    e_eq = energy_at(y_eq)
    qs = [(w + 0.5) / 8.0 for w in range(VARIANTS)]
    ys = []
    for q in qs:
        y = np.empty(n)
        y[0] = r - q * d_floor
        for k in range(1, n):
            y[k] = y[k - 1] + 2 * r - q * d_pairs[k - 1]
        ys.append(y)
    e0 = np.array([energy_at(y) for y in ys])

    def run(dt):
        b = wg.ModelBuilder(materials=materials(kn, gamma_n, 0.0), world_count=VARIANTS, gravity=(0.0, -1.0))
        for w in range(VARIANTS):
            b.add_grains(world=w, positions=np.stack([np.zeros(n), ys[w]], axis=1), radii=np.full(n, r),
                         masses=masses)
        b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
        model = b.finalize("cpu", precision=precision, domain=(-4.0, -2.0, 4.0, 2.0 * n + 4.0))
        sim = wg.Simulator(model, dt=dt, skin=0.25, neighbor_capacity=4, graph=False)
        steps = int(math.ceil(40.0 * period / dt))
        res = run_batch(sim, steps, e0, e0 - e_eq, kn, True)
        return res

    return est, run, {"static_overlap_per_radius": max([d_floor] + d_pairs) / r, "period": period}


def deep_overlap(kn, gamma_n, ratio, q, precision):
    r1, r2 = 0.5, 0.5 * ratio
    m1, m2 = (2 * r1) ** 3, (2 * r2) ** 3
    m_eff, r_eff = m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2)
    delta0 = q * r1
    est = network_step([(m1, [Contact(kn, gamma_n, m_eff, r_eff, delta0, m2)]),
                        (m2, [Contact(kn, gamma_n, m_eff, r_eff, delta0, m1)])])[0]
    e_el = 0.4 * kn * math.sqrt(r_eff) * delta0**2.5
    v_out = math.sqrt(2 * e_el / m_eff)
    t_c = contact_duration(kn, m_eff, r_eff, v_out)

    def run(dt):
        b = wg.ModelBuilder(materials=materials(kn, gamma_n, 0.0), world_count=1, gravity=(0.0, 0.0))
        b.add_grains(world=0, positions=[[0.0, 0.0], [r1 + r2 - delta0, 0.0]], radii=[r1, r2], masses=[m1, m2])
        span = 4.0 * (r1 + r2) + 2.0 * v_out * (4.0 * t_c + 8.0 * dt)
        model = b.finalize("cpu", precision=precision, domain=(-span, -span, span, span))
        sim = wg.Simulator(model, dt=dt, skin=0.5 * (r1 + r2), neighbor_capacity=4, graph=False)
        return run_batch(sim, int(math.ceil(3.0 * t_c / dt)) + 6, np.array([e_el]), np.array([e_el]), kn, False,
                         head_on=(0, 1))

    return est, run, {"overlap_per_radius": q}


def _tool(name):
    import sys

    sys.path.insert(0, str(ROOT / "tools"))
    return __import__(name)


def paper_pile(precision, vibrated=False):
    """The settled paper pile (module docstring) at dt = s x the scene's estimate: conservative and slumping
    (strict: the largest |E(t) - E(0)| over 20 samples within 1 % of the kinetic energy at the end, loose:
    within half of it), or (``vibrated``) with the paper's materials vibrating at Gamma = 14 for 5 periods
    (loose only: finite, and no grain farther than one diameter from where the float64 run at the scene's
    dt = 1e-4 puts it)."""
    wp_tool = _tool("work_precision")
    est = critical_time_step(load_scene(ROOT / "scenes" / "hopper_paper.toml")).dt_crit
    if vibrated:
        reference = wp_tool.hopper_run(1e-4, "float64", "cpu")[0]

        def run(dt):
            x = wp_tool.hopper_run(dt, precision, "cpu")[0]
            moved = float(np.linalg.norm(x - reference, axis=1).max()) if np.isfinite(x).all() else math.inf
            return {"growth": [None], "deepest": [moved if math.isfinite(moved) else None],
                    "loose": [bool(moved < 1.0)], "strict": None}

        return est, run, {}

    def run(dt):
        worst, ke, _ = wp_tool.energy_run(dt, precision, "cpu")
        growth = float(worst / ke) if math.isfinite(worst) and math.isfinite(ke) and ke > 0 else math.inf
        ok = math.isfinite(growth)
        return {"growth": [growth if ok else None], "deepest": [None], "loose": [bool(ok and growth <= LOOSE)],
                "strict": [bool(ok and growth <= STRICT)]}

    return est, run, {}


def families(quick):
    kns = [2e5] if quick else [2e3, 2e5, 2e9]
    speeds = [1.0, 100.0] if quick else [0.1, 1.0, 10.0, 100.0]
    gammas = [0.0, 500.0] if quick else [0.0, 500.0, 5e4]
    out = {"collision": [], "wall_line": [], "squeezed": [], "column": [], "deep_overlap": [], "paper_pile": []}
    for kn, g, mu, v, ratio in itertools.product(kns, gammas, [0.0, 10.0], speeds, [1.0] if quick else [1.0, 5.0]):
        out["collision"].append(dict(kn=kn, gamma_n=g, mu=mu, v=v, ratio=ratio, precision="float64"))
    if not quick:  # float32 and mixed on the paper's stiffness
        for p, g, mu, v, ratio in itertools.product(["float32", "mixed"], gammas, [0.0, 10.0], speeds, [1.0, 5.0]):
            out["collision"].append(dict(kn=2e5, gamma_n=g, mu=mu, v=v, ratio=ratio, precision=p))
    for g, v, radius in itertools.product([0.0, 500.0], [1.0, 28.6] if quick else [0.3, 1.0, 10.0, 28.6],
                                          [0.5, 0.6]):
        out["wall_line"].append(dict(kn=2e5, gamma_n=g, v=v, radius=radius, precision="float64"))
    for g, v, mass in itertools.product([0.0, 500.0], [1.0] if quick else [0.1, 1.0, 10.0], [1.0, 10.0, 100.0]):
        out["squeezed"].append(dict(kn=2e5, gamma_n=g, v=v, mass=mass, precision="float64"))
    for g, n, mass in itertools.product([0.0, 500.0], [2] if quick else [2, 3, 6], [1.0, 10.0, 100.0]):
        out["column"].append(dict(kn=2e5, gamma_n=g, n=n, mass=mass, precision="float64"))
    for kn, g, ratio, q in itertools.product(kns, gammas, [1.0, 5.0], [0.3, 0.5] if quick else [0.2, 0.35, 0.5, 0.65]):
        out["deep_overlap"].append(dict(kn=kn, gamma_n=g, ratio=ratio, q=q, precision="float64"))
    out["paper_pile"] += [dict(precision="float64"), dict(precision="float64", vibrated=True)]
    return out


MAKERS = {"collision": collision, "wall_line": wall_line, "squeezed": squeezed, "column": column,
          "deep_overlap": deep_overlap, "paper_pile": paper_pile}


def compact(row):
    """A row as stored: growth and deepest overlap to 3 digits, the pass flags of the variants as a string of
    0 and 1 (the record holds ~15000 rows)."""
    r3 = lambda q: None if q is None else float(f"{q:.3g}")  # noqa: E731
    out = {"s": row["s"], "growth": [r3(g) for g in row["growth"]], "deepest": [r3(d) for d in row["deepest"]]}
    for key in ("loose", "strict"):
        out[key] = (row[key] if isinstance(row[key], str) or row[key] is None
                    else "".join("1" if f else "0" for f in row[key]))
    return out


def passes(row, key):
    """Whether every variant of a row passes by ``key``, stored (a 0/1 string) or fresh (a list of bools)."""
    flags = row[key]
    return all(f == "1" for f in flags) if isinstance(flags, str) else all(flags)


def boundary(rows, key):
    """Largest s with every variant passing there and below; the s above it that pass again."""
    best, broken, again = None, False, []
    for row in rows:
        ok = passes(row, key)
        if ok and not broken:
            best = row["s"]
        elif ok:
            again.append(row["s"])
        else:
            broken = True
    return best, again


def valid_boundaries(rec, family=None):
    """The loose and the strict boundaries (lists of s; a case with none counts as 0) of the record's valid cases
    (of ``family``, or all); the strict list only over cases with a strict criterion (frictionless)."""
    cases = [c for c in rec["cases"] if c["valid"] and family in (None, c["family"])]
    loose = [c["boundary_loose"] or 0.0 for c in cases]
    strict = [c["boundary_strict"] or 0.0 for c in cases if c["rows"][0]["strict"] is not None]
    return loose, strict


def smallest_boundaries(rec):
    """(loose, strict): the smallest boundary of any valid case of the record by each criterion, the stable
    fractions of the estimate that warpgran.timestep states as LOOSE_FACTOR and STRICT_FACTOR."""
    loose, strict = valid_boundaries(rec)
    return min(loose), min(strict)


MERGED_AGREE = ("factors", "variants", "criteria")
"""What every part of a merged run must share: the merged record states them once."""


def merge(parts, names):
    """One record of the part records ``parts`` (read from the files ``names``); parts measured with other factors,
    variants or criteria are refused in one line."""
    for part, name in zip(parts[1:], names[1:]):
        for key in MERGED_AGREE:
            if part.get(key) != parts[0].get(key):
                raise SystemExit(f"stability_map --merge: {name} has other {key} than {names[0]} "
                                 f"({part.get(key)!r} against {parts[0].get(key)!r}); merge parts of one run")
    return dict(parts[0], seconds=sum(p["seconds"] for p in parts), parts=len(parts),
                cases=[dict(c, rows=[compact(r) for r in c["rows"]]) for p in parts for c in p["cases"]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a coarse grid (for a first look)")
    ap.add_argument("--families", nargs="+", choices=list(MAKERS), default=list(MAKERS))
    ap.add_argument("--factors", nargs="+", type=float, default=FACTORS)
    ap.add_argument("--part", nargs=2, type=int, metavar=("K", "N"), help="run only cases K, K + N, K + 2N, ...")
    ap.add_argument("--merge", nargs="+", metavar="JSON", help="merge the records of parts into --out")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "stability_map.json"))
    args = ap.parse_args()
    if args.merge:
        rec = merge([json.loads(Path(f).read_text()) for f in args.merge], args.merge)
        write_whole(args.out, json.dumps(rec, separators=(",", ":")))
        summarize(rec)
        return
    wp.config.quiet = True
    t0 = time.perf_counter()
    cases = []
    todo = [(fam, params) for fam, plist in families(args.quick).items() if fam in args.families for params in plist]
    if args.part:
        todo = todo[args.part[0]::args.part[1]]
    for k, (fam, params) in enumerate(todo):
        est, run, info = MAKERS[fam](**params)
        rows = []
        # the scene's estimate is far from the pile's boundary (docs/accuracy.md): follow it up to 10 x
        factors = args.factors + ([2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0] if fam == "paper_pile" else [])
        for s in factors:
            res = run(s * est)
            rows.append({"s": s, **res})
            if len(rows) >= 3 and not any(any(r["loose"]) for r in rows[-3:]):
                break  # three steps where every variant blew up: the rest are unstable too (recorded as such)
        loose, loose_again = boundary(rows, "loose")
        strict, strict_again = boundary(rows, "strict") if rows[0]["strict"] is not None else (None, [])
        valid = info.get("delta_max_per_radius", 0.0) < 1.0
        cases.append({"family": fam, **params, "estimate": est, **info, "valid": bool(valid),
                      "boundary_loose": loose, "boundary_strict": strict, "stable_above_loose": loose_again,
                      "stable_above_strict": strict_again, "last_s": rows[-1]["s"], "rows": [compact(r) for r in rows]})
        print(f"[{time.perf_counter() - t0:6.0f} s] {k + 1}/{len(todo)} {fam} {params}: estimate {est:.3g}, "
              f"boundary loose {loose}, strict {strict}", flush=True)
    rec = {"date": datetime.date.today().isoformat(), "device": "CPU (1 thread)", "factors": args.factors,
           "variants": VARIANTS, "criteria": {"strict": STRICT, "loose": LOOSE},
           "seconds": time.perf_counter() - t0, "cases": cases}
    write_whole(args.out, json.dumps(rec, separators=(",", ":")))
    summarize(rec)


def summarize(rec):
    cases = [c for c in rec["cases"] if c["valid"]]
    print(f"{len(rec['cases'])} cases in {rec['seconds']:.0f} s ({len(rec['cases']) - len(cases)} left out)")
    for fam in MAKERS:
        sub = [c for c in cases if c["family"] == fam]
        if not sub:
            continue
        lo, st = valid_boundaries(rec, fam)
        strict = f"strict min {min(st):.2f} median {float(np.median(st)):.2f} ({len(st)} cases)" if st else "no strict"
        print(f"  {fam:13s} {len(sub):4d} cases: boundary / estimate, loose min {min(lo):.2f} median "
              f"{float(np.median(lo)):.2f}; {strict}")


if __name__ == "__main__":
    main()
