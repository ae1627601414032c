"""The contact scheme (warpgran.model.ContactScheme): LAMMPS's (the default, bitwise LAMMPS: the fixture tests
in test_lammps.py pin it) and the second-order one, which places each velocity term of the contact law at its
time: the dashpots at full-step estimates, the shear-history increment at midpoint velocities over the time in
contact. Its convergence on two-body collisions against the ODE and a fine-dt run, its wiring on both force paths
(each velocity read where it belongs, the previous step's force where the kernels find it), the stability limits
of both schemes, and the scene key."""

import math

import numpy as np
import pytest

from conftest import random_pile
import warpgran as wg
from warpgran._reference import _hertz_history_3d, contact_ode
from warpgran.model import ContactScheme

KN, GN = 2.0e5, 500.0


# -- two-body head-on collision: the dashpots -------------------------------------------------------------------

def cor_over_phases(v, dt, scheme, phases=8, gamma_n=GN):
    """COR of the head-on d1-d1 collision at speed v, one world per touch phase: the grains start at the gap
    v dt (2 + phi), phi = (k + 1/2) / phases, so the contact begins at the fraction phi of a step."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=gamma_n, gamma_t=0.0, mu=0.5))
    b = wg.ModelBuilder(materials=mats, world_count=phases, gravity=(0.0, 0.0))
    for w in range(phases):
        gap = v * dt * (2.0 + (w + 0.5) / phases)
        b.add_grains(world=w, positions=[[-0.5 - gap / 2, 0.0], [0.5 + gap / 2, 0.0]], radii=0.5, masses=1.0,
                     velocities=[[0.5 * v, 0.0], [-0.5 * v, 0.0]])
    model = b.finalize("cpu", precision="float64", domain=(-3.0, -3.0, 3.0, 3.0), contact_scheme=scheme)
    steps = int(math.ceil(1.3 * contact_ode(0.5, 0.25, v, gamma_n=gamma_n)[1] / dt)) + 12
    sim = wg.Simulator(model, dt=dt, skin=0.05, graph_steps=2)
    sim.run(steps + steps % 2)
    vel = sim.state.v.numpy().reshape(phases, 2, 2)
    return (vel[:, 1, 0] - vel[:, 0, 0]) / v


def fitted_order(dts, errors):
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


DTS = [2.5e-5, 5e-5, 1e-4, 2e-4]


@pytest.mark.parametrize("v", [1.0, 10.0])
def test_second_order_cor_converges_at_second_order(v):
    """The phase-averaged COR error (the systematic part, what many collisions add up) is second order with the
    second-order scheme's dashpots and first order with LAMMPS's. What is left per phase (the rms over phases)
    is the midpoint rule meeting the sqrt(delta) onset of the damping force inside a step: order 1.5 in both
    schemes, averaging to zero over phases (measured: docs/accuracy.md)."""
    e_ode = contact_ode(0.5, 0.25, v)[0]
    err = {s: [] for s in ("lammps", "second_order")}
    rms = {s: [] for s in ("lammps", "second_order")}
    for scheme in err:
        for dt in DTS:
            rel = (cor_over_phases(v, dt, scheme) - e_ode) / e_ode
            err[scheme].append(abs(rel.mean()))
            rms[scheme].append(float(np.sqrt((rel**2).mean())))
    assert 1.8 < fitted_order(DTS, err["second_order"]) < 2.3, err
    assert 0.8 < fitted_order(DTS, err["lammps"]) < 1.2, err
    assert fitted_order(DTS, rms["second_order"]) > 1.35, rms
    # and smaller than LAMMPS's at every dt of the range
    assert all(a < b for a, b in zip(rms["second_order"], rms["lammps"])), rms


def test_no_dashpot_no_friction_compiles_lammps_scheme():
    """Without dashpots and friction the two schemes are the same arithmetic: the builder keeps LAMMPS's; a
    head-on collision without dashpots (no slip either) comes out bitwise the same in both."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=0.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, gravity=(0.0, 0.0))
    b.add_grains(world=0, positions=[[-0.5, 0.0], [0.5, 0.0]], radii=0.5)
    assert b.finalize("cpu", contact_scheme="second_order").features.contact_scheme is ContactScheme.LAMMPS
    np.testing.assert_array_equal(cor_over_phases(1.0, 1e-4, "second_order", gamma_n=0.0),
                                  cor_over_phases(1.0, 1e-4, "lammps", gamma_n=0.0))


# -- wiring: each velocity where the kernels read it, on both force paths ------------------------------------------

def expected_force(d, v_hist, w_hist, v_damp, w_damp, s_prev, radsum, r_i, r_j, m_eff, params, dt):
    """The force and torque term of one contact by the numpy twin of the LAMMPS law, with the history integrated
    over the slip of (v_hist, w_hist) for dt against the normal of the midpoint separation d - v_hist dt/2 and
    projected (LAMMPS order), and the dashpots fed (v_damp, w_damp) (the twin's own update is off: it sees the
    integrated history)."""
    d_mid = np.append(d - 0.5 * dt * np.asarray(v_hist), 0.0)
    d = np.append(d, 0.0)
    rsq = d @ d
    vr = np.append(v_hist, 0.0)
    wr = np.array([0.0, 0.0, w_hist]) / math.sqrt(d_mid @ d_mid)
    vtr = vr - d_mid * (vr @ d_mid) / (d_mid @ d_mid) + np.cross(d_mid, wr)
    shear = np.append(s_prev, 0.0) + vtr * dt
    shear -= d * (shear @ d) / rsq
    force, tor, _ = _hertz_history_3d(d, np.append(v_damp, 0.0), np.array([0.0, 0.0, w_damp]), radsum, r_i, r_j,
                                      m_eff, params, shear, dt, update=False)
    return force[:2], tor[2]


def pair_model(scheme, pair_list, gamma_t=300.0, wall=False):
    """Two grains in a sliding, spinning contact, or (``wall``) one grain on a vibrating wall particle; gravity
    on."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=gamma_t, mu=0.8))
    b = wg.ModelBuilder(materials=mats, gravity=(0.0, -1.0))
    if wall:
        b.add_grains(world=0, positions=[[0.3, 0.95]], radii=0.5, velocities=[[0.1, -0.05]], omega=[2.0])
        b.add_wall_particles(world=0, positions=[[0.0, 0.0]], radii=0.5, moving=True)
        b.set_vibration(amplitude=0.005, frequency=10.0)
    else:
        b.add_grains(world=0, positions=[[0.0, 0.0], [0.99, 0.1]], radii=[0.5, 0.6],
                     velocities=[[0.05, 0.2], [-0.1, 0.0]], omega=[3.0, -1.0])
    return b.finalize("cpu", precision="float64", domain=(-3.0, -3.0, 3.0, 3.0), pair_list=pair_list,
                      contact_scheme=scheme)


@pytest.mark.parametrize("pair_list", ["half", "full"])
@pytest.mark.parametrize("wall", [False, True], ids=["grains", "moving wall"])
def test_second_order_velocities_where_they_belong(pair_list, wall):
    """The force of step n (the contact persists) against the numpy twin of the law fed by hand: the dashpots
    see v(n - 1/2) + dt/2 f(n - 1)/m, omega(n - 1/2) + dt/2 tau(n - 1)/I of both grains (f(n - 1), tau(n - 1)
    read from state_in on the half list (CPU) and the full list (the CUDA path) alike, before anything
    overwrites them) and a wall particle's v(t_n); the history increment sees v(n - 1/2), omega(n - 1/2) and the
    wall's v(t_n) + dt/2 (2 pi f)^2 y(t_n), against the normal at the step's midpoint."""
    dt, n = 1e-4, 9
    model = pair_model("second_order", pair_list, wall=wall)
    sim = wg.Simulator(model, dt=dt, skin=0.1)
    sim.run(n)
    st = sim.state
    x, v, w = st.x.numpy(), st.v.numpy(), st.omega.numpy()
    f, tau = st.f.numpy(), st.torque.numpy()
    s_prev = sim.neighbors.contact_histories()[0][1]  # grain 0's history of the contact, from its side
    r, m = model.grain_radius_np, model.grain_mass_np
    v_d = v + 0.5 * dt * f / m[:, None]
    w_d = w + 0.5 * dt * tau / (0.4 * m * r**2)
    params = model.pair_params_np[0]
    if wall:
        om, amp = 2.0 * math.pi * 10.0, 0.005
        y, vy = amp * math.sin(om * n * dt), amp * om * math.cos(om * n * dt)
        rw = model.wall_radius_np[0]
        d = x[0] - (model.wall_position_np[0] + [0.0, y])
        force, tor = expected_force(d, v[0] - [0.0, vy + 0.5 * dt * om * om * y], r[0] * w[0],
                                    v_d[0] - [0.0, vy], r[0] * w_d[0], s_prev, r[0] + rw, r[0], rw, m[0], params, dt)
    else:
        force, tor = expected_force(x[0] - x[1], v[0] - v[1], r[0] * w[0] + r[1] * w[1], v_d[0] - v_d[1],
                                    r[0] * w_d[0] + r[1] * w_d[1], s_prev, r.sum(), r[0], r[1],
                                    m[0] * m[1] / (m[0] + m[1]), params, dt)
    sim.run(1)
    f_new, tau_new = sim.state.f.numpy(), sim.state.torque.numpy()
    np.testing.assert_allclose(f_new[0], force + m[0] * np.array([0.0, -1.0]), rtol=1e-11)
    np.testing.assert_allclose(tau_new, -r * tor, rtol=1e-11)
    # the check discriminates: LAMMPS's scheme gives another force and torque
    ref = wg.Simulator(pair_model("lammps", pair_list, wall=wall), dt=dt, skin=0.1)
    ref.run(n + 1)
    assert np.abs(ref.state.f.numpy()[0] - f_new[0]).max() > 1e-6 * np.abs(f_new[0]).max()
    assert abs(ref.state.torque.numpy()[0] - tau_new[0]) > 1e-6 * abs(tau_new[0])


# -- a new contact's first history increment ------------------------------------------------------------------

def oblique_impact(dt, scheme, *, plane, phases=8):
    """Elastic (gamma_n = gamma_t = 0), sticking (mu = 10) oblique impact, one world per touch phase: a grain
    at (0.5, -1) on a flat wall, or two grains at +-(0.25, -0.5) meeting off-centre (the normal turns during the
    contact). Each starts on its straight path the time dt (2 + phi) before a fixed touching configuration, so
    the impact is the same at every dt. Returns the first grain's velocity and spin after it (phases x 3)."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=0.0, gamma_t=0.0, mu=10.0))
    b = wg.ModelBuilder(materials=mats, world_count=phases, gravity=(0.0, 0.0))
    for w in range(phases):
        t0 = dt * (2.0 + (w + 0.5) / phases)
        if plane:
            b.add_grains(world=w, positions=[[-0.5 * t0, 0.5 + t0]], radii=0.5, velocities=[[0.5, -1.0]])
        else:  # touching at (0.3, sqrt(1 - 0.09)) and (0, 0)
            b.add_grains(world=w, positions=[[0.3 - 0.25 * t0, math.sqrt(0.91) + 0.5 * t0], [0.25 * t0, -0.5 * t0]],
                         radii=0.5, velocities=[[0.25, -0.5], [-0.25, 0.5]])
    if plane:
        b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
    model = b.finalize("cpu", precision="float64", domain=(-3.0, -3.0, 3.0, 3.0), contact_scheme=scheme)
    sim = wg.Simulator(model, dt=dt, skin=0.05, graph_steps=2)
    steps = int(0.06 / dt) + 12
    sim.run(steps + steps % 2)
    v, w = sim.state.v.numpy(), sim.state.omega.numpy()
    k = 1 if plane else 2
    return np.stack([v[0::k, 0], v[0::k, 1], w[0::k]], 1)


@pytest.mark.parametrize("plane", [True, False], ids=["plane", "grains"])
def test_new_contact_history_covers_the_time_in_contact(plane):
    """LAMMPS starts a new contact's history with a whole step of slip, though the contact began at a fraction
    of the step, and takes the slip against the normal at the step's end: the outcome of an oblique impact is
    first order in dt (6e-4 relative at dt = 5e-5). With the second-order scheme's first increment over
    delta / (closing speed) and the slip against the midpoint normal it is below 5e-7 up to dt = 2e-4 (measured:
    docs/accuracy.md); the reference is the second-order run at dt = 2.5e-6."""
    ref = oblique_impact(2.5e-6, "second_order", plane=plane).mean(axis=0)
    err = {}
    for scheme in ("lammps", "second_order"):
        err[scheme] = [np.abs(((oblique_impact(dt, scheme, plane=plane) - ref) / np.abs(ref)).mean(axis=0)).max()
                       for dt in (5e-5, 1e-4, 2e-4)]
    assert 0.8 < fitted_order([5e-5, 1e-4, 2e-4], err["lammps"]) < 1.2, err
    assert max(err["second_order"]) < 1e-2 * min(err["lammps"]), err


def batch(seed, scheme, pair_list):
    """A small random batch (as conftest.random_batch): bidisperse grains with velocities and spins, a line of
    moving wall particles, two side planes, gamma_t > 0."""
    rng = np.random.default_rng(seed)
    mats = wg.MaterialTable(2)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=300.0, mu=0.8))
    mats.set(0, 1, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=300.0, mu=0.4))
    mats.set(1, 1, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=2)
    for world in range(2):
        pos, rad = random_pile(rng, 12)
        b.add_grains(world=world, positions=pos, radii=rad,
                     velocities=rng.normal(0.0, 0.5, (12, 2)), omega=rng.normal(0.0, 2.0, 12))
        xs = np.arange(0.0, 6.01, 0.25)
        b.add_wall_particles(world=world, positions=np.stack([xs, np.full_like(xs, -0.02)], 1), radii=0.5,
                             material=1, moving=True)
    b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0), material=1)
    b.add_plane(point=(6.0, 0.0), normal=(-1.0, 0.0), material=1)
    b.set_vibration(amplitude=0.005, frequency=10.0)
    return b.finalize("cpu", precision="float64", domain=(0.0, -1.0, 6.0, 6.5), pair_list=pair_list,
                      contact_scheme=scheme)


@pytest.mark.parametrize("seed", [0, 1])
def test_second_order_half_and_full_lists_agree(seed):
    """The two force paths (CPU half list, CUDA-style full list) run the same second-order scheme: grains,
    moving wall particles, planes, friction and gamma_t, over 300 steps with rebuilds; they differ only in the
    order of the force sums (and LAMMPS's scheme gives another trajectory)."""
    runs = {}
    for key in (("second_order", "half"), ("second_order", "full"), ("lammps", "half")):
        sim = wg.Simulator(batch(seed, *key), dt=1e-4, skin=0.05)
        sim.run(300)
        runs[key] = sim.state.x.numpy()
    np.testing.assert_allclose(runs["second_order", "half"], runs["second_order", "full"], rtol=0, atol=1e-11)
    assert np.abs(runs["second_order", "half"] - runs["lammps", "half"]).max() > 1e-8


def test_only_the_second_order_model_compiles_it():
    from test_features import generated_source

    from warpgran.integrate import make_step_kernel

    default, second = pair_model("lammps", "full", wall=True), pair_model("second_order", "full", wall=True)
    assert default.features.contact_scheme is ContactScheme.LAMMPS
    assert second.features.contact_scheme is ContactScheme.SECOND_ORDER
    for line in ("dv_i = f_prev[i]", "vy_h = s_t(wp.float64(motion[1])", "dt_h = (radsum - r_ij) / closing"):
        assert line not in generated_source(make_step_kernel(default.features))
        assert line in generated_source(make_step_kernel(second.features))


# -- linear stability ------------------------------------------------------------------------------------------

def amplification(dt, w, c, scheme):
    """One step of the scheme on x'' = -w^2 x - c x' as a matrix: LAMMPS on (x(n), v(n - 1/2)), with
    a(n) = -w^2 x(n) - c v(n - 1/2); second order on (x(n), v(n - 1/2), a(n - 1)), with a(n) = -w^2 x(n) -
    c (v(n - 1/2) + dt/2 a(n - 1)); then v(n + 1/2) = v(n - 1/2) + dt a(n), x(n + 1) = x(n) + dt v(n + 1/2)."""
    if scheme == "lammps":
        a = np.array([-w * w, -c])
        e_x, e_v = np.eye(2)
        v = e_v + dt * a
        return np.array([e_x + dt * v, v])
    a = np.array([-w * w, -c, -0.5 * c * dt])
    e_x, e_v, _ = np.eye(3)
    v = e_v + dt * a
    return np.array([e_x + dt * v, v, a])


def stability_limit(w, c, scheme):
    """The closed forms: LAMMPS dt < 2 / (c/2 + sqrt(c^2/4 + w^2)) (the characteristic polynomial z^2 + (W + C -
    2) z + 1 - C, W = w^2 dt^2, C = c dt, is Schur stable iff W + 2C < 4); second order dt < 2 / (c + sqrt(c^2 +
    w^2)) (z^3 + (W + 3C/2 - 2) z^2 + (1 - 2C) z + C/2: the Jury conditions reduce to W + 4C < 4)."""
    if scheme == "lammps":
        return 2.0 / (0.5 * c + math.sqrt(0.25 * c * c + w * w))
    return 2.0 / (c + math.sqrt(c * c + w * w))


@pytest.mark.parametrize("scheme", ["lammps", "second_order"])
@pytest.mark.parametrize("w, c", [(1.0, 0.0), (1.0, 0.1), (1.0, 1.0), (1.0, 5.0), (262.0, 57.2), (0.0, 1.0)])
def test_stability_limit_closed_form_against_spectral_radius(scheme, w, c):
    """(262, 57.2): the paper's d1-d1 contact linearised at its deepest overlap at v = 10
    (warpgran.timestep.contact_step)."""
    limit = stability_limit(w, c, scheme)
    below = [limit * q for q in np.linspace(0.02, 0.999, 60)]
    radius = [max(abs(np.linalg.eigvals(amplification(dt, w, c, scheme)))) for dt in below]
    assert max(radius) <= 1.0 + 1e-9
    assert max(abs(np.linalg.eigvals(amplification(1.002 * limit, w, c, scheme)))) > 1.0 + 1e-6


def test_second_order_limit_is_that_of_doubled_damping():
    """dt_second_order(w, c) = dt_lammps(w, 2c): the same undamped limit 2/w, half the pure-dashpot one (1/c
    against 2/c), and 0.90 of LAMMPS's for the paper's fastest contact."""
    for w, c in [(1.0, 0.3), (262.0, 57.2), (5.0, 0.0)]:
        assert stability_limit(w, c, "second_order") == pytest.approx(stability_limit(w, 2 * c, "lammps"), rel=1e-14)
    assert stability_limit(262.0, 57.2, "second_order") / stability_limit(262.0, 57.2, "lammps") == pytest.approx(
        0.898, abs=1e-3)


# -- the scene key ---------------------------------------------------------------------------------------------

def scene_text(line):
    from pathlib import Path

    text = (Path(__file__).parents[1] / "scenes" / "hopper_small.toml").read_text()
    return text.replace("neighbor_capacity = 32", f"neighbor_capacity = 32\n{line}")


def test_scene_key_default_and_values():
    from warpgran.scene import scene_from_text

    assert scene_from_text(scene_text("")).numerics.contact_scheme == "lammps"
    assert scene_from_text(scene_text('contact_scheme = "second_order"')).numerics.contact_scheme == "second_order"


@pytest.mark.parametrize("value", ['"implicit"', '"LAMMPS"', "2", "true"])
def test_scene_key_refused_in_one_line(value):
    from warpgran.scene import scene_from_text

    with pytest.raises(wg.ConfigError) as err:
        scene_from_text(scene_text(f"contact_scheme = {value}"), path="s.toml")
    msg = str(err.value)
    assert "\n" not in msg
    shown = repr(value.strip('"')) if value.startswith('"') else {"2": "2", "true": "True"}[value]
    assert f"numerics.contact_scheme = {shown}:" in msg
    assert "must be one of 'lammps' or 'second_order'" in msg


def test_builder_refuses_an_unknown_scheme():
    b = wg.ModelBuilder(materials=wg.MaterialTable(1))
    with pytest.raises(wg.ConfigError, match="contact_scheme = 'implicit': allowed values are 'lammps' and "
                                             "'second_order'"):
        b.finalize("cpu", contact_scheme="implicit")


def test_scene_key_reaches_both_stages():
    """The fill-and-settle model and the vibration slots both compile the scene's choice."""
    from warpgran.pool import build_slots
    from warpgran.scene import build_fill, scene_from_text

    scene = scene_from_text(scene_text('contact_scheme = "second_order"'))
    fill, _ = build_fill(scene, seeds=[1])
    slots = build_slots(scene, slots=1, capacity=8)
    assert fill.features.contact_scheme is ContactScheme.SECOND_ORDER
    assert slots.features.contact_scheme is ContactScheme.SECOND_ORDER
    assert build_slots(scene_from_text(scene_text("")), slots=1, capacity=8).features.contact_scheme is \
        ContactScheme.LAMMPS
