"""The critical-step estimate (warpgran.timestep) against closed forms, exact eigenvalues and warpgran's own
integrator: the linear limit of the step, the Hertz overlaps, the Gershgorin network bound, and the
persistent loaded contact below and above its measured boundary (docs/accuracy.md, tools/stability_map.py)."""

import math

import numpy as np
import pytest

import warpgran as wg
from warpgran.materials import ContactParameters, MaterialTable
from warpgran.scene import load_scene
from warpgran.timestep import (LOOSE_FACTOR, STRICT_FACTOR, Contact, contact_step, critical_time_step,
                               disk_contacts, hertz_tangent, impact_overlap_of, linear_step_limit, load_overlap,
                               network_step, wall_line_contacts)

from pathlib import Path

SCENES = Path(__file__).parents[1] / "scenes"


def spectral_radius(omega2, c, h):
    """warpgran's step on x'' = -omega2 x - c x' (force at x(n) with v(n - 1/2)), state (x, v(n - 1/2))."""
    a = np.array([[1.0 - omega2 * h * h, h * (1.0 - c * h)], [-omega2 * h, 1.0 - c * h]])
    return float(np.abs(np.linalg.eigvals(a)).max())


@pytest.mark.parametrize("omega, c", [(1.0, 0.0), (64.0, 0.0), (64.0, 6.8), (10.0, 15.0), (64.0, 680.0),
                                      (1e-6, 3.0)])
def test_linear_limit_is_the_integrators_exact_one(omega, c):
    h = linear_step_limit(omega * omega, c)
    assert spectral_radius(omega * omega, c, 0.999 * h) <= 1.0 + 1e-12
    assert spectral_radius(omega * omega, c, 1.001 * h) > 1.0 + 1e-6
    if c == 0.0:
        assert h == pytest.approx(2.0 / omega)
    assert linear_step_limit(omega * omega, c, "second_order") == pytest.approx(linear_step_limit(omega * omega, 2 * c))


def test_the_scene_estimate_follows_the_contact_scheme():
    scene = load_scene(SCENES / "hopper_small.toml")
    second = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"contact_scheme": "second_order"})})
    a, b = critical_time_step(scene), critical_time_step(second)
    assert b.dt_crit < a.dt_crit  # the dashpot counts twice
    assert b.dt_crit == pytest.approx(linear_step_limit(b.omega**2, b.damping, "second_order"))


def _resting_grain(dt, gamma_n, kick, steps=3000):
    """A grain (d = 1, m = 1) resting on a floor under gravity, released at rest from its static overlap
    times (1 + kick): the Hertz contact linearised about its static overlap. Returns (largest |y - y_eq| /
    initial displacement, omega^2, c of the linearised contact)."""
    kn, r = 2e5, 0.5
    delta = load_overlap(kn, r, 1.0)
    k, b = hertz_tangent(kn, gamma_n, 1.0, r, delta)
    mats = MaterialTable(1)
    mats.set(0, 0, ContactParameters(kn=kn, kt=2 * kn / 7, gamma_n=gamma_n, gamma_t=0.0, mu=0.0))
    builder = wg.ModelBuilder(materials=mats, world_count=1)
    y0 = r - delta * (1.0 + kick)
    builder.add_grains(world=0, positions=[[0.0, y0]], radii=[r], masses=[1.0])
    builder.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
    model = builder.finalize("cpu", precision="float64", domain=(-2.0, -2.0, 2.0, 4.0))
    sim = wg.Simulator(model, dt=dt, skin=0.1, neighbor_capacity=2)
    worst = 0.0
    for _ in range(steps // 50):
        sim.run(50)
        y = float(sim.state.x.numpy()[0, 1])
        worst = max(worst, abs(y - (r - delta)) if math.isfinite(y) else math.inf)
    return worst / (delta * kick), k, b


@pytest.mark.parametrize("gamma_n", [0.0, 500.0, 5e4])
def test_linear_limit_on_warpgrans_step(gamma_n):
    """The engine's own step on a Hertz contact perturbed by 1e-3 of its static overlap (linear to 1e-3):
    bounded just below the closed-form limit (the leapfrog's amplitude ratio there is about 5), growing just
    above it (slowly where overdamped: |eigenvalue| - 1 ~ 1e-3 per step there) until the nonlinearity of the contact (at
    ~1000x, where it opens) takes over."""
    _, k, b = _resting_grain(1e-4, gamma_n, 1e-3, steps=50)
    limit = linear_step_limit(k, b)
    below, _, _ = _resting_grain(0.98 * limit, gamma_n, 1e-3)
    above, _, _ = _resting_grain(1.02 * limit, gamma_n, 1e-3)
    assert below < 20.0
    assert above > 10.0 * max(below, 1.0)


def test_hertz_overlaps_are_the_closed_forms():
    # SPEC §2: a d = 1 grain resting on a flat wall overlaps it by (m g / (sqrt(R) kn))^(2/3) = 3.684e-4
    assert load_overlap(2e5, 0.5, 1.0) == pytest.approx(3.684e-4, rel=1e-3)
    # energy balance of the elastic impact: (1/2) m* v^2 = (2/5) kn sqrt(R*) delta^(5/2)
    d = impact_overlap_of(2e5, 0.5, 0.25, 3.0)
    assert 0.4 * 2e5 * math.sqrt(0.25) * d**2.5 == pytest.approx(0.5 * 0.5 * 9.0, rel=1e-12)
    assert disk_contacts(0.5, 0.5) == 6 and disk_contacts(0.6, 0.5) == 6 and disk_contacts(0.5, 0.6) == 5
    # a grain pressed 0.2 into a line of wall particles 0.25 apart: chord sqrt(1 - 0.8^2) = 0.6, a window of
    # 1.2 holds at most 5 centres, 6 when the foot is off-centre; resting, it can touch the 2 it sits between
    assert wall_line_contacts(0.5, 0.5, 0.25, 0.2) == 6
    assert wall_line_contacts(0.5, 0.5, 0.25, 1e-6) == 2


def test_network_bound_is_exact_for_one_equal_pair_and_never_below_the_eigenvalue():
    kn, g = 2e5, 500.0
    d = impact_overlap_of(kn, 0.5, 0.25, 2.0)
    pair = network_step([(1.0, [Contact(kn, g, 0.5, 0.25, d, 1.0)])])
    assert pair[0] == pytest.approx(contact_step(kn, g, 0.5, 0.25, 2.0)[0], rel=1e-12)
    rng = np.random.default_rng(7)
    for _ in range(50):  # random chains and trees of springs with random masses and a wall at grain 0
        n = int(rng.integers(2, 8))
        m = rng.uniform(0.5, 100.0, n)
        kmat = np.zeros((n, n))
        rows = {i: [] for i in range(n)}
        for i in range(1, n):
            j = int(rng.integers(0, i))
            delta = rng.uniform(1e-4, 0.05)
            k, _ = hertz_tangent(kn, 0.0, 1.0, 0.25, delta)
            kmat[i, i] += k
            kmat[j, j] += k
            kmat[i, j] -= k
            kmat[j, i] -= k
            rows[i].append(Contact(kn, 0.0, 1.0, 0.25, delta, m[j]))
            rows[j].append(Contact(kn, 0.0, 1.0, 0.25, delta, m[i]))
        delta = rng.uniform(1e-4, 0.05)
        k, _ = hertz_tangent(kn, 0.0, 1.0, 0.5, delta)
        kmat[0, 0] += k
        rows[0].append(Contact(kn, 0.0, 1.0, 0.5, delta))
        exact = float(np.linalg.eigvals(np.diag(1.0 / m) @ kmat).real.max())
        bound = network_step([(m[i], rows[i]) for i in range(n)])[1]
        assert bound >= exact * (1.0 - 1e-12)


def test_scene_estimate_counts_loads_and_many_contacts():
    scene = load_scene(SCENES / "hopper_paper.toml")
    crit = critical_time_step(scene)
    assert crit.dt_crit < crit.impact_dt  # the loads and the extra contacts only make it smaller
    assert crit.contacts == 6 and crit.load == pytest.approx(400.0 / 1.2 * 1.2**3)
    # the worst: a large grain landing on the wall line at the scene's top speed, touching up to 7 particles
    assert crit.pair == "grain-wall particle R = 0.6"
    m, r_eff = 1.2**3, 0.6 * 0.5 / 1.1
    assert crit.delta_max == pytest.approx(impact_overlap_of(2e5, m, r_eff, crit.v_max))
    count = wall_line_contacts(0.6, 0.5, 0.25, crit.delta_max)
    assert count == 7
    assert crit.impact_dt == pytest.approx(network_step([(m, [Contact(2e5, 500.0, m, r_eff, crit.delta_max, math.inf,
                                                                      count)])])[0])


def _column(dt, steps=4000):
    """A grain of mass 100 resting on one of mass 1 on a floor, gravity on, no damping: released at rest
    with both contacts just touching (suddenly loaded). Returns (energy growth / oscillation energy)."""
    kn, r = 2e5, 0.5
    mats = MaterialTable(1)
    mats.set(0, 0, ContactParameters(kn=kn, kt=2 * kn / 7, gamma_n=0.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=1)
    b.add_grains(world=0, positions=[[0.0, r], [0.0, 3 * r]], radii=[r, r], masses=[1.0, 100.0])
    b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
    model = b.finalize("cpu", precision="float64", domain=(-4.0, -2.0, 4.0, 6.0))
    sim = wg.Simulator(model, dt=dt, skin=0.25, neighbor_capacity=4, graph=False)
    m = np.array([1.0, 100.0])

    def energy():
        snap = wg.integrate.full_step(model, sim.state, dt)
        y, v = snap["x"][:, 1], snap["v"]
        e = 0.5 * (m * (v * v).sum(axis=1)).sum() + (m * y).sum()
        e += 0.4 * kn * math.sqrt(r) * max(r - y[0], 0.0) ** 2.5
        return e + 0.4 * kn * math.sqrt(0.5 * r) * max(2 * r - (y[1] - y[0]), 0.0) ** 2.5

    d_floor, d_pair = load_overlap(kn, r, 101.0), load_overlap(kn, 0.5 * r, 100.0)
    e_eq = (r - d_floor) + 100.0 * (3 * r - d_floor - d_pair)
    e_eq += 0.4 * kn * (math.sqrt(r) * d_floor**2.5 + math.sqrt(0.5 * r) * d_pair**2.5)
    e0 = 1.0 * r + 100.0 * 3 * r
    worst = 0.0
    for _ in range(steps):
        sim.run(1)
        e = energy()
        worst = max(worst, e - e0 if math.isfinite(e) else math.inf)
        if not math.isfinite(worst):
            break
    return worst / (e0 - e_eq), model


def _column_estimate():
    kn, r = 2e5, 0.5
    d_floor, d_pair = load_overlap(kn, r, 101.0), load_overlap(kn, 0.5 * r, 100.0)
    light = [Contact(kn, 0.0, 1.0, r, d_floor), Contact(kn, 0.0, 100.0 / 101.0, 0.5 * r, d_pair, 100.0)]
    heavy = [Contact(kn, 0.0, 100.0 / 101.0, 0.5 * r, d_pair, 1.0)]
    return network_step([(1.0, light), (100.0, heavy)])[0]


def test_loaded_contact_below_and_above_the_stated_boundary():
    """The heavy-on-light column: stable by the strict criterion at the safe fraction of the estimate that
    `warpgran check` uses, and blown up (energy growth beyond the oscillation energy) at 1.25 x the estimate,
    above every measured boundary of this case."""
    est = _column_estimate()
    growth, _ = _column(STRICT_FACTOR * est)
    assert growth <= 0.01
    growth, _ = _column(LOOSE_FACTOR * est, steps=2000)  # stable (loose) at the stated stable fraction
    assert growth <= 0.5
    growth, _ = _column(1.25 * est, steps=1000)
    assert growth > 1.0


def _map_tool():
    import importlib.util

    spec = importlib.util.spec_from_file_location("stability_map",
                                                  Path(__file__).parents[1] / "tools" / "stability_map.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    return tool


MAP = Path(__file__).parents[1] / "docs" / "benchmarks" / "stability_map.json"


def _recorded(family, **params):
    import json

    for case in json.loads(MAP.read_text())["cases"]:
        if case["family"] == family and all(case[k] == v for k, v in params.items()):
            return case
    raise LookupError(f"no {family} case {params} in {MAP}")


@pytest.mark.parametrize("family, params", [
    ("collision", dict(kn=2e5, gamma_n=500.0, mu=0.0, v=1.0, ratio=1.0, precision="float64")),
    ("collision", dict(kn=2e9, gamma_n=0.0, mu=0.0, v=0.1, ratio=5.0, precision="float64")),
    ("wall_line", dict(kn=2e5, gamma_n=0.0, v=1.0, radius=0.5, precision="float64")),
    ("column", dict(kn=2e5, gamma_n=0.0, n=2, mass=100.0, precision="float64")),
])
def test_the_stability_maps_record_reproduces(family, params):
    """A few cases of docs/benchmarks/stability_map.json rerun with tools/stability_map.py: the same
    estimate, every variant passing (loose) at the recorded boundary, some failing at the next s."""
    tool = _map_tool()
    case = _recorded(family, **params)
    est, run, _ = tool.MAKERS[family](**params)
    assert est == pytest.approx(case["estimate"], rel=1e-12)
    s = case["boundary_loose"]
    assert all(run(s * est)["loose"])
    following = [r["s"] for r in case["rows"] if r["s"] > s][0]
    assert not all(run(following * est)["loose"])


def test_the_stated_stable_fractions_are_the_stability_maps_record():
    """LOOSE_FACTOR and STRICT_FACTOR are hand-copied into warpgran.timestep from the record; derived here from it
    as tools/stability_map.py derives them (the smallest boundary of any valid case by each criterion)."""
    import json

    rec = json.loads(MAP.read_text())
    assert _map_tool().smallest_boundaries(rec) == (LOOSE_FACTOR, STRICT_FACTOR)
    assert len(rec["cases"]) == 366 and sum(c["valid"] for c in rec["cases"]) == 352  # the count timestep.py states


@pytest.mark.parametrize("key, value", [("factors", [0.05, 0.1]), ("variants", 8), ("criteria", {"strict": 0.02})])
def test_the_stability_map_merges_only_parts_of_one_run(tmp_path, key, value):
    """--merge states one part's factors, variants and criteria for all: parts that differ are refused in one line."""
    import json
    import subprocess
    import sys

    part = {"date": "2026-12-17", "device": "CPU (1 thread)", "factors": [0.05], "variants": 16,
            "criteria": {"strict": 0.01, "loose": 0.5}, "seconds": 1.0, "cases": []}
    tool = _map_tool()
    merged = tool.merge([part, dict(part, seconds=2.0)], ["a.json", "b.json"])
    assert merged["seconds"] == 3.0 and merged["parts"] == 2 and merged["factors"] == [0.05]
    a, b, out = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "m.json"
    a.write_text(json.dumps(part))
    b.write_text(json.dumps(dict(part, **{key: value})))
    root = Path(__file__).parents[1]
    proc = subprocess.run([sys.executable, str(root / "tools" / "stability_map.py"), "--merge", str(a), str(b),
                           "--out", str(out)], capture_output=True, text=True, cwd=root)
    assert proc.returncode == 1 and not out.exists()
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith(f"stability_map --merge: {b} has other {key} than {a}")
