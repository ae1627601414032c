"""Per-world observables and the exit event against numpy."""

import numpy as np

import warpgran as wg
from warpgran import hopper as hp
from warpgran.events import WorldIndex, remove_below, world_kinetic_energy

from conftest import random_batch


def test_world_kinetic_energy_matches_numpy(precision, pair_list):
    model = random_batch(4, precision, worlds=5, pair_list=pair_list)
    sim = wg.Simulator(model, dt=1e-4, skin=0.05)
    sim.run(50)
    sim.deactivate([0, 13])
    index = WorldIndex(model)
    energy = wp_zeros(model, np.float64)
    count = wp_zeros(model, np.int32)
    world_kinetic_energy(model, sim.state, sim.control, index, energy=energy, active_count=count)
    v = sim.state.v.numpy().astype(np.float64)
    w = sim.state.omega.numpy().astype(np.float64)
    m = model.grain_mass.numpy().astype(np.float64)  # as stored in the model precision
    r = model.grain_radius.numpy().astype(np.float64)
    act = sim.control.grain_active.numpy() != 0
    per = 0.5 * m * (v**2).sum(1) + 0.5 * 0.4 * m * r**2 * w**2
    expected = np.bincount(model.grain_world_np[act], weights=per[act], minlength=5)
    np.testing.assert_allclose(energy.numpy(), expected, rtol=1e-12)
    np.testing.assert_array_equal(count.numpy(), np.bincount(model.grain_world_np[act], minlength=5))


def wp_zeros(model, dtype):
    import warp as wp

    return wp.zeros(model.world_count, dtype=wp.float64 if dtype == np.float64 else wp.int32, device=model.device)


def test_grains_leaving_through_the_outlet_are_removed_and_counted(pair_list):
    """An open hopper drains: every grain whose centre passed below y_exit is deactivated and counted in its
    world, leaves all neighbour lists at once, and stays where it left."""
    geom = hp.HopperGeometry(width=8.0, outlet=5.0)
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=2)
    for w in range(2):
        pos, rad = hp.lattice_fill(geom, 30, np.random.default_rng(w))
        b.add_grains(world=w, positions=pos, radii=rad, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=False, moving=False)
    hp.add_side_planes(b, geom)
    model = b.finalize("cpu", precision="float64", domain=(0.0, -30.0, geom.width, 16.0), pair_list=pair_list)
    sim = wg.Simulator(model, dt=1e-4, skin=0.1)
    exits = wp_zeros(model, np.int32)
    y_exit = -1.0
    for _ in range(80):
        sim.run(500)
        remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=y_exit, exits=exits)
    act = sim.control.grain_active.numpy() != 0
    x = sim.state.x.numpy()
    gone = ~act
    assert gone.sum() > 10
    np.testing.assert_array_equal(exits.numpy(), np.bincount(model.grain_world_np[gone], minlength=2))
    assert (x[act, 1] >= y_exit).all()
    listed = set().union(*sim.neighbors.pairs())
    assert not (set(np.flatnonzero(gone).tolist()) & listed)
    frozen = x[gone].copy()
    sim.run(200)
    np.testing.assert_array_equal(sim.state.x.numpy()[gone], frozen)


def test_opening_the_lid_lets_the_grains_out(pair_list):
    """Removing the lid's wall particles takes them out of every list at once; the grains resting on it fall
    through the outlet and leave, while a second world whose lid stays shut keeps all its grains."""
    import warp as wp

    geom = hp.HopperGeometry(width=8.0, outlet=5.0)
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=2)
    lids = []
    for w in range(2):
        pos, rad = hp.lattice_fill(geom, 20, np.random.default_rng(w))
        b.add_grains(world=w, positions=pos, radii=rad, material=hp.GRAIN)
        lids.append(hp.add_hopper(b, geom, world=w, lid=True, moving=False))
    hp.add_side_planes(b, geom)
    model = b.finalize("cpu", precision="float64", domain=(0.0, -30.0, geom.width, 16.0), pair_list=pair_list)
    sim = wg.Simulator(model, dt=1e-4, skin=0.1)
    exits = wp.zeros(2, dtype=wp.int32, device="cpu")
    sim.run(40000)  # fall and come to rest on the lids
    remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=-1.0, exits=exits)
    assert exits.numpy().sum() == 0
    sim.remove_wall_particles(lids[0])
    n = model.grain_count
    listed = set().union(*sim.neighbors.pairs())
    assert not ({n + int(b_) for b_ in lids[0]} & listed)
    for _ in range(40):
        sim.run(1000)
        remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=-1.0, exits=exits)
    e = exits.numpy()
    assert e[0] > 5 and e[1] == 0
