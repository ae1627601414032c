"""Arch detection: exact on hand-built chains; the lowest spanning chain is chosen; invariants on a real clog."""

import numpy as np
import pytest

from warpgran.arches import find_arch, opening_angles


def chain(start, directions_deg, bond=1.0):
    """Points p_0 = start, p_{k+1} = p_k + bond (cos theta_k, sin theta_k)."""
    p = [np.asarray(start, dtype=float)]
    for th in np.radians(directions_deg):
        p.append(p[-1] + bond * np.array([np.cos(th), np.sin(th)]))
    return np.array(p)


@pytest.mark.parametrize("directions", [
    [40, 20, 0, -20, -40],             # a convex dome: every angle 160
    [30, -20, 20, -30],                # a defect in the middle: 130, 220, 130
    [0, 0, 0, 0, 0, 0],                # flat: 180
    [50, 10, -35, -5, -45, 20, -15],  # irregular
])
def test_hand_built_arch_angles_are_exact(directions):
    """Wall particles at both ends of a chain of touching d = 1 grains: the detected arch is the grains of the
    chain, and its N_g - 2 angles (at the grains that do not touch a wall) are
    (theta_k - theta_{k-1} + 180) mod 360, exact to rounding."""
    pts = chain((0.0, 2.0), directions)
    walls, grains = pts[[0, -1]], pts[1:-1]
    centre = 0.5 * (pts[0, 0] + pts[-1, 0])
    rng = np.random.default_rng(0)
    order = rng.permutation(len(grains))  # indices must not matter
    arch = find_arch(grains[order], np.full(len(grains), 0.5), walls, np.full(2, 0.5), outlet_center=centre)
    assert arch.spans
    np.testing.assert_array_equal(order[arch.grains], np.arange(len(grains)))
    expected = np.mod(np.diff(directions)[1:-1] + 180.0, 360.0)
    assert len(expected) == len(grains) - 2
    np.testing.assert_allclose(arch.angles, expected, atol=1e-9)
    np.testing.assert_allclose(opening_angles(pts[1:-1]), expected, atol=1e-9)


def test_lowest_chain_wins_and_loose_grains_are_ignored():
    low = chain((0.0, 1.0), [30, 10, -10, -30])
    high = chain((low[0, 0], 3.5), [0, 0, 0, 0])   # a second spanning chain higher up
    walls = np.vstack([low[[0, -1]], high[[0, -1]]])
    loose = np.array([[low[2, 0], -1.5]])           # a grain below the outlet, touching nothing
    grains = np.vstack([high[1:-1], low[1:-1], loose])
    centre = 0.5 * (low[0, 0] + low[-1, 0])
    arch = find_arch(grains, np.full(len(grains), 0.5), walls, np.full(4, 0.5), outlet_center=centre)
    n_high = len(high) - 2
    np.testing.assert_array_equal(arch.grains, n_high + np.arange(len(low) - 2))
    assert arch.height == pytest.approx(low[1:-1, 1].max())


def test_no_spanning_chain():
    pts = chain((0.0, 1.0), [0, 0, 0, 0])
    grains = np.delete(pts[1:-1], 1, axis=0)        # a gap: the chain no longer links the walls
    arch = find_arch(grains, np.full(len(grains), 0.5), pts[[0, -1]], np.full(2, 0.5), outlet_center=2.0)
    assert not arch.spans and arch.grains.size == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_arch_invariants_on_simulated_clogs(seed):
    """Drain a small hopper (W = 8, L = 2.2, 60 grains) until the flow stops; the detected arch spans the outlet:
    its first grain touches the left wall, its last the right one, consecutive grains touch, and it sits above
    the outlet."""
    import warpgran as wg
    from warpgran import hopper as hp
    from warpgran.events import remove_below

    geom = hp.HopperGeometry(width=8.0, outlet=2.2)
    b = wg.ModelBuilder(materials=hp.paper_materials())
    pos, rad = hp.lattice_fill(geom, 60, np.random.default_rng(seed))
    b.add_grains(world=0, positions=pos, radii=rad, material=hp.GRAIN)
    hp.add_hopper(b, geom, world=0, lid=False, moving=False)
    hp.add_side_planes(b, geom)
    model = b.finalize("cpu", precision="float64", domain=(0.0, -30.0, geom.width, 20.0))
    sim = wg.Simulator(model, dt=1e-4, skin=0.1)
    import warp as wp

    exits = wp.zeros(1, dtype=wp.int32, device="cpu")
    for _ in range(150):
        sim.run(2000)
        remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=-1.0, exits=exits)
    v = sim.state.v.numpy()
    act = sim.control.grain_active.numpy() != 0
    assert act.sum() > 20 and np.abs(v[act]).max() < 1e-2, "the hopper should have clogged"
    x = sim.state.x.numpy()[act]
    r = model.grain_radius_np[act]
    arch = find_arch(x, r, model.wall_position_np, model.wall_radius_np, outlet_center=geom.width / 2)
    assert arch.spans and len(arch.grains) >= 2
    g = arch.grains
    tol = 1e-3
    for a_, b_ in zip(g[:-1], g[1:]):
        assert np.linalg.norm(x[a_] - x[b_]) < r[a_] + r[b_] + tol
    wall = model.wall_position_np
    left = wall[:, 0] < geom.width / 2
    assert (np.linalg.norm(wall[left] - x[g[0]], axis=1) < 0.5 + r[g[0]] + tol).any()
    assert (np.linalg.norm(wall[~left] - x[g[-1]], axis=1) < 0.5 + r[g[-1]] + tol).any()
    assert (x[g, 1] > 0.0).all() and len(arch.angles) == len(g) - 2
    assert ((arch.angles > 0) & (arch.angles < 360)).all()


def _dome(n=5, r=0.5, overlap=1e-3):
    """n touching grains of radius r on a circular arc (centres 2r - overlap apart), left to right."""
    step = 2 * r - overlap
    R = 3.0
    half = np.arcsin(step / (2 * R))
    th = np.pi / 2 + (np.arange(n)[::-1] - (n - 1) / 2) * 2 * half
    return np.c_[R * np.cos(th), R * np.sin(th)], np.full(n, r)


def test_an_arch_that_left_whole_slid_and_one_that_broke_collapsed():
    from warpgran.arches import CHAIN_GAP, UnclogMode, chain_gap, unclog_mode

    x, r = _dome()
    assert np.isclose(chain_gap(x, r), -1e-3)
    # the whole arch translated and turned a little: every bond holds -> slide
    c, s = np.cos(0.2), np.sin(0.2)
    moved = x @ np.array([[c, -s], [s, c]]) + [0.3, -2.0]
    assert unclog_mode(chain_gap(moved, r)) is UnclogMode.SLIDE
    # the top grain lifted 0.6 d1 off its neighbours -> collapse; a bond opened just past the threshold too
    broken = x.copy()
    broken[2, 1] += 0.6
    assert chain_gap(broken, r) > CHAIN_GAP and unclog_mode(chain_gap(broken, r)) is UnclogMode.COLLAPSE
    edge = x.copy()
    edge[4] += (edge[4] - edge[3]) / np.linalg.norm(edge[4] - edge[3]) * (CHAIN_GAP + 1e-3 + 1e-3)
    assert unclog_mode(chain_gap(edge, r)) is UnclogMode.COLLAPSE
    edge[4] -= (edge[4] - edge[3]) / np.linalg.norm(edge[4] - edge[3]) * 2e-3
    assert unclog_mode(chain_gap(edge, r)) is UnclogMode.SLIDE
    # arrays, with NaN for replicas that did not unclog
    np.testing.assert_array_equal(unclog_mode(np.array([np.nan, 0.0, 0.5])),
                                  [UnclogMode.NOT_RECORDED, UnclogMode.SLIDE, UnclogMode.COLLAPSE])
    with pytest.raises(ValueError, match="chain_gap"):
        chain_gap(x[:1], r[:1])
