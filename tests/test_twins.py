"""The Warp neighbour search, forces and step against their brute-force numpy twins (warpgran._reference)."""

import numpy as np
import pytest

import warpgran as wg
from warpgran._reference import (ReferenceSimulator, brute_force_deep_grain_overlap, brute_force_deep_wall_overlap,
                                 brute_force_neighbors)
from warpgran.contact import compute_forces
from warpgran.model import deep_grain_overlap, deep_wall_overlap

from conftest import assert_forces_match_twin, random_batch

SEEDS = range(6)


@pytest.mark.parametrize("seed", SEEDS)
def test_neighbor_lists_match_brute_force(seed, precision, pair_list):
    model = random_batch(seed, precision, pair_list=pair_list)
    sim = wg.Simulator(model, dt=1e-4, skin=0.15)
    sim.run(1)
    x = sim.neighbors.x_ref.numpy().astype(np.float64)
    active = sim.control.grain_active.numpy()
    expected = brute_force_neighbors(model, x, active, 0.15, half=pair_list == "half")
    # float32 positions: pairs within a rounding of the cutoff may go either way
    got = sim.neighbors.pairs()
    for i, (g, e) in enumerate(zip(got, expected)):
        if precision == "float64":
            assert g == e, f"grain {i}"
        else:
            loose = brute_force_neighbors(model, x, active, 0.15 + 1e-5, half=pair_list == "half")[i]
            tight = brute_force_neighbors(model, x, active, 0.15 - 1e-5, half=pair_list == "half")[i]
            assert tight <= g <= loose, f"grain {i}"


@pytest.mark.parametrize("seed", SEEDS)
def test_deactivated_grains_leave_lists(seed, pair_list):
    model = random_batch(seed, "float64", pair_list=pair_list)
    control = model.control()
    control.deactivate([1, 5, 20])
    sim = wg.Simulator(model, dt=1e-4, skin=0.15, control=control)
    sim.run(1)
    got = sim.neighbors.pairs()
    expected = brute_force_neighbors(model, sim.neighbors.x_ref.numpy(), control.grain_active.numpy(), 0.15,
                                     half=pair_list == "half")
    assert got == expected
    assert all(not ({1, 5, 20} & g) for g in got)


@pytest.mark.parametrize("seed", SEEDS)
def test_forces_match_reference(seed, precision, pair_list):
    """One force evaluation with history update from zero history (so F_t = -h kt v_slip dt, capped)."""
    model = random_batch(seed, precision, gamma_t=300.0, pair_list=pair_list)
    state, control = model.state(), model.control()
    sim = wg.Simulator(model, dt=1e-4, skin=0.15, state=state, control=control)
    sim.request_rebuild()
    compute_forces(model, state, control, sim.neighbors, t=0.0, dt=1e-4, update_history=True)
    assert_forces_match_twin(model, state, control, precision)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("gamma_t", [0.0, 300.0])
def test_trajectory_matches_reference(seed, precision, gamma_t, pair_list):
    check_trajectory(random_batch(seed, precision, gamma_t=gamma_t, pair_list=pair_list), precision)


@pytest.mark.parametrize("seed", range(2))
def test_trajectory_with_one_vibration_for_all_worlds(seed):
    """Per-world parameters given once (length 1) broadcast to every world."""
    check_trajectory(random_batch(seed, "float64", worlds=4, shared_vibration=True), "float64")


def check_trajectory(model, precision):
    """The full algorithm (rebuilds, history, vibrating walls, planes) against the numpy twin: 200 steps in
    float64; in float32 30 steps, since position rounding (ulp(x)/2 per drift) feeds the overlap delta, which
    cancels ~3 digits, and the contact forces then amplify it step by step."""
    dt = 1e-4
    sim = wg.Simulator(model, dt=dt, skin=0.05)
    ref = ReferenceSimulator(model, model.state(), sim.control, dt)
    steps = 200 if precision == "float64" else 30
    sim.run(steps)
    for _ in range(steps):
        ref.step()
    # sim.state.x is x(steps), the reference's x after `steps` LAMMPS steps
    x, v = sim.state.x.numpy(), sim.state.v.numpy()
    m = model.grain_mass_np[:, None]
    # warpgran stores v half a step before x: v(steps - 1/2) = v(steps) - dt/2 f(steps)/m
    v_half_ref = ref.v[:, :2] - 0.5 * dt * ref.f[:, :2] / m
    # float32: each drift x += v dt rounds by up to ulp(x)/2 = 2.4e-7 at x ~ 5; 30 steps -> <= 7e-6. mixed keeps x
    # in float64 and rounds the forces to float32: measured over every case here (2026-12-17) 4.7e-9 in x and
    # 3.0e-6 in v after 30 steps (float32: 7.1e-6 and 7.4e-5); its tolerances are 10x that, not float32's
    tol_x = {"float64": 1e-11, "mixed": 5e-8, "float32": 1e-5}[precision]
    tol_v = {"float64": 1e-9, "mixed": 3e-5, "float32": 2e-3}[precision]
    np.testing.assert_allclose(x, ref.x[:, :2], rtol=0, atol=tol_x)
    np.testing.assert_allclose(v, v_half_ref, rtol=0, atol=tol_v)
    if precision == "float64":
        assert sim.neighbors.rebuild_count > 2, "the run should have exercised rebuilds"


def test_deactivation_during_a_run_matches_reference(pair_list):
    """Grains removed mid-run leave every kernel and list at once; the rest goes on as in the numpy twin.
    Removal after ``sim.run(60)`` takes effect from the force at x(60), which the reference evaluates inside its
    60th step: so it is removed there after 59 steps."""
    model = random_batch(3, "float64", pair_list=pair_list)
    dt = 1e-4
    sim = wg.Simulator(model, dt=dt, skin=0.05)
    ref = ReferenceSimulator(model, model.state(), sim.control, dt)
    sim.run(60)
    for _ in range(59):
        ref.step()
    gone = [2, 7, 30]
    frozen = sim.state.x.numpy()[gone].copy()
    sim.deactivate(gone)
    ref.active[gone] = 0
    sim.run(60)
    for _ in range(61):
        ref.step()
    x = sim.state.x.numpy()
    np.testing.assert_array_equal(x[gone], frozen)
    keep = np.setdiff1d(np.arange(model.grain_count), gone)
    np.testing.assert_allclose(x[keep], ref.x[keep, :2], rtol=0, atol=1e-11)
    assert all(not (set(gone) & p) for p in sim.neighbors.pairs())


@pytest.mark.parametrize("seed", range(8))
def test_close_pairs_match_brute_force(seed):
    from warpgran.hopper import close_pairs

    rng = np.random.default_rng(seed)
    pts = rng.uniform(0.0, [8.0, 30.0], size=(1500, 2))
    pts[:20] = pts[20:40] + 1e-9  # near-duplicates, pairs inside one cell
    i, j = close_pairs(pts, 0.9)
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(axis=-1)
    bi, bj = np.nonzero(np.triu(d2 < 0.81, 1))
    got = sorted(zip(np.minimum(i, j).tolist(), np.maximum(i, j).tolist()))
    assert len(got) == len(set(got)), "a pair listed twice"
    assert got == sorted(zip(bi.tolist(), bj.tolist()))


@pytest.mark.parametrize("seed", range(6))
def test_random_fill_matches_the_sequential_deletion(seed):
    from warpgran.hopper import HopperGeometry, random_fill, random_fill_sequential

    geom = HopperGeometry(width=12.0, outlet=4.2)
    fast = random_fill(geom, 3000, np.random.default_rng(seed), y_range=(10.0, 60.0))
    slow = random_fill_sequential(geom, 3000, np.random.default_rng(seed), y_range=(10.0, 60.0))
    assert 100 < len(fast[1]) < 3000
    np.testing.assert_array_equal(fast[0], slow[0])
    np.testing.assert_array_equal(fast[1], slow[1])


def test_random_fills_gives_random_fills_grains_bit_for_bit():
    """The kernel's overlap rule against random_fill's numpy one: 70 fills of 3000 candidates in W = 20, two
    launches (FILL_WORLDS_PER_LAUNCH = 64, then 6), each the same grains in the same order."""
    from warpgran import hopper as hp

    geom = hp.HopperGeometry(width=20.0, outlet=4.2)
    seeds = list(range(100, 170))
    got = hp.random_fills(geom, 3000, seeds, y_range=(10.0, 60.0))
    assert len(got) == 70 and hp.FILL_WORLDS_PER_LAUNCH < 70
    for seed, (x, r) in zip(seeds, got):
        ref_x, ref_r = hp.random_fill(geom, 3000, np.random.default_rng(seed), y_range=(10.0, 60.0))
        assert x.tobytes() == ref_x.tobytes() and r.tobytes() == ref_r.tobytes(), seed
    # the edges: no seed, no candidate, one candidate
    assert hp.random_fills(geom, 3000, []) == []
    ((x0, r0),) = hp.random_fills(geom, 0, [1])
    assert x0.shape == (0, 2) and r0.shape == (0,)
    ((x1, r1),) = hp.random_fills(geom, 1, [1])
    assert x1.tobytes() == hp.random_fill(geom, 1, np.random.default_rng(1))[0].tobytes()


def test_random_fills_leaves_a_pair_at_the_cutoff_to_numpys_test(monkeypatch):
    """A cutoff equal to a drawn pair's distance, so that its squared distance is cut^2 up to rounding: the
    kernel must leave that pair to the host (the band), and the fill must equal random_fill's with that cutoff,
    where numpy's strict test keeps the earlier candidate. The host's rule alone: a borderline candidate with a
    later one at exactly the cutoff survives, one with a later one inside it does not."""
    from warpgran import hopper as hp

    geom = hp.HopperGeometry(width=20.0, outlet=4.2)
    rad, x, y, _ = hp._fill_candidates(geom, 500, np.random.default_rng(7), (0.5, 0.6), (10.0, 60.0), None)
    d2 = (x[1:] - x[0]) ** 2 + (y[1:] - y[0]) ** 2
    k = int(np.argmin(d2)) + 1  # candidate 0's nearest later neighbour
    cut = float(np.hypot(x[k] - x[0], y[k] - y[0]))
    ref = hp.random_fill(geom, 500, np.random.default_rng(7), y_range=(10.0, 60.0), cutoff=cut)
    flagged = []
    real = hp._survivors

    def spy(xk, yk, dead, borderline, c):
        flagged.append(int(np.asarray(borderline).sum()))
        return real(xk, yk, dead, borderline, c)

    monkeypatch.setattr(hp, "_survivors", spy)
    (got,) = hp.random_fills(geom, 500, [7], y_range=(10.0, 60.0), cutoff=cut)
    assert flagged[0] >= 1  # candidate 0's pair went to the host
    assert got[0].tobytes() == ref[0].tobytes() and got[1].tobytes() == ref[1].tobytes()
    xs, ys = np.array([0.0, 0.6, 0.0]), np.array([0.0, 0.8, 5.0])  # 0 -> 1 at exactly 1.0
    assert real(xs, ys, [False] * 3, [True, False, False], 1.0).tolist() == [True, True, True]
    assert real(xs, ys, [False] * 3, [True, False, False], 1.0000001).tolist() == [False, True, True]


@pytest.mark.parametrize("seed", range(40))
def test_the_deep_wall_overlap_check_matches_brute_force(seed):
    """Worlds of random grains and wall particles (several radii, worlds in any order, grains near and inside
    walls); the fast check must name the same first pair with the same overlap as its twin, or none."""
    rng = np.random.default_rng(seed)
    n, m, worlds = rng.integers(1, 300), rng.integers(1, 80), rng.integers(1, 5)
    box = 12.0 if seed % 2 else 60.0  # crowded worlds have many overlaps (the first must be found), sparse ones few
    gx = rng.uniform(0.0, box, (n, 2))
    wx = rng.uniform(0.0, box, (m, 2))
    gr = rng.choice([0.5, 0.6], n)
    wr = rng.choice([0.1, 0.25, 0.5], m)
    if seed % 2:  # plant grains just inside and just outside wall particles' radii
        k = rng.integers(0, m, 6)
        angle = rng.uniform(0, 2 * np.pi, 6)
        depth = wr[k] * np.array([0.999, 1.001, 0.5, 1.0, 0.9999999, 1.0000001])
        gx[:6] = wx[k] + depth[:, None] * np.c_[np.cos(angle), np.sin(angle)] if n >= 6 else gx[:6]
    gw, ww = rng.integers(0, worlds, n) * 3 + 7, rng.integers(0, worlds, m) * 3 + 7  # ids need not be 0..W-1
    fast = deep_wall_overlap(gx, gr, gw, wx, wr, ww)
    assert fast == brute_force_deep_wall_overlap(gx, gr, gw, wx, wr, ww)


def test_the_deep_wall_overlap_check_finds_none_without_walls_or_grains():
    assert deep_wall_overlap(np.zeros((3, 2)), np.ones(3), np.zeros(3), np.zeros((0, 2)), np.zeros(0),
                             np.zeros(0)) is None
    assert deep_wall_overlap(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros((2, 2)), np.ones(2),
                             np.zeros(2)) is None


@pytest.mark.parametrize("seed", range(40))
def test_the_deep_grain_overlap_check_matches_brute_force(seed):
    """Worlds of random grains (two radii, world ids in any order, crowded and sparse), with pairs planted just
    inside and just outside the smaller radius: the binned check must name the same first pair with the same
    overlap as its O(n^2) twin, or none."""
    rng = np.random.default_rng(seed)
    n, worlds = rng.integers(2, 400), rng.integers(1, 5)
    box = 8.0 if seed % 2 else 80.0
    gx = rng.uniform(0.0, box, (n, 2))
    gr = rng.choice([0.5, 0.7], n)
    if seed % 3 == 0 and n >= 8:  # planted pairs at distances around max(R_i, R_j)
        angle = rng.uniform(0, 2 * np.pi, 4)
        reach = np.maximum(gr[:4], gr[4:8]) * np.array([0.999, 1.001, 0.9999999, 1.0000001])
        gx[4:8] = gx[:4] + reach[:, None] * np.c_[np.cos(angle), np.sin(angle)]
    gw = rng.integers(0, worlds, n) * 5 + 3
    if seed % 3 == 0 and n >= 8:
        gw[4:8] = gw[:4]
    assert deep_grain_overlap(gx, gr, gw) == brute_force_deep_grain_overlap(gx, gr, gw)


def test_the_deep_grain_overlap_check_finds_coincident_grains_and_none_in_a_lattice():
    # two grains at one position (distance 0) are the deepest overlap; a touching lattice has none
    lattice = np.array([[i, j] for i in range(20) for j in range(20)], dtype=np.float64)
    assert deep_grain_overlap(lattice, np.full(400, 0.5), np.zeros(400)) is None
    assert deep_grain_overlap(np.zeros((1, 2)), np.ones(1), np.zeros(1)) is None
    coincident = np.vstack([lattice, lattice[[17]]])
    assert deep_grain_overlap(coincident, np.full(401, 0.5), np.zeros(401)) == (17, 400, 1.0)
    # the same pair in different worlds is no overlap
    assert deep_grain_overlap(coincident, np.full(401, 0.5), np.r_[np.zeros(400), 1.0]) is None
