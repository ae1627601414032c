"""Every world is stopped alone: a world that goes bad inside a batch (a neighbour list over capacity, a grain
stepping through another, a deep overlap) is retired and reported with the value seen and the likely cause,
and every other world's trajectory is bitwise the one it has in a batch without the bad world."""

import math

import h5py
import numpy as np
import pytest

import warpgran as wg
from warpgran.guards import CAPACITY, ENERGY, NONFINITE, OVERLAP, PASS_THROUGH, Failure, WorldWatch, diagnose

DT, DT_CRIT = 1e-4, 5e-3  # dt 50x inside the critical step, as in the paper scene (54x)
DOMAIN = (0.0, -2.0, 10.0, 14.0)


def _materials():
    m = wg.MaterialTable(1)
    m.set(0, 0, wg.paper_grain_contact())
    return m


def _pile(seed):
    """24 grains (R = 0.5, 0.6) on a jittered lattice, close enough to collide at once, dropping onto the floor
    of a 10-wide box."""
    rng = np.random.default_rng(seed)
    ij = np.array([(i, j) for j in range(4) for i in range(6)], dtype=float)
    pos = np.column_stack([1.5 + 1.25 * ij[:, 0], 0.7 + 1.25 * ij[:, 1]]) + rng.uniform(-0.05, 0.05, (24, 2))
    return dict(positions=pos, radii=rng.choice([0.5, 0.6], 24), velocities=rng.normal(0.0, 2.0, (24, 2)))


def _crowded():
    """A grain with ten others around it at 1.0 (R = 0.5): ten partners in the list of one grain."""
    ring = [[5.0 + np.cos(a), 6.0 + np.sin(a)] for a in np.linspace(0.0, 2.0 * np.pi, 11)[:-1]]
    return dict(positions=np.vstack([[[5.0, 6.0]], ring]), radii=0.5, velocities=None)


def _fast():
    """A resting grain and one flying at it at 3e4: 6 radii per step at dt = 1e-4, through it in one step."""
    return dict(positions=[[5.0, 6.0], [2.3, 6.0]], radii=0.5, velocities=[[0.0, 0.0], [3.0e4, 0.0]])


def _collision():
    """Two grains 0.1 apart meeting head-on at 2 x 20: their contact overlaps by about 0.3 of a radius (elastic
    Hertz: 0.32) and opens again after about 140 steps, before the check at 200."""
    return dict(positions=[[4.45, 6.0], [5.55, 6.0]], radii=0.5, velocities=[[20.0, 0.0], [-20.0, 0.0]])


def _batch(worlds, *, capacity=12, pair_list=None, slot_major=None, max_overlap=0.2):
    b = wg.ModelBuilder(materials=_materials(), world_count=len(worlds))
    for w, grains in enumerate(worlds):
        b.add_grains(world=w, **grains)
    b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
    b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0))
    b.add_plane(point=(10.0, 0.0), normal=(-1.0, 0.0))
    model = b.finalize("cpu", domain=DOMAIN, pair_list=pair_list, slot_major=slot_major)
    sim = wg.Simulator(model, dt=DT, neighbor_capacity=capacity, skin=0.1, graph_steps=50)
    return sim, WorldWatch(sim, dt_crit=DT_CRIT, max_overlap=max_overlap)


def _run(sim, watch, checks, steps=100):
    failures = []
    for _ in range(checks):
        sim.run(steps)
        failures += watch.check()
    return failures


def _world(sim, w):
    sel = sim.model.grain_world_np == w
    return [a.numpy()[sel] for a in (sim.state.x, sim.state.v, sim.state.omega, sim.state.f)]


def _same_as_alone(sim, worlds, alone):
    """Worlds ``worlds`` of ``sim`` are bitwise worlds 0, 1, ... of ``alone``."""
    for k, w in enumerate(worlds):
        for a, b in zip(_world(sim, w), _world(alone, k)):
            assert np.array_equal(a, b)


@pytest.mark.parametrize("layout", [dict(), dict(pair_list="full", slot_major=True)], ids=["cpu", "cuda-layout"])
def test_capacity_overflow_retires_that_world_alone(layout):
    sim, watch = _batch([_pile(1), _crowded(), _pile(2)], capacity=8, **layout)
    failures = _run(sim, watch, 3)  # no CapacityError: the watch retires the world
    assert [(f.world, f.quantity) for f in failures] == [(1, "neighbour capacity")]
    f = failures[0]
    assert f.value == 10 and f.limit == 8 and 0 < f.step <= 100  # partners needed, slots; by the first check
    assert "crowded" in f.cause and "neighbor_capacity" in f.cause and math.isnan(f.suggested_dt)
    assert "neighbour capacity = 10 partners (limit 8)" in str(f) and "rerun" not in str(f)
    active = sim.control.grain_active.numpy()
    assert (active[sim.model.grain_world_np == 1] == 0).all() and (active[sim.model.grain_world_np != 1] == 1).all()
    alone, alone_watch = _batch([_pile(1), _pile(2)], capacity=8, **layout)
    assert _run(alone, alone_watch, 3) == []
    _same_as_alone(sim, [0, 2], alone)
    assert (sim.neighbors.overflowed() == 0).all()


def test_without_a_watch_capacity_overflow_still_raises():
    b = wg.ModelBuilder(materials=_materials(), world_count=2)
    for w, grains in enumerate([_pile(1), _crowded()]):
        b.add_grains(world=w, **grains)
    sim = wg.Simulator(b.finalize("cpu", domain=DOMAIN), dt=DT, neighbor_capacity=8, skin=0.1)
    with pytest.raises(wg.CapacityError, match=r"world 1 .* 10 partners .* capacity is 8 slots"):
        sim.run(2)


def test_one_step_pass_through_retires_that_world_alone():
    sim, watch = _batch([_pile(3), _pile(4), _fast()])
    failures = _run(sim, watch, 2)
    assert [(f.world, f.quantity) for f in failures] == [(2, "one-step displacement")]
    f = failures[0]
    # the fast grain's first step: 3e4 dt / R = 6 radii (a later step, after the collision, can only be faster)
    assert f.value >= 6.0 and f.limit == 1.0 and f.step == 100
    assert "at speed 3e+04" in f.cause
    assert "pass through a partner unseen" in f.cause and math.isnan(f.suggested_dt)
    alone, alone_watch = _batch([_pile(3), _pile(4)])
    assert _run(alone, alone_watch, 2) == []
    _same_as_alone(sim, [0, 1], alone)


def test_a_transient_deep_overlap_is_reported_with_the_overlap_seen():
    """The contact has opened by the check; the report gives the deepest overlap the force evaluations saw
    (the minimum distance over the steps, from a run without the watch), not the limit."""
    sim, watch = _batch([_pile(5), _collision()], max_overlap=0.2)
    failures = _run(sim, watch, 1, steps=200)
    assert [(f.world, f.quantity) for f in failures] == [(1, "overlap")]
    b = wg.ModelBuilder(materials=_materials(), world_count=1)
    b.add_grains(world=0, **_collision())
    ref = wg.Simulator(b.finalize("cpu", domain=DOMAIN), dt=DT, neighbor_capacity=12, skin=0.1, graph=False)
    deepest = 0.0
    for _ in range(200):
        x = ref.state.x.numpy()  # the positions the next force evaluation sees
        deepest = max(deepest, (1.0 - np.linalg.norm(x[0] - x[1])) / 0.5)
        ref.run(1)
    assert np.linalg.norm(np.diff(ref.state.x.numpy(), axis=0)) > 1.0  # opened again by the check
    assert 0.25 < deepest < 0.5 and failures[0].value == pytest.approx(deepest, rel=1e-12)
    assert failures[0].limit == 0.2 and "placed on top of each other" in failures[0].cause


def test_the_cause_suggests_a_smaller_dt_only_where_dt_plausibly_caused_it():
    far, near = dict(dt=1e-4, dt_crit=5e-3), dict(dt=2e-3, dt_crit=5e-3)  # 50x inside; above the safe 0.15
    for q in (OVERLAP, PASS_THROUGH, CAPACITY):
        cause, suggest = diagnose(q, 0.9, speed=3e4, capacity=8, **far)
        assert math.isnan(suggest) and "50x inside the estimated critical step" in cause
        cause, suggest = diagnose(q, 0.9, speed=3e4, capacity=8, **near)
        assert (suggest == pytest.approx(7.5e-4)  # min(dt/2, 0.15 dt_crit)
                and "above 0.15 of the estimated critical step" in cause)
    for q in (NONFINITE, ENERGY):  # the symptoms of an unstable integration: a smaller dt always offered
        assert diagnose(q, 2e3, **far)[1] == 0.5e-4 and diagnose(q, 2e3, **near)[1] == pytest.approx(7.5e-4)
    assert diagnose(OVERLAP, 0.9, dt=1e-4, dt_crit=None)[1] == 0.5e-4  # no estimate: dt cannot be ruled out
    f = Failure(world=3, step=1000, quantity="overlap", value=0.9, suggested_dt=math.nan, limit=0.587,
                cause="grains placed on top of each other")
    assert str(f) == ("world 3 stopped at step 1000: overlap = 0.9 of the smaller radius (limit 0.587); likely "
                      "cause: grains placed on top of each other")
    assert str(Failure(0, 5, "kinetic energy jump", 2e3, 5e-5, 1e3, "x")).endswith("= 2e+03x (limit 1e+03); "
                                                                                  "likely cause: x; rerun with "
                                                                                  "dt <= 5e-05")


def test_failures_record_their_cause_and_limit_also_in_an_older_file(tmp_path):
    from warpgran.io import ResultsWriter

    path = tmp_path / "r.h5"
    old = Failure(world=0, step=10, quantity="overlap", value=0.7, suggested_dt=5e-5)
    with ResultsWriter(path) as w:
        w.add_failure(old, seed=3, stage="pool")
    with h5py.File(path, "a") as f:  # a file written before failures had a cause and a limit
        del f["failures/cause"], f["failures/limit"]
    new = Failure(world=1, step=20, quantity="neighbour capacity", value=11, suggested_dt=math.nan, limit=8,
                  cause="grains crowded together")
    with ResultsWriter(path, resume=True) as w:
        w.add_failure(new, seed=4, stage="vibrate", replica=2)
    with h5py.File(path) as f:
        g = f["failures"]
        assert g["cause"][()].tolist() == [b"", b"grains crowded together"]
        assert np.isnan(g["limit"][0]) and g["limit"][1] == 8 and np.isnan(g["suggested_dt"][1])
        assert g["quantity"][()].tolist() == [b"overlap", b"neighbour capacity"] and g["seed"][()].tolist() == [3, 4]


@pytest.mark.slow
def test_a_crowded_replica_is_retired_and_its_neighbours_run_on(tmp_path):
    """In the protocol: a replica whose grains were placed on top of each other overflows its neighbour list at
    its first list build; it is reported failed (no CapacityError ends the batch), its slot goes on with the
    next replica, and the other replica is bitwise as alone."""
    import copy
    from pathlib import Path

    from warpgran.io import ResultsWriter
    from warpgran.protocol import Replica, make_pool, run_vibration
    from warpgran.scene import load_scene

    scene = load_scene(Path(__file__).parents[1] / "scenes" / "hopper_small.toml")
    states, _ = make_pool(scene, count=2, first_seed=1, slots=3, progress=None)
    crowded = copy.deepcopy(states[0])
    n = scene.numerics.neighbor_capacity + 2
    crowded.x[1:n + 1] = crowded.x[0] + 0.01 * np.arange(1, n + 1)[:, None]  # n grains on top of grain 0
    pool = [states[1], crowded]
    jobs = [Replica(1, 14.0, 3.0), Replica(0, 14.0, 3.0), Replica(0, 2.8, 3.0)]
    with ResultsWriter(tmp_path / "r.h5") as w:
        both = run_vibration(scene, pool, jobs, slots=2, record_angles=True, progress=None, writer=w)
    alone = run_vibration(scene, pool, jobs[1:2], slots=1, record_angles=True, progress=None)[0]
    fail = both[0]["failure"]
    assert both[0]["failed"] and fail.quantity == "neighbour capacity" and fail.value >= n
    assert fail.limit == scene.numerics.neighbor_capacity and "crowded" in fail.cause
    assert not both[1]["failed"] and np.array_equal(both[1]["series"], alone["series"])
    assert not both[2]["failed"]  # the failed slot took the next replica
    with h5py.File(tmp_path / "r.h5") as f:
        assert f["failures/quantity"][()].tolist() == [b"neighbour capacity"]
        assert b"crowded" in f["failures/cause"][0]
