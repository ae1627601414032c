"""Clogged states and recycling: capture and load continue a world's dynamics, the pool survives HDF5, and a
recycled replica's result does not depend on its slot or batch (bitwise)."""

from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import settled_hopper

import warpgran as wg
from warpgran import hopper as hp
from warpgran.errors import ConfigError
from warpgran.io import read_pool, write_pool
from warpgran.pool import build_slots, capture_state, load_state
from warpgran.protocol import Replica, make_pool, run_vibration
from warpgran.scene import load_scene

SCENES = Path(__file__).parents[1] / "scenes"


def _opened_hopper(pair_list, slot_major=None):
    """The settled paper hopper (float64, no vibration) with its lid removed and 300 steps of flow."""
    model = settled_hopper(precision="float64", amplitude=0.0, pair_list=pair_list, slot_major=slot_major)
    geom = hp.HopperGeometry(width=20.0, outlet=4.2)
    lid_pos = hp.lid_wall_particles(geom)
    lid = np.isin(np.round(model.wall_position_np, 9).view([("x", "f8"), ("y", "f8")]).ravel(),
                  np.round(lid_pos, 9).view([("x", "f8"), ("y", "f8")]).ravel())
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100)
    sim.run(100)
    sim.remove_wall_particles(np.flatnonzero(lid))
    sim.run(300)
    return sim, lid


@pytest.mark.parametrize("pair_list,slot_major", [("half", False), ("full", False), ("full", True)])
def test_loaded_state_continues_the_world(pair_list, slot_major):
    """Also in the CUDA layout (full list, slot-major storage), run here on the CPU."""
    scene = load_scene(SCENES / "hopper_paper.toml")
    scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"precision": "float64"})})
    sim, lid = _opened_hopper(pair_list, slot_major)
    st = capture_state(sim, 0, exclude_walls=lid)
    assert st.contact_grain.size > 1000 and (st.plane_touch != 0).any()
    n = st.grain_count

    def run_slot(state):
        model = build_slots(scene, slots=2, capacity=n + 7, pair_list=pair_list, slot_major=slot_major)
        s = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100)
        s.control.grain_active.zero_()
        s.setup()
        load_state(s, 1, state)
        s.run(400)
        g0 = n + 7
        assert (s.control.grain_active.numpy()[:g0] == 0).all()
        return s.state.x.numpy()[g0:g0 + n]

    sim.request_rebuild([0])  # the loaded world is rebuilt too; the list order still differs (other grid)
    sim.run(400)
    x_ref = sim.state.x.numpy()[sim.control.grain_active.numpy() != 0]
    err = np.abs(run_slot(st) - x_ref).max()
    assert err < 1e-11
    # the springs matter: without them the same continuation is off by far more than rounding
    st.contact_history[:] = 0.0
    st.plane_history[:] = 0.0
    bare_err = np.abs(run_slot(st) - x_ref).max()
    assert bare_err > 1e3 * max(err, 1e-15)


def test_pool_hdf5_round_trip_and_layouts(tmp_path):
    sim, lid = _opened_hopper("half")
    a = capture_state(sim, 0, exclude_walls=lid, seed=7, outlet_width=4.2, arch_grains=[3, 5, 9],
                      arch_angles=[120.0])
    sim.run(100)
    b = capture_state(sim, 0, exclude_walls=lid, seed=8, outlet_width=4.2, arch_grains=[1, 2], arch_angles=[])
    with h5py.File(tmp_path / "p.h5", "w") as f:
        write_pool(f, [a])
        write_pool(f, [b])
    back = read_pool(tmp_path / "p.h5")
    assert len(back) == 2
    for orig, got in zip((a, b), back):
        for name in ("x", "v", "omega", "f", "torque", "radius", "mass", "material", "plane_touch", "plane_history",
                     "contact_grain", "contact_partner", "contact_history", "arch_grains", "arch_angles"):
            assert np.array_equal(getattr(orig, name), getattr(got, name)), name
        assert (got.seed, got.outlet_width, got.pair_list) == (orig.seed, orig.outlet_width, orig.pair_list)
    # half -> full -> half gives the same contacts; the full list holds every grain pair twice
    g, p, h = a.contacts_for("full")
    n = a.grain_count
    assert (p < n).sum() == 2 * (a.contact_partner < n).sum()
    full = type(a)(**{**a.__dict__, "contact_grain": g, "contact_partner": p, "contact_history": h,
                      "pair_list": "full"})
    g2, p2, h2 = full.contacts_for("half")
    key = np.lexsort((p2, g2))
    key0 = np.lexsort((a.contact_partner, a.contact_grain))
    assert np.array_equal(g2[key], a.contact_grain[key0]) and np.array_equal(h2[key], a.contact_history[key0])
    assert read_pool(tmp_path / "p.h5", outlet_width=3.0) == []


@pytest.fixture(scope="module")
def small_pool():
    scene = load_scene(SCENES / "hopper_small.toml")
    states, rejected = make_pool(scene, count=2, first_seed=1, slots=3, progress=None)
    return scene, states, rejected


@pytest.mark.slow
def test_pool_states_are_clogged_and_batch_independent(small_pool):
    scene, states, rejected = small_pool
    assert len(states) == 2 and [s.seed for s in states] == sorted(s.seed for s in states)
    for s in states:
        assert s.grain_count >= scene.protocol.min_grains
        assert len(s.arch_grains) >= 2 and len(s.arch_angles) == len(s.arch_grains) - 2
        assert (s.x[:, 1] > -1.0).all()
    # the clog that came last, made alone, is the same state bit for bit: the batch had deactivated the world
    # that clogged before it (its grains left every kernel), which must not touch the others
    last, first = max(states, key=lambda s: s.time), min(states, key=lambda s: s.time)
    assert first.time < last.time
    alone, _ = make_pool(scene, count=1, first_seed=last.seed, slots=1, progress=None)
    for name in ("x", "v", "omega", "f", "torque", "contact_history", "plane_history"):
        assert np.array_equal(getattr(alone[0], name), getattr(last, name)), name


@pytest.mark.slow
def test_pool_of_fill_seeds_keeps_the_accepted_clogs_of_those_seeds(small_pool):
    scene, states, rejected = small_pool
    last = states[-1].seed
    got, rej = make_pool(scene, seed_count=last, first_seed=1, slots=last, progress=None)
    assert [s.seed for s in got] == [s.seed for s in states] and rej == rejected
    for name in ("x", "v", "omega", "contact_history"):
        assert np.array_equal(getattr(got[-1], name), getattr(states[-1], name)), name
    with pytest.raises(ConfigError, match="exactly one of count"):
        make_pool(scene, count=1, seed_count=1, progress=None)


@pytest.mark.slow
def test_recycled_replica_is_bitwise_slot_independent(small_pool):
    scene, states, _ = small_pool
    # float64 (the pool's float32 states are loaded exactly), where a wall phase rounded differently at another
    # start step would show
    scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"precision": "float64"})})
    target = Replica(1, 14.0, 12.0)
    alone = run_vibration(scene, states, [target], slots=1, record_angles=True, progress=None)[0]
    # 32 slots: slot 17's first replica is censored after one period, so the target (the 33rd) goes there
    batch = [Replica(k % 2, 2.8, 12.0) for k in range(32)]
    batch[17] = Replica(0, 14.0, 1.0)
    res = run_vibration(scene, states, batch + [target], slots=32, record_angles=True, progress=None)
    recycled = res[32]
    assert recycled["slot"] == 17 and alone["slot"] == 0
    assert len(recycled["series"]) == len(alone["series"]) > 2
    assert np.array_equal(recycled["series"], alone["series"])  # every period's arch angles, bit for bit
    assert recycled["censored"] == alone["censored"]
    assert np.array_equal(recycled["unclog_time"], alone["unclog_time"], equal_nan=True)
    # and the angles moved: the comparison is not of a frozen state
    assert np.abs(np.diff(alone["series"], axis=0)).max() > 0


@pytest.mark.slow
def test_a_failing_replica_is_reported_and_its_neighbours_run_on(small_pool, tmp_path):
    import copy

    from warpgran.io import ResultsWriter, read_results

    scene, states, _ = small_pool
    broken = copy.deepcopy(states[0])
    broken.x[5] = broken.x[6] + 0.05  # two grains on top of each other: the watch stops this replica
    pool = [states[1], broken]
    jobs = [Replica(0, 14.0, 6.0), Replica(1, 14.0, 6.0)]
    with ResultsWriter(tmp_path / "r.h5") as w:
        both = run_vibration(scene, pool, jobs, slots=2, record_angles=True, progress=None, writer=w)
    alone = run_vibration(scene, pool, jobs[:1], slots=1, record_angles=True, progress=None)[0]
    assert both[1]["failed"] and both[1]["failure"].quantity == "overlap" and not both[1]["censored"]
    assert not both[0]["failed"] and np.array_equal(both[0]["series"], alone["series"])
    # it failed at its first look: the last look at which it was sound is its start, so it is censored at 0
    assert both[1]["healthy_until"] == 0.0 and np.isnan(both[0]["healthy_until"])
    res = read_results(tmp_path / "r.h5")
    assert res["replicas"]["failed"].tolist() == [False, True] or res["replicas"]["failed"].tolist() == [True, False]
    rows = res["replicas"]
    assert (rows["healthy_until"][rows["failed"]].tolist() == [0.0]
            and np.isnan(rows["healthy_until"][~rows["failed"]]).all())
    import h5py

    with h5py.File(tmp_path / "r.h5") as f:
        assert f["failures/quantity"][0] == b"overlap" and f["failures/stage"][0] == b"vibrate"


@pytest.mark.slow
def test_a_failed_replica_is_followed_up_to_its_last_sound_look(small_pool, monkeypatch):
    """The watch stops a replica at its fourth look (one period apart): it was sound and clogged at the third, so
    its row says healthy_until = 3 periods, the time an analysis censors it at; its neighbour runs on unchanged."""
    from warpgran.guards import Failure, WorldWatch

    scene, states, _ = small_pool
    jobs = [Replica(0, 2.8, 6.0), Replica(1, 2.8, 6.0)]
    alone = run_vibration(scene, states, jobs[:1], slots=1, record_angles=True, progress=None)[0]
    real_check, looks = WorldWatch.check, []

    def check(self):
        found = real_check(self)
        looks.append(self.sim.steps)
        if len(looks) == 4:  # world 1 retired at its fourth look, as the watch would on a bad value
            found = found + [Failure(world=1, step=self.sim.steps, quantity="overlap", value=0.9, suggested_dt=1e-5)]
        return found

    monkeypatch.setattr(WorldWatch, "check", check)
    both = run_vibration(scene, states, jobs, slots=2, record_angles=True, progress=None)
    assert both[1]["failed"] and not both[1]["censored"] and np.isnan(both[1]["unclog_time"])
    assert both[1]["healthy_until"] == 3.0 and both[1]["t_max"] == 6.0
    assert len(both[1]["series"]) == 1 + 3  # the start and the three sound looks; none at the failing one
    assert np.isnan(both[0]["healthy_until"]) and np.array_equal(both[0]["series"], alone["series"])


@pytest.mark.slow
def test_checkpointed_replica_continues_bitwise(small_pool):
    """Stopped after 4 checks and continued from its checkpoint (in another batch, at another step), a
    replica's angle series and unclogging are bitwise those of the uninterrupted run."""
    scene, states, _ = small_pool
    job = [Replica(1, 14.0, 12.0)]
    whole = run_vibration(scene, states, job, slots=1, record_angles=True, progress=None)[0]
    checks = iter(range(100))
    saved = {}
    part = run_vibration(scene, states, [Replica(0, 2.8, 12.0)] + job, slots=2, record_angles=True, progress=None,
                         should_stop=lambda: next(checks) >= 3,
                         on_checkpoint=lambda k, st, n, ser, cost: saved.__setitem__(k, (st, n, ser)))
    assert part == [None, None] and sorted(saved) == [0, 1] and saved[1][1] == 4000
    rest = run_vibration(scene, states, [Replica(0, 5.6, 3.0), job[0]], slots=1, record_angles=True,
                         progress=None, resume_from={1: saved[1]})[1]
    assert np.array_equal(rest["series"], whole["series"])
    assert np.array_equal(rest["unclog_time"], whole["unclog_time"], equal_nan=True)


def test_a_pool_batchs_failures_are_recorded_once_across_an_interrupt_and_a_resume(tmp_path):
    """Fill worlds the watch stops (too few neighbour slots) are written with their batch: an interrupted batch
    records none (its seeds are filled again), the finished one records each seed once, with its L, and a run
    resumed after it fills none of them again (a failed seed counts as tried)."""
    from conftest import tiny_scene

    from warpgran.io import ResultsWriter, read_failures
    from warpgran.sweep import run_outlet

    scene = load_scene(tiny_scene(tmp_path))
    scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"neighbor_capacity": 11})})
    out = tmp_path / "r.h5"
    kw = dict(gammas=[14.0], fill_seeds=4, seed=1, slots=4, log=None, progress=None, check_steps=1000)
    with ResultsWriter(out, attrs={"scene": scene.text}) as w:
        assert run_outlet(w, scene, interrupted=lambda: True, **kw) == ([], True)
    assert read_failures(out)["seed"].size == 0
    for _ in range(2):  # the run, then a resume of the finished pool
        with ResultsWriter(out, resume=True) as w:
            run_outlet(w, scene, **kw)
    f = read_failures(out)
    assert sorted(f["seed"].tolist()) == [1, 2, 3, 4] and set(f["stage"]) == {"pool"}
    assert np.all(f["outlet_width"] == scene.hopper.outlet)
