"""Physics of the contact law and integrator against analytic results and a high-accuracy ODE solution."""

import math

import numpy as np
import pytest

import warpgran as wg
from warpgran._reference import contact_ode

KN, GN = 2.0e5, 500.0
# SPEC §2: COR / contact time of the two-body normal contact ODE (m_eff, R_eff)
SPEC_TABLE = {
    "d1-d1": ((0.5, 0.25), {0.01: (0.927561, 6.174e-2), 0.1: (0.888056, 3.914e-2), 1: (0.829355, 2.490e-2),
                            10: (0.745073, 1.592e-2)}),
    "d1.2-d1": ((0.633431, 0.272727), {0.01: (0.915685, 6.679e-2), 0.1: (0.870239, 4.238e-2),
                                       1: (0.803406, 2.700e-2), 10: (0.708910, 1.732e-2)}),
    "d1-wall": ((1.0, 0.5), {0.01: (0.877838, 7.136e-2), 0.1: (0.814434, 4.542e-2), 1: (0.724198, 2.910e-2),
                             10: (0.602561, 1.885e-2)}),
}


def two_body(kind, v, dt, precision="float64", gamma_n=GN, mu=0.5):
    """Head-on collision at relative speed v; returns (COR, contact duration measured in steps)."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=gamma_n, gamma_t=0.0, mu=mu))
    b = wg.ModelBuilder(materials=mats, gravity=(0.0, 0.0))
    gap = 2.5 * v * dt
    if kind == "d1-wall":
        b.add_grain(x=0.0, y=0.5 + gap, radius=0.5, mass=1.0, vy=-v)
        b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
    else:
        r1, m1 = (0.6, 1.728) if kind == "d1.2-d1" else (0.5, 1.0)
        b.add_grain(x=-r1 - gap / 2, y=0.0, radius=r1, mass=m1, vx=v * 1.0 / (1.0 + m1))
        b.add_grain(x=0.5 + gap / 2, y=0.0, radius=0.5, mass=1.0, vx=-v * m1 / (1.0 + m1))
    model = b.finalize("cpu", precision=precision, domain=(-3.0, -3.0, 3.0, 3.0))
    sim = wg.Simulator(model, dt=dt, skin=0.05)
    touching = []
    steps = 0
    while True:
        sim.run(1)
        steps += 1
        x = sim.state.x.numpy().astype(np.float64)
        if kind == "d1-wall":
            t = x[0, 1] < 0.5
        else:
            t = np.linalg.norm(x[0] - x[1]) < model.grain_radius_np.sum()
        touching.append(t)
        if any(touching) and not t and steps > touching.index(True) + 5:
            break
    sim.run(2)
    v_now = sim.state.v.numpy().astype(np.float64)
    rel = v_now[0, 1] if kind == "d1-wall" else v_now[1, 0] - v_now[0, 0]
    return rel / v, sum(touching) * dt


@pytest.mark.parametrize("kind", list(SPEC_TABLE))
def test_ode_reference_reproduces_spec_table(kind):
    (m_eff, r_eff), rows = SPEC_TABLE[kind]
    for v, (cor, tc) in rows.items():
        e, t = contact_ode(m_eff, r_eff, v)
        assert e == pytest.approx(cor, abs=2e-6)
        assert t == pytest.approx(tc, rel=1e-3)


@pytest.mark.parametrize("kind", list(SPEC_TABLE))
@pytest.mark.parametrize("v", [0.01, 0.1, 1.0, 10.0])
def test_restitution_and_contact_time_against_ode(kind, v):
    """Velocity Verlet at dt = 1e-4 against the ODE. The COR error is first order in dt / t_c (contact start
    and end fall inside a step, where the sqrt(delta)-weighted damping is not smooth): measured 0.03-0.12
    dt / t_c over dt = 5e-5 .. 2e-4 (LAMMPS gives the same numbers, tests/test_lammps.py), so the bound is
    0.15 dt / t_c (2.4e-4 at v = 0.01, 8e-4 for a grain-wall impact at v = 10). The contact duration is
    counted in whole steps: within 2 steps."""
    (m_eff, r_eff), _ = SPEC_TABLE[kind]
    dt = 1e-4
    e_ode, t_ode = contact_ode(m_eff, r_eff, v)
    e, tc = two_body(kind, v, dt)
    assert e == pytest.approx(e_ode, rel=0.15 * dt / t_ode)
    assert abs(tc - t_ode) <= 2 * dt


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_restitution_error_shrinks_with_dt(precision):
    """At v = 1 (d1-d1) the COR error falls as dt falls: dt = 1e-3 within 0.5 % (SPEC §2), 1e-4 closer."""
    e_ode, _ = contact_ode(0.5, 0.25, 1.0)
    err = [abs(two_body("d1-d1", 1.0, dt, precision)[0] - e_ode) / e_ode for dt in (1e-3, 1e-4)]
    assert err[0] < 5e-3
    assert err[1] < err[0] / 3


def test_undamped_collision_conserves_energy():
    """gamma_n = 0, mu = 0: the speed after the collision equals the speed before within a bound that
    shrinks with dt (leapfrog is symplectic; the residual comes from contact start/end inside a step)."""
    errs = []
    for dt in (4e-4, 2e-4, 1e-4):
        e, _ = two_body("d1-d1", 1.0, dt, gamma_n=0.0, mu=0.0)
        errs.append(abs(1.0 - e * e))
    assert errs[-1] < 1e-5
    assert errs[0] > errs[1] > errs[2]


def incline_run(theta_deg, mu, steps=20000, dt=1e-4, v0=0.0):
    """A d = 1 sphere on a flat plane tilted by theta (normal (-sin, cos)), gravity (0, -1). Returns times,
    distance along the incline and the spin."""
    th = math.radians(theta_deg)
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=0.0, mu=mu))
    b = wg.ModelBuilder(materials=mats, gravity=(0.0, -1.0))
    nrm = np.array([-math.sin(th), math.cos(th)])
    tangent = np.array([-math.cos(th), -math.sin(th)])  # downhill
    rest = 0.5 - (1.0 * math.cos(th) / (math.sqrt(0.5) * KN)) ** (2 / 3)
    start = nrm * rest
    b.add_grain(x=start[0], y=start[1], radius=0.5, mass=1.0, vx=v0 * tangent[0], vy=v0 * tangent[1])
    b.add_plane(point=(0.0, 0.0), normal=tuple(nrm))
    model = b.finalize("cpu", precision="float64", domain=(-40.0, -40.0, 40.0, 40.0))
    sim = wg.Simulator(model, dt=dt, skin=0.1)
    ts, s, w, vs = [], [], [], []
    for _ in range(steps // 100):
        sim.run(100)
        ts.append(sim.time)
        x = sim.state.x.numpy()[0]
        s.append(float((x - start) @ tangent))
        vs.append(float(sim.state.v.numpy()[0] @ tangent))
        w.append(float(sim.state.omega.numpy()[0]))
    return np.array(ts), np.array(s), np.array(vs), np.array(w)


@pytest.mark.parametrize("theta,mu,rolls", [(20.0, 0.5, True), (45.0, 0.5, True), (70.0, 0.5, False),
                                             (15.0, 0.05, False)])
def test_sphere_on_incline_rolls_or_slides(theta, mu, rolls):
    """Rolls without slip (a = 5/7 g sin theta) for tan theta < 3.5 mu, slides (a = g (sin - mu cos)) above.
    The acceleration is the quadratic fit of the distance over t in [0.3, 2] (the spring of the tangential
    history rings at ~1 % of the speed with gamma_t = 0; the fit averages it)."""
    th = math.radians(theta)
    assert (math.tan(th) < 3.5 * mu) == rolls
    t, s, v, w = incline_run(theta, mu)
    keep = t > 0.3
    acc = 2.0 * np.polyfit(t[keep], s[keep], 2)[0]
    expected = 5.0 / 7.0 * math.sin(th) if rolls else math.sin(th) - mu * math.cos(th)
    assert acc == pytest.approx(expected, rel=3e-3)
    slip = abs(abs(v[-1]) - abs(w[-1]) * 0.5)  # |v| - |omega| R: zero when rolling without slip
    if rolls:
        assert slip < 1e-2 * abs(v[-1])
    else:
        assert slip > 0.1 * abs(v[-1])


def test_sliding_sphere_ends_rolling_at_five_sevenths():
    """A sphere launched sliding (omega = 0) on a flat plane ends rolling at 5/7 of its initial speed
    (time average over t in [1, 3], after the friction phase of 2 v0 / (7 mu g) = 0.57)."""
    t, s, v, w = incline_run(0.0, 0.5, steps=30000, v0=1.0)
    late = t > 1.0
    assert v[late].mean() == pytest.approx(5.0 / 7.0, rel=1e-3)
    assert (np.abs(w[late]) * 0.5).mean() == pytest.approx(5.0 / 7.0, rel=2e-3)


@pytest.mark.slow
def test_packing_settles_inside_the_walls(precision):
    """60 grains dropped into a 6-wide box (two side planes, a floor of wall particles) come to rest inside."""
    rng = np.random.default_rng(3)
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.paper_grain_contact())
    b = wg.ModelBuilder(materials=mats)
    k = np.arange(60)
    pos = np.stack([0.7 + 1.3 * (k % 4), 1.2 + 1.3 * (k // 4)], 1) + rng.uniform(-0.05, 0.05, (60, 2))
    rad = rng.choice([0.5, 0.6], 60)
    b.add_grains(world=0, positions=pos, radii=rad)
    xs = np.arange(0.0, 6.01, 0.25)
    b.add_wall_particles(world=0, positions=np.stack([xs, np.zeros_like(xs)], 1), radii=0.5)
    b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0))
    b.add_plane(point=(6.0, 0.0), normal=(-1.0, 0.0))
    model = b.finalize("cpu", precision=precision, domain=(0.0, -1.0, 6.0, 22.0))
    sim = wg.Simulator(model, dt=1e-4, skin=0.1)
    sim.run(120000)
    x = sim.state.x.numpy()
    v = sim.state.v.numpy()
    ke = 0.5 * float((model.grain_mass_np[:, None] * v.astype(np.float64) ** 2).sum())
    assert ke / 60 < 1e-3  # four orders below the drop energy m g h ~ 10 per grain
    assert (x[:, 0] > rad - 0.01).all() and (x[:, 0] < 6.0 - rad + 0.01).all()
    assert (x[:, 1] > 0.5).all()
    assert x[:, 1].max() < 20.0


@pytest.mark.parametrize("precision", ["float32", "float64", "mixed"])
def test_slow_drift_high_in_the_hopper(precision):
    """A free grain at height 100 drifting at 5e-3 (a slow grain of a settling pile, docs/accuracy.md) moves by
    v t. Its increment per step, v dt = 5e-7, is under half a float32 ulp of y (3.8e-6): float32 positions do not
    move at all, which is why the scenes do not run in float32; float64 and mixed (float64 positions) keep it."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.paper_grain_contact())
    b = wg.ModelBuilder(materials=mats, gravity=(0.0, 0.0))
    b.add_grain(x=10.0, y=100.0, radius=0.5, vx=5e-3, vy=-5e-3)
    model = b.finalize("cpu", precision=precision, domain=(0.0, 90.0, 20.0, 110.0))
    sim = wg.Simulator(model, dt=1e-4, skin=0.1)
    sim.run(2000)
    x = sim.state.x.numpy().astype(np.float64)[0]
    expected = np.array([10.0, 100.0]) + 5e-3 * np.array([1.0, -1.0]) * 2000 * 1e-4  # displacement 1e-3
    err = np.abs(x - expected).max()
    if precision == "float32":
        assert err > 5e-4  # stuck or moving in whole ulps: the limitation the other two precisions remove
    else:
        # float32 velocity (relative 6e-8) and a float32 dt = 1e-4 (relative 3e-8): about 1e-10 over the run
        assert err < 1e-9


def test_mixed_precision_tracks_float64_on_the_paper_packing():
    """The settled paper packing under vibration, 400 steps: mixed precision stays within 1e-6 of float64
    (measured 1.0e-7), where float32 positions depart by 7e-4 (their ulp at y ~ 100 is 7.6e-6 per step)."""
    from conftest import settled_hopper

    runs = {}
    for precision in ("float64", "mixed"):
        model = settled_hopper(precision=precision, amplitude=1.8e-2)
        sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32)
        sim.run(400)
        runs[precision] = sim.state.x.numpy().astype(np.float64)
        v = sim.state.v.numpy().astype(np.float64)
    assert np.abs(v).max() > 1e-2  # the vibration moved the grains
    assert np.abs(runs["mixed"] - runs["float64"]).max() < 1e-6
