"""``warpgran analyze`` on a small synthetic results file: every figure and the summary."""

import json

import numpy as np
import pytest

from warpgran.cli import main
from warpgran.io import ResultsWriter, read_results
from warpgran import stats


@pytest.fixture(scope="module")
def results_file(tmp_path_factory):
    """Two Gamma values, exponential unclogging times (some censored), and CTRW-like angle series for arches
    with N_phi = 3 and 5."""
    path = tmp_path_factory.mktemp("res") / "results.h5"
    rng = np.random.default_rng(0)
    with ResultsWriter(path, attrs={"scene": "synthetic"}) as w:
        for gamma, scale in ((2.8, 3000.0), (14.0, 300.0)):
            for k in range(60):
                t = rng.exponential(scale)
                t_max = 2000.0
                n_phi = 3 if k % 2 else 5
                series = None
                if k < 30:
                    frames = 1400
                    walk = stats.ctrw(1, frames - 1, 0.3, rng, dims=n_phi)[0]
                    series = 150.0 + 2.0 * walk
                    t = max(t, frames + 100.0)
                w.add_replica(gamma=gamma, outlet_width=4.2, unclog_time=np.nan if t > t_max else t,
                              censored=t > t_max, grains_left=900, arch_size=n_phi + 2, t_max=t_max, seed=k, pool_state=k, failed=False,
                              angles=np.full(n_phi, 150.0), series=series)
    return path


def test_results_round_trip(results_file):
    r = read_results(results_file)
    assert r["replicas"]["gamma"].size == 120
    assert np.isnan(r["replicas"]["unclog_time"][r["replicas"]["censored"]]).all()
    assert len(r["series"]) == 60 and r["series"][0].shape == (1400, 5) and r["series"][1].shape == (1400, 3)
    assert r["attrs"]["scene"] == "synthetic"


def test_analyze_writes_every_figure_and_the_summary(results_file, tmp_path, capsys):
    out = tmp_path / "analysis"
    assert main(["analyze", str(results_file), "--out", str(out), "--walkers", "300"]) == 0
    printed = capsys.readouterr().out
    assert "alpha_TAMSD" in printed and "wrote" in printed
    doc = json.loads((out / "summary.json").read_text())
    assert {g["gamma"] for g in doc["groups"]} == {2.8, 14.0}
    for g in doc["groups"]:
        assert g["n"] == 60 and 0 <= g["n_censored"] < 60
        assert set(g["arches"]) == {"3", "5"}
        for a in g["arches"].values():
            assert 0.0 < a["alpha_msd"] < 1.0 and a["eb_0.1_0.4"] > 0
    names = set(doc["figures"])
    assert {"ccdf.png", "pdf.png"} <= names
    for prefix in ("tamsd_gamma", "tamsd_vs_T_", "eb_", "msd_"):
        assert sum(n.startswith(prefix) for n in names) == 4
    for n in names:
        data = (out / n).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert (out / "summary.txt").read_text().count("\n") == 1 + 4


def test_analyze_refuses_a_missing_file(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "nope.h5")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_results_file_left_open_by_a_killed_run_is_readable(tmp_path):
    path = tmp_path / "killed.h5"
    w = ResultsWriter(path, attrs={"scene": "s"})
    for k in range(3):
        w.add_replica(gamma=14.0, outlet_width=4.2, unclog_time=10.0 * (k + 1), censored=False, grains_left=700,
                      arch_size=5, t_max=100.0, seed=k, pool_state=k, failed=False, angles=[150, 160, 170], series=np.ones((4, 3)) * k)
    # no close(): read it as another process would after a crash
    r = read_results(path)
    np.testing.assert_array_equal(r["replicas"]["unclog_time"], [10.0, 20.0, 30.0])
    assert sorted(r["series"]) == [0, 1, 2] and r["series"][2][0, 0] == 2.0
    w.close()


def _tiny_state(seed):
    from warpgran.pool import ClogState

    n = 3
    z = np.zeros((n, 2))
    return ClogState(seed=seed, outlet_width=4.2, x=z + 1.0, v=z, omega=np.zeros(n), f=z, torque=np.zeros(n),
                     radius=np.full(n, 0.5), mass=np.ones(n), material=np.zeros(n, np.int32),
                     plane_touch=np.zeros(n, np.int32), plane_history=np.zeros((n, 2, 2)),
                     contact_grain=np.zeros(0, np.int32), contact_partner=np.zeros(0, np.int32),
                     contact_history=np.zeros((0, 2)), pair_list="full", arch_grains=np.array([0, 1, 2]),
                     arch_angles=np.array([170.0]), time=100.0)


def test_several_files_and_running_replicas_make_one_ensemble(results_file, tmp_path, capsys):
    from pathlib import Path

    from warpgran.io import read_ensemble
    from warpgran.scene import load_scene

    scene = load_scene(Path(__file__).parents[1] / "scenes" / "hopper_small.toml")
    part = tmp_path / "part2.h5"
    with ResultsWriter(part, attrs={"scene": scene.text}) as w:
        first = w.add_pool([_tiny_state(1), _tiny_state(2)])
        w.add_replica(gamma=14.0, outlet_width=4.2, unclog_time=12.0, censored=False, grains_left=3, arch_size=3,
                      t_max=2000.0, seed=1, pool_state=first, failed=False, angles=np.array([170.0]), series=None)
        # the second state was still running when the run stopped: 3 periods in
        steps = int(round(3.0 / (scene.vibration.frequency * scene.numerics.dt)))
        w.save_checkpoints([(first + 1, 14.0, _tiny_state(2), steps, None)])
    one = read_results(results_file)
    both = read_ensemble([results_file, part])
    rep = both["replicas"]
    assert rep["gamma"].size == one["replicas"]["gamma"].size + 2
    assert rep["running"].sum() == 1 and rep["censored"][-1] and rep["t_max"][-1] == pytest.approx(3.0)
    assert rep["seed"][-1] == 2 and rep["arch_size"][-1] == 3 and np.isnan(rep["unclog_time"][-1])
    assert both["arch_angles"][-1, 0] == 170.0
    assert len(both["series"]) == len(one["series"])
    out = tmp_path / "analysis"
    assert main(["analyze", str(results_file), str(part), "--out", str(out), "--walkers", "200"]) == 0
    doc = json.loads((out / "summary.json").read_text())
    g14 = next(g for g in doc["groups"] if g["gamma"] == 14.0)
    assert g14["n"] == 62 and g14["n_running"] == 1


def test_analyze_a_file_with_no_unclogged_replica(tmp_path):
    path = tmp_path / "censored.h5"
    with ResultsWriter(path, attrs={"scene": "synthetic"}) as w:
        for k in range(3):
            w.add_replica(gamma=14.0, outlet_width=4.2, unclog_time=np.nan, censored=True, grains_left=900,
                          arch_size=5, t_max=10.0, seed=k, pool_state=k, failed=False, angles=np.full(3, 150.0),
                          series=None)
    assert main(["analyze", str(path), "--out", str(tmp_path / "a")]) == 0
    doc = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert doc["groups"][0]["n_censored"] == 3 and doc["groups"][0]["mean_unclog_time"] is None
