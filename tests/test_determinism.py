"""Reproducibility: history across rebuilds, world independence, same input -> bitwise same output."""

import numpy as np
import pytest

import warpgran as wg

from conftest import random_batch, settled_hopper


def trajectory(model, steps, **kw):
    sim = wg.Simulator(model, dt=1e-4, **kw)
    sim.run(steps)
    return sim


@pytest.mark.parametrize("seed", [None, 0, 1])
def test_history_survives_rebuilds(seed):
    """A rebuild almost every step (skin 1e-5) and almost never (skin 0.5) give the same trajectory: the
    history is carried by partner id. Only the order of the force sums differs (rounding). Cases: the
    settled hopper (thousands of lasting contacts) and random collisions."""
    if seed is None:
        model, steps = settled_hopper(amplitude=0.0), 300
    else:
        model, steps = random_batch(seed, "float64", worlds=2, moving=False), 600
    often = trajectory(model, steps, skin=1e-5)
    rarely = trajectory(model, steps, skin=0.5, neighbor_capacity=64)
    assert often.neighbors.rebuild_count > steps // 2
    assert rarely.neighbors.rebuild_count < 30
    np.testing.assert_allclose(often.state.x.numpy(), rarely.state.x.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(often.state.v.numpy(), rarely.state.v.numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(often.state.omega.numpy(), rarely.state.omega.numpy(), rtol=0, atol=1e-8)
    # and the histories of the touching pairs themselves, matched by partner
    ha, hb = often.neighbors.contact_histories(), rarely.neighbors.contact_histories()
    if seed is None:
        assert sum(len(h) for h in ha) > 2000
    for da, db in zip(ha, hb):
        assert da.keys() == db.keys()
        for p, h in da.items():
            np.testing.assert_allclose(h, db[p], rtol=0, atol=1e-12)


def test_touching_pair_histories_are_antisymmetric():
    """With a full list (the CUDA path) pair (i, j) is evaluated by both grains; their two histories stay exact
    negatives (settled hopper)."""
    sim = trajectory(settled_hopper(pair_list="full"), 300, skin=0.2)
    n = sim.model.grain_count
    table = {(i, j): h for i, d in enumerate(sim.neighbors.contact_histories()) for j, h in d.items()}
    pairs = [(i, j) for (i, j) in table if j < n]
    assert len(pairs) > 1000
    for i, j in pairs:
        assert np.array_equal(table[(i, j)], -table[(j, i)])


@pytest.mark.parametrize("precision", ["float32", "float64", "mixed"])
def test_world_alone_equals_world_in_batch(precision, pair_list):
    """World k run alone and inside a batch of 64 gives bitwise the same trajectory."""
    batch = random_batch(11, precision, worlds=64, grains=10, pair_list=pair_list)
    big = trajectory(batch, 400, skin=0.05)
    k = 37
    # rebuild the same world as a one-world model from the batch's own initial data
    sel = batch.grain_world_np == k
    wsel = batch.wall_world_np == k
    mats = wg.MaterialTable(2)
    for a in range(2):
        for b_ in range(2):
            p = batch.pair_params_np[a * 2 + b_]
            mats.set(a, b_, wg.ContactParameters(*p))
    b = wg.ModelBuilder(materials=mats, world_count=1, gravity=batch.gravity)
    init = batch._initial
    b.add_grains(world=0, positions=init["x"][sel], radii=batch.grain_radius_np[sel],
                 masses=batch.grain_mass_np[sel], velocities=init["v"][sel], omega=init["omega"][sel],
                 material=batch.grain_material_np[sel])
    b.add_wall_particles(world=0, positions=batch.wall_position_np[wsel], radii=0.5, material=1, moving=True)
    for p, nrm, m in zip(batch.plane_point_np, batch.plane_normal_np, batch.plane_material_np):
        b.add_plane(point=p, normal=nrm, material=int(m))
    ctl = big.control
    amp, freq = ctl.vibration_amplitude.numpy(), ctl.vibration_frequency.numpy()
    b.set_vibration(amplitude=amp[k % amp.size], frequency=freq[k % freq.size])
    alone = trajectory(b.finalize("cpu", precision=precision, domain=batch.domain, pair_list=pair_list), 400,
                       skin=0.05)
    for name in ("x", "v", "omega", "f", "torque"):
        assert np.array_equal(getattr(big.state, name).numpy()[sel], getattr(alone.state, name).numpy()), name


def test_same_input_twice_is_bitwise_identical(precision, pair_list):
    a = trajectory(random_batch(5, precision, pair_list=pair_list), 500, skin=0.05)
    b = trajectory(random_batch(5, precision, pair_list=pair_list), 500, skin=0.05)
    for name in ("x", "v", "omega", "f", "torque"):
        assert np.array_equal(getattr(a.state, name).numpy(), getattr(b.state, name).numpy()), name


def test_graph_replay_equals_eager_steps(pair_list):
    """Captured chunks (with the conditional rebuild inside) replayed after odd eager remainders give bitwise
    the same trajectory as stepping eagerly: the graph path that CUDA runs is exercised here on the CPU."""
    runs = {}
    for graph in (False, True):
        model = random_batch(2, "float64", worlds=3, moving=False, pair_list=pair_list)
        sim = wg.Simulator(model, dt=1e-4, skin=0.004, graph_steps=10, graph=graph)
        for n in (1, 23, 40, 7, 30, 19, 60):
            sim.run(n)
        runs[graph] = sim
    assert runs[False].neighbors.rebuild_count > 5
    for name in ("x", "v", "omega", "f", "torque"):
        assert np.array_equal(getattr(runs[False].state, name).numpy(), getattr(runs[True].state, name).numpy()), name
