"""Numerical safety: the critical-step estimate, and the per-world watch (trips on constructed unstable cases,
not on the paper scene at its dt, and a failing world leaves the others bitwise unchanged)."""

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import settled_hopper
from scipy.integrate import solve_ivp

import warpgran as wg
from warpgran.guards import WorldWatch
from warpgran.timestep import (check_time_step, contact_duration, contact_step, critical_time_step,
                               impact_overlap, overlap_limit)
from warpgran.scene import load_scene

SCENES = Path(__file__).parents[1] / "scenes"


@pytest.mark.parametrize("v", [0.1, 1.0, 10.0])
def test_contact_duration_is_the_elastic_hertz_one(v):
    kn, m_eff, r_eff = 2e5, 0.5, 0.25
    k = kn * math.sqrt(r_eff)

    def rhs(t, y):
        return [y[1], -k * max(y[0], 0.0) ** 1.5 / m_eff]

    def out(t, y):
        return y[0] if t > 0 else 1.0

    out.terminal, out.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 1.0), [0.0, v], events=out, rtol=1e-12, atol=1e-15, max_step=1e-4)
    assert contact_duration(kn, m_eff, r_eff, v) == pytest.approx(sol.t_events[0][0], rel=1e-3)


@pytest.mark.parametrize("v", [0.3, 28.6])
def test_impact_overlap_is_the_elastic_hertz_one(v):
    # a large grain (R = 0.6, m = 1.728) onto a wall particle (R = 0.5): the paper fill's deepest impact
    kn, m_eff, r_eff = 2e5, 1.728, 0.6 * 0.5 / 1.1
    k = kn * math.sqrt(r_eff)
    turn = lambda t, y: y[1]  # noqa: E731
    turn.terminal, turn.direction = True, -1
    sol = solve_ivp(lambda t, y: [y[1], -k * max(y[0], 0.0) ** 1.5 / m_eff], (0.0, 1.0), [0.0, v], events=turn,
                    rtol=1e-12, atol=1e-15, max_step=1e-5)
    assert contact_step(kn, 0.0, m_eff, r_eff, v)[3] == pytest.approx(sol.y_events[0][0][0], rel=1e-6)


def test_overlap_limit_allows_the_fills_impacts_only():
    scene = load_scene(SCENES / "hopper_paper.toml")
    frac, pair = impact_overlap(scene)
    assert pair == "grain-wall particle R = 0.6" and 0.35 < frac < 0.45
    assert overlap_limit(scene) == pytest.approx(1.5 * frac)
    # from a clog the fastest contact is the wall's 2 pi f A (0.3 at Gamma = 14): the 0.2 floor
    a = scene.vibration.amplitude(14.0)
    assert overlap_limit(scene, 2 * math.pi * scene.vibration.frequency * a) == 0.2


def test_critical_step_of_the_scenes_and_the_warning():
    for name in ("hopper_paper.toml", "hopper_small.toml"):
        scene = load_scene(SCENES / name)
        crit = critical_time_step(scene)
        assert 10 * scene.numerics.dt < crit.dt_crit  # the scenes' dt is far inside the stable range
        assert crit.v_max > math.sqrt(2 * scene.grains.fill_height[1])
    # stiffer and faster means smaller; gamma_n large means the dashpot limit 2/c
    assert contact_step(2e9, 0, 0.5, 0.25, 10)[0] < contact_step(2e5, 0, 0.5, 0.25, 10)[0]
    dt, om, c, _ = contact_step(2e5, 1e6, 0.5, 0.25, 1.0)
    assert dt == pytest.approx(2.0 / c, rel=1e-3)
    scene = load_scene(SCENES / "hopper_small.toml")
    bad = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"dt": 0.01})})
    with pytest.warns(UserWarning, match="numerics.dt = 0.01 is unsafe"):
        check_time_step(bad)


def _run(model, dt, steps, check, corrupt=None):
    sim = wg.Simulator(model, dt=dt, skin=0.2, neighbor_capacity=32, graph_steps=check)
    watch = WorldWatch(sim, dt_crit=1e-3)
    if corrupt is not None:
        corrupt(sim)
    failures = []
    for _ in range(steps // check):
        sim.run(check)
        failures += watch.check()
    return sim, failures


def test_watch_stays_quiet_on_the_paper_scene():
    # the settled paper hopper vibrating at Gamma = 14 (amplitude 5e-3), paper dt
    _, failures = _run(settled_hopper(worlds=2, precision="float64", amplitude=5.0e-3), 1e-4, 2000, 200)
    assert failures == []


def test_watch_trips_on_a_much_too_large_dt():
    _, failures = _run(settled_hopper(worlds=1, precision="float64", amplitude=5.0e-3), 2e-2, 400, 20)
    assert failures and failures[0].world == 0
    assert failures[0].quantity in ("non-finite value", "one-step displacement", "overlap", "kinetic energy jump")
    assert failures[0].suggested_dt < 2e-2 and "above 0.15 of the estimated critical step" in failures[0].cause


def test_failing_world_stops_and_leaves_the_others_bitwise_unchanged():
    def plant_overlap(sim):  # two grains of world 1 on top of each other
        m = sim.model
        x = sim.state.x.numpy()
        g = np.flatnonzero(m.grain_world_np == 1)
        x[g[100]] = x[g[101]] + 0.05
        sim.state.x.assign(x)

    model = settled_hopper(worlds=3, precision="float64", amplitude=5.0e-3)
    sim, failures = _run(model, 1e-4, 600, 100, corrupt=plant_overlap)
    assert [f.world for f in failures] == [1] and failures[0].quantity == "overlap"
    assert failures[0].step == 100 and failures[0].value > 0.2  # the default max_overlap
    # dt 10x inside the critical step: the cause is the placement, and no smaller dt is suggested
    assert "placed on top of each other" in failures[0].cause and np.isnan(failures[0].suggested_dt)
    active = sim.control.grain_active.numpy().reshape(3, -1)
    assert (active[1] == 0).all() and (active[[0, 2]] != 0).all()
    clean, none = _run(settled_hopper(worlds=3, precision="float64", amplitude=5.0e-3), 1e-4, 600, 100)
    assert none == []
    x, xc = sim.state.x.numpy().reshape(3, -1, 2), clean.state.x.numpy().reshape(3, -1, 2)
    assert np.array_equal(x[[0, 2]], xc[[0, 2]])


def test_check_cli(tmp_path, capsys):
    from warpgran.cli import main

    assert main(["check", str(SCENES / "hopper_paper.toml")]) == 0
    out = capsys.readouterr().out
    assert "critical time step" in out and "dt is safe" in out
    unsafe = tmp_path / "unsafe.toml"
    unsafe.write_text((SCENES / "hopper_small.toml").read_text().replace("dt = 1.0e-4", "dt = 5.0e-3"))
    assert main(["check", str(unsafe)]) == 1
    assert "UNSAFE" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENES / "hopper_small.toml").read_text().replace("dt = 1.0e-4", "dt = -1.0"))
    assert main(["check", str(bad)]) == 2
    assert "numerics.dt" in capsys.readouterr().err


def test_watch_in_the_cuda_layout():
    """The watch reads the neighbour list in the CUDA layout too (full list, slot-major; run on the CPU)."""
    def plant_overlap(sim):
        x = sim.state.x.numpy()
        g = np.flatnonzero(sim.model.grain_world_np == 1)
        x[g[100]] = x[g[101]] + 0.05
        sim.state.x.assign(x)

    model = settled_hopper(worlds=2, precision="float64", amplitude=5.0e-3, pair_list="full", slot_major=True)
    assert model.features.slot_major
    _, failures = _run(model, 1e-4, 200, 100, corrupt=plant_overlap)
    assert [(f.world, f.quantity) for f in failures] == [(1, "overlap")]


def test_a_captured_graph_sees_a_changed_overlap_limit():
    """The overlap limit lives in a device array, so a graph captured before it changes reads the new value
    (a struct field is passed by value and a captured graph would keep the old one)."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=1, gravity=(0.0, 0.0))
    b.add_grains(world=0, positions=[[0.0, 0.0], [3.0, 0.0]], radii=[0.5, 0.5], masses=[1.0, 1.0])
    model = b.finalize("cpu", precision="float64", domain=(-4.0, -4.0, 6.0, 4.0))
    sim = wg.Simulator(model, dt=1e-5, skin=0.2, neighbor_capacity=4, graph_steps=10, graph=True)
    nb = sim.neighbors
    sim.run(21)  # setup, then two whole chunks: the graph is captured with the limit 0.2
    assert sim._graphs

    def overlapped_run(limit):
        nb.set_overlap_limit(limit)
        nb.deep_overlap.zero_()
        x = sim.state.x.numpy()
        x[1] = x[0] + np.array([0.5, 0.0])  # overlapping by half the radius sum: 1.0 of the smaller radius
        sim.state.x.assign(x)
        sim.state.v.zero_()
        sim.request_rebuild()
        sim.run(10)
        return float(nb.deep_overlap.numpy()[0])

    assert overlapped_run(1.5) == 0.0  # beyond 1.5 radii nothing is recorded ...
    assert overlapped_run(0.3) > 0.3  # ... beyond 0.3 the overlap is
    # a limit above radsum / min(ri, rj) = 2 (a lab's sharpest pulse sets ~5) can never be passed: nothing is
    # recorded (the test radsum - limit r_min > |d| once flagged every contact, its left side negative, squared)
    assert overlapped_run(5.0) == 0.0 and overlapped_run(2.5) == 0.0


def test_the_watch_places_the_walls_by_the_steps_own_law():
    """The watch measures overlaps against wall particles where warpgran.walls puts them at the check's step:
    y0 + A sin(2 pi f (n - n0) dt)."""
    model = settled_hopper(worlds=2, precision="float64", amplitude=5.0e-3)
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=50)
    watch = WorldWatch(sim, dt_crit=1e-3)
    sim.run(137 * 2)
    watch.measure()
    ctl = sim.control
    a, f = ctl.vibration_amplitude.numpy(), ctl.vibration_frequency.numpy()
    since = sim.steps - ctl.vibration_start_step.numpy()
    expected = np.broadcast_to(a * np.sin(2.0 * np.pi * f * since * sim.dt), (2,))
    np.testing.assert_allclose(watch._motion.table.numpy()[:2, 0], expected, rtol=1e-12, atol=1e-15)


def test_each_world_is_watched_by_its_own_overlap_limit():
    """Two worlds with the same pair overlapping by 0.5 of a radius: world 0 at the floor limit 0.2 records it and
    fails, world 1 at a sharp waveform's limit 1.5 does not; the limit lives per world on the device (the kernel's)
    and on the host (the check's), so a slot's watch does not depend on what the batch's other slots run."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=2, gravity=(0.0, 0.0))
    for w in range(2):
        b.add_grains(world=w, positions=[[0.0, 0.0], [0.5, 0.0]], radii=[0.5, 0.5], masses=[1.0, 1.0])
    model = b.finalize("cpu", precision="float64", domain=(-4.0, -4.0, 6.0, 4.0))
    sim = wg.Simulator(model, dt=1e-6, skin=0.2, neighbor_capacity=4, graph_steps=10)
    watch = WorldWatch(sim, dt_crit=1e-3, max_overlap=0.2)
    watch.set_overlap_limit(1, 1.5)
    assert sim.neighbors.overlap_limit.tolist() == [0.2, 1.5] and watch.overlap_limit.tolist() == [0.2, 1.5]
    sim.run(10)
    deep = sim.neighbors.deep_overlap.numpy()
    assert deep[0] > 0.2 and deep[1] == 0.0
    failed = watch.check()
    assert [f.world for f in failed] == [0] and failed[0].limit == 0.2
    with pytest.raises(wg.ConfigError, match="overlap limit"):
        watch.set_overlap_limit(0, float("nan"))
