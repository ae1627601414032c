"""The clog-unclog protocol on the small hopper scene (CPU): settle, open, clog, vibrate, unclog or censor; the
pool reused from a results file; the sweep over L."""

from pathlib import Path

import numpy as np
import pytest

from warpgran.cli import main
from warpgran.io import read_pool, read_results
from warpgran.protocol import Replica, flow_arrested, make_pool, run_vibration
from warpgran.scene import load_scene

SMALL = Path(__file__).parents[1] / "scenes" / "hopper_small.toml"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "results.h5"
    assert main(["run", str(SMALL), "--replicas", "3", "--gamma", "14", "--slots", "2", "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_small_hopper_clogs_and_strong_vibration_unclogs(small_run, capsys):
    res = read_results(small_run)
    rep = res["replicas"]
    assert rep["gamma"].size == 3  # three accepted clogs (rejected ones are listed in pool_rejected)
    scene = load_scene(SMALL)
    assert (rep["grains_left"] >= scene.protocol.min_grains).all()
    assert (rep["arch_size"] >= 2).all()
    unclogged = ~rep["censored"]
    assert unclogged.any()
    assert (rep["unclog_time"][unclogged] > 0).all() and (rep["unclog_time"][unclogged] < rep["t_max"][unclogged]).all()
    assert np.isnan(rep["unclog_time"][~unclogged]).all()
    assert res["attrs"]["scene"] == SMALL.read_text()
    pool = read_pool(small_run)
    assert sorted(rep["pool_state"]) == [0, 1, 2] and len(pool) == 3
    assert [pool[k].seed for k in rep["pool_state"]] == list(rep["seed"])
    assert [pool[k].grain_count for k in rep["pool_state"]] == list(rep["grains_left"])


@pytest.mark.slow
def test_the_pool_is_reused_across_gamma(small_run, tmp_path):
    """The states of a results file vibrated again: the same Gamma gives bitwise the same unclogging times
    (a replica is a function of its state and Gamma), and another Gamma runs from the same states."""
    out = tmp_path / "again.h5"
    assert main(["run", str(SMALL), "--pool", str(small_run), "--replicas", "3", "--gamma", "14", "20",
                 "--slots", "4", "--out", str(out)]) == 0
    first, again = read_results(small_run)["replicas"], read_results(out)["replicas"]
    sel = again["gamma"] == 14.0
    order_a = np.argsort(first["seed"])
    order_b = np.argsort(again["seed"][sel])
    assert np.array_equal(first["unclog_time"][order_a], again["unclog_time"][sel][order_b], equal_nan=True)
    assert sorted(again["seed"][~sel]) == sorted(first["seed"])


@pytest.mark.slow
def test_sweep_over_outlet_widths(tmp_path):
    out = tmp_path / "sweep.h5"
    assert main(["sweep", str(SMALL), "--outlet", "2.6", "2.2", "--replicas", "1", "--gamma", "8", "--t-max", "3",
                 "--record-angles", "--out", str(out)]) == 0
    res = read_results(out)
    rep = res["replicas"]
    assert sorted(rep["outlet_width"]) == [2.2, 2.6]
    pool = read_pool(out)
    assert sorted(s.outlet_width for s in pool) == [2.2, 2.6]
    for row in range(len(rep["gamma"])):
        series = res["series"][row]
        frames = 1 + round(rep["unclog_time"][row]) if not rep["censored"][row] else 4
        assert series.shape == (frames, rep["arch_size"][row] - 2)
        np.testing.assert_array_equal(series[0], res["arch_angles"][row, : rep["arch_size"][row] - 2])


@pytest.mark.slow
def test_resume_after_a_kill(small_run, tmp_path):
    """A run killed after its first replica: --resume keeps the pool and that replica, runs the two missing
    ones (bitwise as in the whole run) and, asked for one more replica, makes one more clogged state from the
    next fill seed."""
    import shutil

    import h5py

    out = tmp_path / "killed.h5"
    shutil.copy(small_run, out)
    with h5py.File(out, "r+") as f:  # as if killed after the first replica
        for name in f["replicas"]:
            ds = f["replicas"][name]
            ds.resize((1,) + ds.shape[1:])
    assert main(["run", str(SMALL), "--replicas", "4", "--gamma", "14", "--slots", "4", "--resume",
                 "--out", str(out)]) == 0
    whole, resumed = read_results(small_run)["replicas"], read_results(out)["replicas"]
    assert len(resumed["seed"]) == 4 and sorted(resumed["pool_state"]) == [0, 1, 2, 3]
    pool = read_pool(out)
    assert len(pool) == 4 and pool[3].seed > max(p.seed for p in pool[:3])
    for k in range(3):
        a = whole["unclog_time"][whole["pool_state"] == k]
        b = resumed["unclog_time"][resumed["pool_state"] == k]
        assert np.array_equal(a, b, equal_nan=True)
    # a file of another scene is not resumed
    other = tmp_path / "other.toml"
    other.write_text(SMALL.read_text().replace("t_max_periods = 500.0", "t_max_periods = 400.0"))
    assert main(["run", str(other), "--resume", "--out", str(out)]) == 2


@pytest.mark.slow
def test_fill_seeds_resume_fills_only_the_seeds_not_tried(small_run, tmp_path):
    """--fill-seeds K on a file whose pool came from seeds 1 .. 3: only seed 4 is filled, every accepted clog
    is vibrated, the finished replicas are kept."""
    import shutil

    import h5py

    out = tmp_path / "more.h5"
    shutil.copy(small_run, out)
    before = read_results(small_run)["replicas"]
    tried = sorted(p.seed for p in read_pool(small_run))
    with h5py.File(small_run, "r") as f:
        tried = sorted(tried + [int(s) for s in f["pool_rejected/seed"][()]])
    assert main(["run", str(SMALL), "--fill-seeds", str(max(tried) + 1), "--gamma", "14", "--slots", "2",
                 "--resume", "--out", str(out)]) == 0
    pool = read_pool(out)
    with h5py.File(out, "r") as f:
        rejected = [int(s) for s in f["pool_rejected/seed"][()]]
    assert sorted([p.seed for p in pool] + rejected) == list(range(1, max(tried) + 2))
    after = read_results(out)["replicas"]
    assert sorted(after["pool_state"]) == list(range(len(pool)))
    n = len(before["seed"])  # the finished replicas are kept as they were
    np.testing.assert_array_equal(after["unclog_time"][:n], before["unclog_time"])
    np.testing.assert_array_equal(after["pool_state"][:n], before["pool_state"])


def test_bad_outlet_is_refused(capsys):
    assert main(["sweep", str(SMALL), "--outlet", "9.5", "--out", "never.h5"]) == 2
    assert "hopper" in capsys.readouterr().err


@pytest.mark.slow
def test_short_t_max_censors(small_run):
    scene = load_scene(SMALL)
    pool = read_pool(small_run)
    res = run_vibration(scene, pool, [Replica(k, 2.8, 2.0) for k in range(len(pool))], slots=2, progress=None)
    assert all(r["censored"] and np.isnan(r["unclog_time"]) and r["t_max"] == 2.0 for r in res)


@pytest.mark.slow
def test_replay_reproduces_the_unclogging(small_run):
    """A replica replayed from its pool state alone (another slot capacity, batch and start step) unclogs at
    the same check: no grain below the outlet one period before its recorded time, at least one at it."""
    from warpgran.events import count_below
    from warpgran.protocol import replay

    import warp as wp

    rep = read_results(small_run)["replicas"]
    k = int(np.flatnonzero(~rep["censored"])[0])
    state = read_pool(small_run)[int(rep["pool_state"][k])]
    t = float(rep["unclog_time"][k])
    below = []
    count = wp.zeros(1, dtype=wp.int32)
    for _, sim in replay(load_scene(SMALL), state, float(rep["gamma"][k]), [t - 1.0, t]):
        count_below(sim.model, sim.state, sim.control, y_line=0.0, count=count)
        below.append(int(count.numpy()[0]))
    assert below[0] == 0 and below[1] >= 1


@pytest.mark.slow
def test_a_long_replay_says_how_far_it_is(small_run, monkeypatch):
    """replay with progress: with the progress clock advanced 11 s at every reading, a line at each period's check
    saying the periods replayed of the last frame's and the next frame's time; the frames are the same as
    without it (the observer only reads the clock)."""
    import io

    import warpgran.runloop as runloop
    from warpgran.protocol import replay

    rep = read_results(small_run)["replicas"]
    state = read_pool(small_run)[int(rep["pool_state"][0])]
    scene = load_scene(SMALL)
    plain = [sim.state.x.numpy().copy() for _, sim in replay(scene, state, float(rep["gamma"][0]), [1.0, 3.0])]
    clock = iter(range(0, 10**6, 11))
    monkeypatch.setattr(runloop.time, "perf_counter", lambda: float(next(clock)))
    stream = io.StringIO()
    said = [sim.state.x.numpy().copy() for _, sim in replay(scene, state, float(rep["gamma"][0]), [1.0, 3.0],
                                                             progress=stream)]
    assert all(a.tobytes() == b.tobytes() for a, b in zip(plain, said))
    lines = [ln for ln in stream.getvalue().splitlines() if "periods (next frame" in ln]
    assert lines[0].startswith(" replay: 1/3  periods (next frame at 1)")
    assert lines[-1].startswith(" replay: 3/3  periods (next frame at 3)")


@pytest.mark.slow
def test_render_cli(small_run, tmp_path, capsys):
    from PIL import Image

    out, gif = tmp_path / "snap.png", tmp_path / "lapse.gif"
    assert main(["render", str(small_run), "--replica", "0", "--frame", "0", "2", "--size", "320x200",
                 "--out", str(out), "--gif", str(gif), "--frames", "3", "--gif-size", "160x120",
                 "--vtp", str(tmp_path / "vtk")]) == 0
    assert Image.open(out).size == (320, 200)
    assert Image.open(gif).n_frames == 3
    assert (tmp_path / "vtk" / "frame.pvd").is_file()
    assert main(["render", str(small_run), "--replica", "99"]) == 2
    assert "--replica 99: " in capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.slow
def test_time_limit_then_resume(small_run, tmp_path, capsys):
    """--time-limit 0 stops at the first check and saves the running replicas; --resume finishes them with the
    unclogging times of the uninterrupted run."""
    out = tmp_path / "limited.h5"
    args = ["run", str(SMALL), "--pool", str(small_run), "--replicas", "3", "--gamma", "14", "--slots", "3",
            "--out", str(out)]
    assert main(args + ["--time-limit", "0"]) == 0
    assert "continue with --resume" in capsys.readouterr().err
    assert len(read_results(out)["replicas"]["gamma"]) == 0
    assert main(args + ["--resume"]) == 0
    whole, resumed = read_results(small_run)["replicas"], read_results(out)["replicas"]
    assert sorted(resumed["seed"]) == sorted(whole["seed"])
    a, b = np.argsort(whole["seed"]), np.argsort(resumed["seed"])
    assert np.array_equal(whole["unclog_time"][a], resumed["unclog_time"][b], equal_nan=True)


@pytest.mark.slow
def test_precision_override_is_recorded_and_kept_on_resume(small_run, tmp_path, capsys):
    """--precision mixed runs the scene's pool states in mixed precision and says so in the file; resuming that
    file in the scene's own precision (float64) is refused, naming the precision to pass."""
    out = tmp_path / "mixed.h5"
    args = ["run", str(SMALL), "--pool", str(small_run), "--replicas", "2", "--gamma", "14", "--slots", "2",
            "--t-max", "2", "--out", str(out)]
    assert main(args + ["--precision", "mixed"]) == 0
    res = read_results(out)
    assert res["attrs"]["precision"] == "mixed"
    assert len(res["replicas"]["gamma"]) == 2
    assert main(args + ["--replicas", "3", "--resume"]) == 2
    assert "written in precision mixed" in capsys.readouterr().err


def test_flow_arrest_rule():
    """Clogged: no exit for longer than clog_time with a low kinetic energy, or for longer than clog_time_max
    whatever the energy (a ringing arch); otherwise the world still flows."""
    prot = load_scene(SMALL).protocol  # clog_time 5, clog_time_max 50, clog_kinetic_energy 1e-3
    low, high = 0.5 * prot.clog_kinetic_energy, 5.0 * prot.clog_kinetic_energy
    assert not flow_arrested(prot, 0.9 * prot.clog_time, low)
    assert flow_arrested(prot, 1.1 * prot.clog_time, low)
    assert not flow_arrested(prot, 1.1 * prot.clog_time, high)
    assert not flow_arrested(prot, 0.9 * prot.clog_time_max, high)
    assert flow_arrested(prot, 1.1 * prot.clog_time_max, high)


@pytest.mark.slow
def test_a_ringing_clog_is_accepted_after_clog_time_max():
    """With a kinetic-energy threshold no pile can reach, a world that stopped flowing is still taken as clogged
    once no grain has left for clog_time_max (without that bound the pool would never finish): the same arrested
    pile as the quiet clog of that seed, with the same grains and arch."""
    scene = load_scene(SMALL)
    quiet, _ = make_pool(scene, count=1, first_seed=1, slots=1, progress=None)
    prot = scene.protocol.model_copy(update={"clog_kinetic_energy": 1e-30, "clog_time_max": 8.0})
    ringing, _ = make_pool(scene.model_copy(update={"protocol": prot}), count=1, first_seed=1, slots=1,
                           progress=None)
    assert len(ringing) == 1 and ringing[0].seed == 1
    ke = 0.5 * float((ringing[0].mass[:, None] * ringing[0].v**2).sum())
    assert ke > prot.clog_kinetic_energy
    assert ringing[0].grain_count == quiet[0].grain_count
    assert np.array_equal(ringing[0].arch_grains, quiet[0].arch_grains)


@pytest.mark.slow
def test_counters_add_up_each_batchs_work(tmp_path):
    """``counters``: a one-world pool batch runs exactly until its clog (its steps are the clog's time over dt),
    a vibration batch censored at 2 periods is the setup step plus two periods, and a second batch adds to the
    same dict."""
    from conftest import tiny_scene

    scene = load_scene(tiny_scene(tmp_path))
    pool_work, vib_work = {}, {}
    states, _ = make_pool(scene, seed_count=1, slots=1, progress=None, counters=pool_work)
    assert len(states) == 1
    assert pool_work["batches"] == 1 and pool_work["worlds"] == 1
    assert pool_work["steps"] == round(states[0].time / scene.numerics.dt)
    launched = pool_work["grain_steps"] // pool_work["steps"]
    assert launched * pool_work["steps"] == pool_work["grain_steps"] and launched >= states[0].grain_count
    assert pool_work["rebuilds"] >= 1 and pool_work["build_seconds"] > 0
    for k in (1, 2):
        res = run_vibration(scene, states, [Replica(0, 14.0, 2.0)], slots=1, progress=None, counters=vib_work)
        assert res[0]["censored"]
        assert vib_work["batches"] == k
        assert vib_work["steps"] == k * (1 + 2 * scene.steps_per_period)
        assert vib_work["grain_steps"] == vib_work["steps"] * states[0].grain_count
        assert vib_work["rebuilds"] >= 2 * k  # the setup's and at least one at each check
        assert vib_work["build_seconds"] > 0
