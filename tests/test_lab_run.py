"""``warpgran lab`` end to end on the tiny scene: every clogged state of a pool under every waveform, the walls' cost
in every row, the sine the scene's vibration bitwise, a lab stopped and resumed bitwise the uninterrupted one,
``warpgran analyze`` ranking it, and what is refused in one line before anything is written."""

import json
import re
import shutil

import numpy as np
import pytest
from conftest import three_waveform_lab, tiny_scene

from warpgran.cli import main
from warpgran.io import RESULTS_FIELDS, read_ensemble, read_results

LAB = three_waveform_lab(8.0)


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A pool of the tiny scene's fill seeds 1-3, the lab file, and the lab run on them uninterrupted."""
    d = tmp_path_factory.mktemp("lab")
    scene = tiny_scene(d)
    pool = d / "pool.h5"
    assert main(["run", str(scene), "--fill-seeds", "3", "--gamma", "14", "--t-max", "8", "--out", str(pool)]) == 0
    text = d / "lab.toml"
    text.write_text(LAB)
    whole = d / "whole.h5"
    assert main(["lab", str(scene), "--pool", str(pool), "--waveforms", str(text), "--slots", "4",
                 "--out", str(whole)]) == 0
    return d, scene, pool, text, whole


def _refused(capsys, args, match):
    """The command exits with status 2 and one line on stderr that matches ``match``."""
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert re.search(match, err) and "\n" not in err, err


def _rows(res):
    rep = res["replicas"]
    order = np.lexsort((rep["pool_state"], rep["waveform"]))
    return {k: rep[k][order] for k in RESULTS_FIELDS}


@pytest.mark.slow
def test_every_state_under_every_waveform_with_its_cost(lab):
    d, scene, pool, text, whole = lab
    res = read_results(whole)
    rep = res["replicas"]
    states = len(read_results(pool)["replicas"]["pool_state"])  # the pool run vibrated each state once
    assert len(rep["waveform"]) == 3 * states
    assert sorted(zip(rep["waveform"].tolist(), rep["pool_state"].tolist())) == [
        (w, p) for w in range(3) for p in range(states)]
    assert [w["name"] for w in json.loads(res["attrs"]["waveforms"])] == ["sine", "taps", "noise"]
    assert res["attrs"]["lab"] == LAB
    ok = ~rep["failed"]
    for k in ("wall_work", "rms_acceleration", "peak_acceleration", "peak_velocity"):
        assert np.isfinite(rep[k][ok]).all(), k
    assert (rep["wall_work"][ok] > 0).all()  # the walls feed the grains more than they take back
    sine = rep["waveform"] == 0
    # whole periods of a sine: its RMS acceleration is Gamma (SPEC §1), its peak Gamma sqrt(2)
    assert np.allclose(rep["rms_acceleration"][sine & ok], 14.0, rtol=1e-9)
    assert np.allclose(rep["peak_acceleration"][sine & ok], 14.0 * np.sqrt(2.0), rtol=1e-9)
    # the lab's sine is the scene's vibration: the pool's own run at Gamma = 14 unclogged the same states at the
    # same times, bit for bit
    ref = read_results(pool)["replicas"]
    order = np.argsort(ref["pool_state"])
    mine = np.flatnonzero(sine)[np.argsort(rep["pool_state"][sine])]
    assert rep["unclog_time"][mine].tobytes() == ref["unclog_time"][order].tobytes()
    assert rep["unclog_gap"][mine].tobytes() == ref["unclog_gap"][order].tobytes()


@pytest.mark.slow
def test_a_lab_stopped_and_resumed_is_the_uninterrupted_lab(lab):
    d, scene, pool, text, whole = lab
    out = d / "stopped.h5"
    args = ["lab", str(scene), "--pool", str(pool), "--waveforms", str(text), "--slots", "4", "--out", str(out)]
    assert main(args + ["--time-limit", "0"]) == 0  # every running replica checkpointed at the first check
    part = read_ensemble([out])["replicas"]
    running = part["running"]
    assert running.any() and np.isfinite(part["wall_work"][running]).all()
    assert main(args + ["--resume"]) == 0
    a, b = _rows(read_results(out)), _rows(read_results(whole))
    for k in RESULTS_FIELDS:
        assert a[k].tobytes() == b[k].tobytes(), k


@pytest.mark.slow
def test_analyze_ranks_the_waveforms(lab, capsys):
    d, scene, pool, text, whole = lab
    out = d / "analysis"
    assert main(["analyze", str(whole), "--out", str(out)]) == 0
    summary = json.loads((out / "lab.json").read_text())
    assert {w["name"] for w in summary["waveforms"]} == {"sine", "taps", "noise"}
    assert (out / "lab_frontier.png").stat().st_size > 0 and (out / "lab_median_vs_acceleration.png").stat().st_size > 0
    _refused(capsys, ["analyze", str(whole), str(pool), "--out", str(d / "mixed")],
             "not of one lab")  # a lab and a run pooled: other wall motions


@pytest.mark.slow
def test_what_a_lab_refuses_before_writing(lab, capsys):
    d, scene, pool, text, whole = lab
    other = d / "other.toml"
    other.write_text(LAB.replace("modes = 8", "modes = 9"))
    _refused(capsys, ["lab", str(scene), "--pool", str(pool), "--waveforms", str(other), "--out", str(whole),
                      "--resume"],
             "written by warpgran lab with another lab file")
    run = d / "run.h5"
    shutil.copy(pool, run)
    _refused(capsys, ["lab", str(scene), "--pool", str(pool), "--waveforms", str(text), "--out", str(run), "--resume"],
             "written by warpgran run, not by warpgran lab")
    big = d / "big.toml"
    big.write_text(LAB.replace("gamma = 14.0", "amplitude = 0.5"))
    out = d / "never.h5"
    _refused(capsys, ["lab", str(scene), "--pool", str(pool), "--waveforms", str(big), "--out", str(out)],
             "waveform 'sine': its walls move up to 0.5 d1.*numerics.skin = 0.2")
    assert not out.exists()
    _refused(capsys, ["lab", str(scene), "--pool", str(pool), "--out", str(out)],
             "--waveforms")


@pytest.mark.slow  # measured 4-12 s
def test_analyze_finds_the_best_waveform_of_a_synthetic_lab_file(tmp_path, capsys):
    """A lab file written by warpgran.io's writer with known answers: 60 states whose unclogging times under
    waveform w are exponential with rate z_s lambda_w (a frailty z_s per state), censored at 50 periods, and
    wall work proportional to the time at a power per waveform. ``warpgran analyze`` must rank the fastest first
    and resolve it against the slowest, and find the cheapest first on the work scale."""
    from warpgran.io import ResultsWriter
    from warpgran.waveforms import lab_from_text

    waves = lab_from_text(LAB).waveforms
    rates, power = [0.05, 0.2, 0.08], [1.0, 8.0, 0.5]  # taps fastest; noise cheapest per period
    rng = np.random.default_rng(5)
    attrs = {"scene": "synthetic", "steps_per_period": 1000, "lab": LAB,
             "waveforms": json.dumps([w.describe() for w in waves])}
    path = tmp_path / "synthetic.h5"
    with ResultsWriter(path, attrs=attrs) as w:
        for s in range(60):
            z = rng.lognormal(0.0, 0.5)
            for k in range(3):
                t = rng.exponential(1.0 / (z * rates[k]))
                done = t < 50.0
                w.add_replica(gamma=14.0, outlet_width=2.6, unclog_time=np.ceil(t) if done else np.nan,
                              censored=not done, grains_left=100, arch_size=4, t_max=50.0, seed=s + 1, pool_state=s,
                              failed=False, waveform=k, wall_work=power[k] * min(np.ceil(t), 50.0),
                              rms_acceleration=14.0, peak_acceleration=20.0, peak_velocity=0.3)
    out = tmp_path / "analysis"
    assert main(["analyze", str(path), "--out", str(out)]) == 0
    summary = json.loads((out / "lab.json").read_text())
    assert summary["ranking"]["rmst"][0] == "taps" and summary["ranking"]["rmst"][-1] == "sine"
    assert summary["ranking"]["p_within_median_budget"][0] == "noise"
    pair = next(p for p in summary["pairs"] if {p["a"], p["b"]} == {"sine", "taps"})
    assert pair["resolved"] and pair["faster"] == "taps"
    assert "taps" in capsys.readouterr().out


@pytest.mark.slow
def test_a_lab_replica_is_replayed_under_its_own_waveform(lab):
    """The replay of a lab row (what warpgran render draws) follows the row's waveform from the stored lab file, in
    the file's precision: its arch angles at each period are bitwise those of the lab's own run of that replica
    (recorded here), for a row of the taps and one of the noise; the sine at their nominal Gamma (what render
    drew before) is not."""
    from warpgran.arches import opening_angles
    from warpgran.io import read_pool, replica_scene
    from warpgran.protocol import Replica, replay, run_vibration

    d, scene, pool, text, whole = lab
    res = read_results(whole)
    rep, states = res["replicas"], read_pool(whole)
    for w in (1, 2):  # taps, noise
        k = int(np.flatnonzero(rep["waveform"] == w)[0])
        sc, waveforms = replica_scene(res["attrs"], rep, k)
        assert [wf.name for wf in waveforms] == ["sine", "taps", "noise"]
        st = states[int(rep["pool_state"][k])]
        ran = run_vibration(sc, [st], [Replica(0, float(rep["gamma"][k]), 3.0, waveform=w)], slots=1,
                            record_angles=True, progress=None, waveforms=waveforms)[0]["series"]
        seen = [opening_angles(sim.state.x.numpy().astype(np.float64)[st.arch_grains])
                for _, sim in replay(sc, st, float(rep["gamma"][k]), [1.0, 2.0, 3.0], waveforms=waveforms, waveform=w)]
        assert np.array_equal(np.asarray(seen), np.asarray(ran)[1:4]), w
        sine = [opening_angles(sim.state.x.numpy().astype(np.float64)[st.arch_grains])
                for _, sim in replay(sc, st, float(rep["gamma"][k]), [3.0])]
        assert not np.array_equal(sine[0], np.asarray(ran)[3])
