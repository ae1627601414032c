"""``warpgran analyze`` on small synthetic results files: every figure and the summary, and the small or odd
ensembles (short series, one arch, all censored or failed, NaN angles, ...) that must give notes, not crashes."""

import json
import math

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
                              censored=t > t_max, grains_left=900, arch_size=n_phi + 2, t_max=t_max, seed=k,
                              pool_state=k, failed=False, angles=np.full(n_phi, 150.0), series=series)
    return path


def test_results_round_trip(results_file):
    r = read_results(results_file)
    assert r["replicas"]["gamma"].size == 120
    assert np.isnan(r["replicas"]["unclog_time"][r["replicas"]["censored"]]).all()
    assert len(r["series"]) == 60 and r["series"][0].shape == (1400, 5) and r["series"][1].shape == (1400, 3)
    assert r["attrs"]["scene"] == "synthetic"


@pytest.mark.slow  # 11 s on 2 cores (measured 2026-12-17)
def test_analyze_writes_every_figure_and_the_summary(results_file, tmp_path, capsys):
    out = tmp_path / "analysis"
    assert main(["analyze", str(results_file), "--out", str(out), "--reference-batches", "2"]) == 0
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
    assert {"ccdf.png", "pdf.png", "arch_sizes.png"} <= names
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
    w = ResultsWriter(path, attrs={"scene": "s"}, interval=0.0)  # commit after every replica (--commit-every 0)
    for k in range(3):
        w.add_replica(gamma=14.0, outlet_width=4.2, unclog_time=10.0 * (k + 1), censored=False, grains_left=700,
                      arch_size=5, t_max=100.0, seed=k, pool_state=k, failed=False, angles=[150, 160, 170],
                      series=np.ones((4, 3)) * k)
    # no close(): read it as another process would after a crash
    r = read_results(path)
    np.testing.assert_array_equal(r["replicas"]["unclog_time"], [10.0, 20.0, 30.0])
    assert sorted(r["series"]) == [0, 1, 2] and r["series"][2][0, 0] == 2.0
    w.close()
    # with the default interval, replicas come in at the next commit at the latest (here: close)
    w = ResultsWriter(tmp_path / "throttled.h5", attrs={"scene": "s"})
    w.add_replica(gamma=14.0, outlet_width=4.2, unclog_time=10.0, censored=False, grains_left=700, arch_size=5,
                  t_max=100.0, seed=0, pool_state=0, failed=False)
    assert len(read_results(tmp_path / "throttled.h5")["replicas"]["gamma"]) == 0
    w.close()
    assert len(read_results(tmp_path / "throttled.h5")["replicas"]["gamma"]) == 1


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


@pytest.mark.slow  # 10 s on 2 cores (measured 2026-12-17)
def test_several_files_and_running_replicas_make_one_ensemble(results_file, tmp_path, capsys):
    from pathlib import Path

    from warpgran.io import read_ensemble
    from warpgran.scene import load_scene

    scene = load_scene(Path(__file__).parents[1] / "scenes" / "hopper_small.toml")
    part = tmp_path / "part2.h5"
    with ResultsWriter(part, attrs={"scene": scene.text}) as w:
        # fill seeds of their own (a part of the same ensemble: the reader refuses a replica counted twice)
        first = w.add_pool([_tiny_state(1001), _tiny_state(1002)])
        w.add_replica(gamma=14.0, outlet_width=4.2, unclog_time=12.0, censored=False, grains_left=3, arch_size=3,
                      t_max=2000.0, seed=1001, pool_state=first, failed=False, angles=np.array([170.0]), series=None)
        # the second state was still running when the run stopped: 3 periods in
        steps = int(round(3.0 / (scene.vibration.frequency * scene.numerics.dt)))
        w.save_checkpoints([(first + 1, 14.0, _tiny_state(1002), steps, None)])
    one = read_results(results_file)
    both = read_ensemble([results_file, part])
    rep = both["replicas"]
    assert rep["gamma"].size == one["replicas"]["gamma"].size + 2
    assert rep["running"].sum() == 1 and rep["censored"][-1] and rep["t_max"][-1] == pytest.approx(3.0)
    assert rep["seed"][-1] == 1002 and rep["arch_size"][-1] == 3 and np.isnan(rep["unclog_time"][-1])
    assert both["arch_angles"][-1, 0] == 170.0
    assert len(both["series"]) == len(one["series"])
    out = tmp_path / "analysis"
    assert main(["analyze", str(results_file), str(part), "--out", str(out), "--reference-batches", "2"]) == 0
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


# -- small and odd ensembles: analyze must never crash, and must say why a number or a figure is missing -------
def _walk(rng, frames, n_phi, step=1.5):
    """Arch angles (degrees) as a Gaussian random walk from 150: (frames, n_phi)."""
    return 150.0 + np.cumsum(rng.normal(0.0, step, (frames, n_phi)), axis=0)


def test_an_arch_ensembles_analysis_says_each_stage(monkeypatch):
    """One line as each stage of _arch_analysis starts (the TAMSD, the alpha fits, the MSD, the two CTRW
    references) and the CTRW reference's batches at most every 10 s: with the clock advanced 11 s at every
    reading, each batch's line too."""
    from warpgran import analyze as an

    rng = np.random.default_rng(3)
    series = [_walk(rng, 4000, 2, step=0.5) for _ in range(12)]
    lines = []
    an._arch_analysis(series, np.full(12, 4200.0), 100, np.random.default_rng(0), 2, (100, 2000), (), 2,
                      log=lines.append)
    stages = [line.split(" [")[0] for line in lines]
    assert stages[0].startswith("TAMSD of 12 arches on ") and stages[1].startswith("alpha_TAMSD fits")
    assert stages[2] == "MSD and its fit"
    assert stages[3:] == ["CTRW reference, independent jumps: 2 twins of every arch",
                          "CTRW reference, common jumps: 2 twins of every arch"]
    clock = iter(range(0, 10**6, 11))
    monkeypatch.setattr(an.time, "perf_counter", lambda: float(next(clock)))
    lines.clear()
    an._arch_analysis(series, np.full(12, 4200.0), 100, np.random.default_rng(0), 2, (100, 2000), (), 2,
                      log=lines.append)
    assert [line.split(" [")[0] for line in lines if "batch" in line] == [
        f"CTRW reference, {j} jumps: batch {b}/2" for j in ("independent", "common") for b in (1, 2)]


def _results(path, replicas):
    """A results file of ``replicas`` (dicts of the fields that differ from a plain unclogged replica of the
    small scene: Gamma = 14, L = 2.6, t_max = 500 periods)."""
    with ResultsWriter(path, attrs={"scene": "synthetic"}) as w:
        for k, r in enumerate(replicas):
            fields = dict(gamma=14.0, outlet_width=2.6, unclog_time=np.nan, censored=False, grains_left=200,
                          arch_size=4, t_max=500.0, seed=k, pool_state=k, failed=False, series=None)
            fields.update(r)
            w.add_replica(angles=None, **fields)
    return path


def _analyze(tmp_path, replicas, **kwargs):
    """analyze() on a file of ``replicas``; checks what holds for every ensemble and returns (summary.json as
    read back, summary.txt, output folder)."""
    from warpgran.analyze import analyze

    out = tmp_path / "analysis"
    res = analyze(_results(tmp_path / "results.h5", replicas), out,
                  reference_batches=kwargs.pop("reference_batches", 2), **kwargs)
    doc = _check_outputs(out)
    assert doc == json.loads(json.dumps(res["summary"]))
    return doc, (out / "summary.txt").read_text(), out


def _strict_json(text):
    def refuse(name):
        raise AssertionError(f"summary.json holds {name}: not JSON")

    return json.loads(text, parse_constant=refuse)


def _check_outputs(out):
    """summary.json is strict JSON; every null has its reason in ``<key>_note``; no error bar is 0; every figure
    named exists as a PNG, three for the unclogging times and arch sizes and four per (group, N_phi);
    summary.txt has a row per (group, N_phi) and no 'nan'."""
    doc = _strict_json((out / "summary.json").read_text())
    assert "figures_note" not in doc  # the second, final write

    def walk(d, where):
        for key, v in d.items():
            if key == "arches":  # one dict of numbers per N_phi
                for n_phi, a in v.items():
                    walk(a, f"{where}/N_phi={n_phi}")
                continue
            # a null, or a map or list of numbers (quantiles, EB of the model, median interval) with a null in it
            if v is None or (isinstance(v, (dict, list)) and None in (v.values() if isinstance(v, dict) else v)):
                note = d.get(f"{key}_note")
                assert isinstance(note, str) and note, f"{where}/{key} is null with no {key}_note"
            if key.endswith("_err") or key.endswith("_se"):
                assert v is None or (math.isfinite(v) and v > 0), f"{where}/{key} = {v}: an error bar must be > 0"

    walk({k: v for k, v in doc.items() if k != "groups"}, "top")
    expected = {"ccdf.png", "pdf.png", "arch_sizes.png"}
    rows = 0
    for g in doc["groups"]:
        walk(g, f"Gamma={g['gamma']:g}")
        rows += max(1, len(g["arches"]))
        for n_phi in g["arches"]:
            tag = f"gamma{g['gamma']:g}_L{g['outlet_width']:g}_nphi{n_phi}"
            expected |= {f"{p}_{tag}.png" for p in ("tamsd", "tamsd_vs_T", "eb", "xi_by_T", "angles", "msd")}
    assert set(doc["figures"]) == expected
    for name in expected:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(doc["figure_notes"]) <= expected
    table = (out / "summary.txt").read_text()
    assert table.count("\n") == 1 + rows and "nan" not in table.lower()
    return doc


def _notes(doc, figure):
    return " | ".join(doc["figure_notes"].get(figure, []))


SMALL_SCENE_TIMES = (23, 38, 52, 67, 79, 118)
"""Unclogging times (periods) like a short ``--record-angles`` run of scenes/hopper_small.toml at Gamma = 14
(mean 43-52 periods over 24-48 fill seeds, docs/accuracy.md): most within 20-80 periods, and, as an
exponential-like tail of that mean gives about one replica in eight, one beyond the 100-period margin."""

SMALL_SCENE_N_PHI = (2, 3, 4, 3, 4, 3)
"""Their arch sizes N_phi (the small scene's arches have 4-5 grains on average, docs/accuracy.md)."""


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
@pytest.mark.parametrize("margin", [100, 10])
@pytest.mark.slow  # 5 s on 2 cores (measured 2026-12-17)
def test_a_short_record_angles_run_of_the_small_scene(tmp_path, margin):
    """Problem 1: the T grid of such a run started at T = 2 (no lag < T/2) and the TAMSD figure failed on a log
    axis of NaNs, before summary.json was written: with the default margin for N_phi = 3 (only its 118-period
    arch has a T grid, T = 2 .. 18), with --margin 10 (what a short run asks for) for N_phi = 2 (one
    24-frame series, T = 2 .. 13). Both crashed before the fix."""
    rng = np.random.default_rng(7)
    replicas = [dict(unclog_time=float(t), arch_size=n_phi + 2, series=_walk(rng, t + 1, n_phi))
                for t, n_phi in zip(SMALL_SCENE_TIMES, SMALL_SCENE_N_PHI)]
    doc, table, out = _analyze(tmp_path, replicas, margin=margin)
    (g,) = doc["groups"]
    assert g["n"] == 6 and g["n_censored"] == 0 and g["median_unclog_time"] == 52.0
    assert {k: a["n_arches"] for k, a in g["arches"].items()} == {"2": 1, "3": 3, "4": 2}
    if margin == 100:
        # T = 10 .. 18 (from T_MIN now), one arch alive for T + 100
        a = g["arches"]["3"]
        assert "too few T for a fit" in a["alpha_tamsd_note"] and a["alpha_tamsd_err"] is None
        assert "too few arches for a TAMSD (n = 1, need >= 2)" in _notes(doc, "tamsd_gamma14_L2.6_nphi3.png")
        for n_phi in ("2", "4"):
            assert "series too short for a TAMSD" in g["arches"][n_phi]["note"]
            assert "need >= 112" in _notes(doc, f"tamsd_gamma14_L2.6_nphi{n_phi}.png")
    else:
        a = g["arches"]["2"]
        assert a["alpha_msd"] is not None and "a bootstrap over 1 arch" in a["alpha_msd_err_note"]
        assert "too few arches for a TAMSD (n = 1, need >= 2)" in _notes(doc, "tamsd_gamma14_L2.6_nphi2.png")
        assert all(g["arches"][n_phi]["alpha_msd_err"] is not None for n_phi in ("3", "4"))


def test_summary_is_written_before_the_figures(tmp_path, monkeypatch):
    from warpgran import analyze as module

    def broken(*args):
        raise RuntimeError("a figure failed")

    monkeypatch.setattr(module, "_figures", broken)
    rng = np.random.default_rng(1)
    path = _results(tmp_path / "r.h5", [dict(unclog_time=40.0, series=_walk(rng, 41, 2))])
    with pytest.raises(RuntimeError, match="a figure failed"):
        module.analyze(path, tmp_path / "a")
    doc = _strict_json((tmp_path / "a" / "summary.json").read_text())
    assert doc["groups"][0]["n"] == 1 and doc["figures"] == [] and "not written yet" in doc["figures_note"]
    assert (tmp_path / "a" / "summary.txt").read_text().count("\n") == 2


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
def test_groups_where_every_replica_failed_or_is_censored(tmp_path):
    rng = np.random.default_rng(2)
    replicas = (
        # Gamma = 2.8: the numerical watch stopped every replica
        [dict(gamma=2.8, failed=True) for _ in range(2)]
        # Gamma = 5: every replica censored at t_max = 200, angle series all the way
        + [dict(gamma=5.0, censored=True, t_max=200.0, series=_walk(rng, 201, 2)) for _ in range(3)]
        # Gamma = 8: one of four unclogged, so the survival never falls to 0.5
        + [dict(gamma=8.0, unclog_time=30.0)] + [dict(gamma=8.0, censored=True, t_max=100.0) for _ in range(3)]
    )
    doc, table, out = _analyze(tmp_path, replicas, margin=10)
    failed, censored, most = doc["groups"]
    assert failed["n"] == 0 and failed["n_failed"] == 2 and failed["median_unclog_time"] is None
    assert "every replica failed" in failed["median_unclog_time_note"] and failed["arches"] == {}
    assert censored["n"] == censored["n_censored"] == 3
    assert censored["mean_unclog_time"] is None and censored["median_unclog_time"] is None
    assert "not reached: no replica unclogged (all 3 censored)" in censored["median_unclog_time_note"]
    assert set(censored["quantiles_unclog_time"].values()) == {None}
    # censored arches are observed up to t_max: their angle series are analysed with that lifetime
    assert censored["arches"]["2"]["alpha_msd"] is not None
    assert most["median_unclog_time"] is None and most["quantiles_unclog_time"]["0.1"] == 30.0
    assert "median not reached: the Kaplan-Meier survival stays above 0.5, too many replicas censored (3 of 4)" \
        in most["median_unclog_time_note"]
    assert most["quantiles_unclog_time"]["0.5"] is None and "0.5" in most["quantiles_unclog_time_note"]
    # RMST up to the smallest t_max (100): 30 at S = 1, then 70 at S = 3/4; one event gives no error
    assert most["restricted_mean_tmax"] == 100.0 and most["restricted_mean_unclog_time"] == pytest.approx(82.5)
    assert most["restricted_mean_se"] is None and "1 unclogging event(s) up to tau = 100, need >= 2" \
        in most["restricted_mean_se_note"]
    assert most["median_ci"][1] is None and "upper limit not reached" in most["median_ci_note"]
    assert censored["restricted_mean_unclog_time"] == 200.0 and censored["restricted_mean_se"] is None
    assert failed["restricted_mean_unclog_time"] is None and "every replica failed" in failed[
        "restricted_mean_unclog_time_note"]
    rows = [line.split() for line in table.splitlines()[1:]]
    header = table.splitlines()[0].split()
    median, mean = header.index("median_t"), header.index("mean_uncl")
    assert [r[median] for r in rows] == ["-", "-", "-"] and [r[mean] for r in rows] == ["-", "-", "30"]
    assert "no unclogged replica" not in _notes(doc, "ccdf.png")  # Gamma = 8 has one
    assert "Γ=5, L=2.6: too few distinct unclogging times for a PDF (n = 0" in _notes(doc, "pdf.png")


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
def test_a_failed_replica_is_censored_at_its_last_sound_look(tmp_path):
    """Events at 1 and 3, a replica the watch stopped after its sound look at 2 (planned t_max 5), one censored at
    5: the failed one is at risk up to 2, so S = 3/4 after 1 and 3/8 after 3, and the restricted mean up to tau = 5
    is 1 + 2 (3/4) + 2 (3/8) = 3.25 (3.0 with it left out, 3.5 with it censored at its planned 5). The same rows in
    a file without the follow-up column leave it out, said in a note."""
    replicas = [dict(unclog_time=1.0, t_max=5.0), dict(unclog_time=3.0, t_max=5.0),
                dict(failed=True, healthy_until=2.0, t_max=5.0), dict(censored=True, t_max=5.0)]
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    doc, table, _ = _analyze(tmp_path / "a", replicas)
    (g,) = doc["groups"]
    assert (g["n"], g["n_censored"], g["n_failed"], g["n_failed_censored"]) == (4, 2, 1, 1)
    assert g["restricted_mean_tmax"] == 5.0 and g["restricted_mean_unclog_time"] == pytest.approx(3.25, rel=1e-12)
    assert g["median_unclog_time"] == 3.0 and "n_failed_left_out" not in g
    header, row = (line.split() for line in table.splitlines()[:2])
    assert row[header.index("failed")] == "1" and row[header.index("cens")] == "2"

    old = [dict(r, healthy_until=np.nan) if r.get("failed") else r for r in replicas]
    doc, _, _ = _analyze(tmp_path / "b", old)
    (g,) = doc["groups"]
    assert ((g["n"], g["n_failed"], g["n_failed_left_out"]) == (3, 1, 1)
            and "healthy_until" in g["n_failed_left_out_note"])
    assert g["restricted_mean_unclog_time"] == pytest.approx(3.0, rel=1e-12)


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
def test_only_censored_replicas_draw_notes_on_the_unclogging_figures(tmp_path):
    doc, _, _ = _analyze(tmp_path, [dict(censored=True, t_max=50.0) for _ in range(2)])
    # drawn all the same: S = 1 up to t_max is information (nothing unclogged before it)
    assert "Γ=14, L=2.6: no replica unclogged (all 2 censored): S = 1 up to t = 50" in _notes(doc, "ccdf.png")
    g = doc["groups"][0]
    assert g["restricted_mean_unclog_time"] == 50.0 and g["restricted_mean_tmax"] == 50.0
    assert g["restricted_mean_se"] is None and "0 unclogging event(s)" in g["restricted_mean_se_note"]
    assert g["median_ci"] == [None, None] and "limits not reached" in g["median_ci_note"]
    assert "too few distinct unclogging times for a PDF (n = 0, need >= 2)" in _notes(doc, "pdf.png")


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
def test_a_single_replica(tmp_path):
    rng = np.random.default_rng(3)
    doc, table, out = _analyze(tmp_path, [dict(unclog_time=300.0, series=_walk(rng, 301, 3), arch_size=5)],
                               margin=10)
    (g,) = doc["groups"]
    a = g["arches"]["3"]
    assert g["median_unclog_time"] == 300.0 and a["n_arches"] == 1
    # one arch: no ensemble TAMSD, and a bootstrap over it would give a spread of 0
    assert a["alpha_tamsd"] is None and "too few T for a fit" in a["alpha_tamsd_note"]
    assert a["alpha_msd"] is not None and a["alpha_msd_err"] is None
    assert "a bootstrap over 1 arch resamples nothing" in a["alpha_msd_err_note"]
    assert a["eb_0.1_0.4"] is None
    assert "too few arches for a TAMSD (n = 1, need >= 2)" in _notes(doc, "tamsd_gamma14_L2.6_nphi3.png")
    assert "too few arches for a TAMSD at any T" in _notes(doc, "tamsd_vs_T_gamma14_L2.6_nphi3.png")
    assert "no EB" in _notes(doc, "eb_gamma14_L2.6_nphi3.png")
    assert "too few distinct unclogging times for a PDF (n = 1, need >= 2)" in _notes(doc, "pdf.png")
    assert "msd_gamma14_L2.6_nphi3.png" not in doc["figure_notes"]
    assert f"{a['alpha_msd']:.3f}±-" in table


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
@pytest.mark.slow  # 5 s on 2 cores (measured 2026-12-17)
def test_odd_arches_and_angle_series(tmp_path):
    rng = np.random.default_rng(4)
    part_nan = _walk(rng, 151, 3)
    part_nan[40:, 1] = np.nan
    replicas = [
        dict(arch_size=1, unclog_time=40.0, series=np.zeros((41, 0))),  # N_phi = -1
        dict(arch_size=2, unclog_time=50.0, series=np.zeros((51, 0))),  # N_phi = 0: no angle
        # N_phi = 3: one frame before the collapse frame, only the collapse frame, all NaN, NaN from frame 40
        # on, and two whole series (every series ends with the collapse frame, which the analysis drops)
        dict(arch_size=5, unclog_time=1.0, series=_walk(rng, 2, 3)),
        dict(arch_size=5, unclog_time=0.0, series=_walk(rng, 1, 3)),
        dict(arch_size=5, unclog_time=70.0, series=np.full((71, 3), np.nan)),
        dict(arch_size=5, unclog_time=150.0, series=part_nan),
        dict(arch_size=5, unclog_time=200.0, series=_walk(rng, 201, 3)),
        dict(arch_size=5, unclog_time=250.0, series=_walk(rng, 251, 3)),
        # N_phi = 4: a single series of one frame before the collapse
        dict(arch_size=6, unclog_time=1.0, series=_walk(rng, 2, 4)),
    ]
    doc, table, out = _analyze(tmp_path, replicas, margin=10)
    (g,) = doc["groups"]
    assert set(g["arches"]) == {"-1", "0", "3", "4"}
    for n_phi in ("-1", "0"):
        assert "has no angle to follow" in g["arches"][n_phi]["note"]
        assert "has no angle" in _notes(doc, f"msd_gamma14_L2.6_nphi{n_phi}.png")
    a = g["arches"]["3"]
    assert a["n_arches"] == 4  # the all-NaN series is left out, the partly NaN one cut at frame 40
    assert "1 series left out: not 3 finite angle columns" in a["series_note"]
    assert "1 series left out: no frame before the collapse frame" in a["series_note"]
    assert "1 series cut before their first frame with a non-finite angle" in a["series_note"]
    assert a["alpha_msd"] is not None and a["alpha_msd_err"] is not None
    one = g["arches"]["4"]
    assert one["n_arches"] == 1 and "series too short for a TAMSD: the longest has 1 frames" in one["note"]
    assert "no positive MSD at t >= 1: the longest series has 1 frames" in _notes(doc, "msd_gamma14_L2.6_nphi4.png")


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
def test_identical_replicas(tmp_path):
    """Equal unclogging times and equal angle series: every bootstrap resample is the same ensemble, so its
    spread (0) is no error bar; equal times have no PDF."""
    series = _walk(np.random.default_rng(5), 301, 2)
    doc, table, out = _analyze(tmp_path, [dict(unclog_time=300.0, series=series) for _ in range(3)], margin=10)
    (g,) = doc["groups"]
    a = g["arches"]["2"]
    assert g["median_unclog_time"] == 300.0 and g["quantiles_unclog_time"]["0.1"] == 300.0
    assert a["alpha_tamsd"] is not None and a["alpha_msd"] is not None
    assert a["alpha_tamsd_err"] is None and "or all gave the same one" in a["alpha_tamsd_err_note"]
    assert a["alpha_msd_err"] is None
    assert a["eb_0.1_0.4"] == pytest.approx(0.0, abs=1e-12)  # identical arches: no ergodicity breaking
    assert "too few distinct unclogging times for a PDF (n = 1, need >= 2)" in _notes(doc, "pdf.png")
    assert g["restricted_mean_unclog_time"] == 300.0 and g["restricted_mean_se"] is None
    assert "its Greenwood-type variance is 0" in g["restricted_mean_se_note"]
    # S falls from 1 to 0 at 300: no replica left at risk, the upper limit undefined (lifelines: [300, 300])
    assert g["median_ci"] == [300.0, None]
    assert "upper limit undefined: no replica left at risk after t = 300" in g["median_ci_note"]
    assert "not reached" not in g["median_ci_note"]
    header, row = (line.split() for line in table.splitlines()[:2])
    assert row[header.index("median_95%CI")] == "[300,-]"


def test_no_error_bar_from_a_bootstrap_that_measures_nothing():
    rng = np.random.default_rng(6)
    walks = [_walk(rng, 200, 2) for _ in range(6)]
    for trajs in ([walks[0]], [walks[0]] * 4):  # one arch; identical arches
        alpha, err = stats.fit_alpha_msd(trajs, (1, 100), resamples=20, rng=rng)
        assert np.isfinite(alpha) and np.isnan(err)
    alpha, err = stats.fit_alpha_msd(walks, (1, 100), resamples=20, rng=rng)
    assert np.isfinite(alpha) and err > 0
    # too short for the range: NaN, not a crash in the least-squares fit
    assert np.isnan(stats.fit_alpha_msd([w[:2] for w in walks], (5, 100), resamples=5, rng=rng)[0])


def test_bootstrap_error_needs_enough_finite_resamples():
    rng = np.random.default_rng(8)
    # the statistic exists only for resamples that draw item 0 three times or more (about 8 % of them)
    rare = lambda sel: float(sel.mean()) if (sel == 0).sum() >= 3 else np.nan  # noqa: E731
    assert np.isnan(stats.bootstrap_se(rare, 10, rng, 50))
    assert stats.bootstrap_se(lambda sel: float(sel.mean()), 10, rng, 50) > 0


# -- what the unclogging figures and numbers show under censoring ---------------------------------------------
def _lifelines_km(times, censored):
    lifelines = pytest.importorskip("lifelines")
    return lifelines.KaplanMeierFitter(alpha=0.05).fit(times, event_observed=~np.asarray(censored, bool))


def test_ccdf_curve_is_the_kaplan_meier_step_function():
    """The arrays the CCDF figure draws (steps-post) are S(t) of lifelines' KaplanMeierFitter at every time,
    events, censoring times and between, from S = 1 at the start to the last observed time."""
    from warpgran.analyze import ccdf_curve

    rng = np.random.default_rng(40)
    times = np.round(rng.exponential(300.0, 250))  # ties
    censored = rng.random(250) < 0.12
    km = stats.kaplan_meier(times, censored)
    ref = _lifelines_km(times, censored)
    t, s, lo, hi = ccdf_curve(km)
    assert t[0] == 0.0 and s[0] == 1.0 and t[-1] == times.max()
    sf = ref.survival_function_.iloc[:, 0]
    grid = np.unique(np.concatenate([sf.index.values, sf.index.values + 0.5, [0.0, 1e-3]]))
    grid = grid[grid <= times.max()]
    drawn = s[np.searchsorted(t, grid, side="right") - 1]  # what steps-post draws at each time
    np.testing.assert_allclose(drawn, ref.survival_function_at_times(grid).values, rtol=1e-12)
    ci = ref.confidence_interval_
    at = np.searchsorted(t, ci.index.values, side="right") - 1
    np.testing.assert_allclose(lo[at], ci.iloc[:, 0].values, rtol=1e-6)
    np.testing.assert_allclose(hi[at], ci.iloc[:, 1].values, rtol=1e-6)
    # the example: 4 replicas, nothing censored, S = 0.75 after the first (the old curve drew 1.0)
    t, s, _, _ = ccdf_curve(stats.kaplan_meier([10.0, 20.0, 30.0, 40.0]), 5.0)
    np.testing.assert_array_equal(t, [5, 10, 20, 30, 40, 40])
    np.testing.assert_array_equal(s, [1.0, 0.75, 0.5, 0.25, 0.0, 0.0])
    # nothing unclogged: the flat S = 1 up to the censoring time; events at or before the start are in S(start)
    t, s, _, _ = ccdf_curve(stats.kaplan_meier([50.0, 50.0], [True, True]), 1.0)
    np.testing.assert_array_equal(t, [1.0, 50.0])
    np.testing.assert_array_equal(s, [1.0, 1.0])
    t, s, _, _ = ccdf_curve(stats.kaplan_meier([0.0, 4.0, 8.0, 8.0], [False, False, False, True]), 1.0)
    np.testing.assert_array_equal(t, [1.0, 4.0, 8.0, 8.0])
    np.testing.assert_array_equal(s, [0.75, 0.5, 0.25, 0.25])


def _geometric_rmst(tau: int, m: float) -> float:
    """RMST(tau) of T = ceil(X), X exponential of mean m (S(t) = exp(-floor(t)/m)), integer tau:
    sum_{k=0}^{tau-1} exp(-k/m)."""
    return float(np.exp(-np.arange(tau) / m).sum())


UNCLOG_GROUPS = ((14.0, 40.0, 200.0), (2.8, 300.0, 300.0))
"""(Gamma, mean m of the exponential, t_max) of the known-answer groups: about 1 % and 37 % censored."""


@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
@pytest.mark.slow  # 4 s on 2 cores (measured 2026-12-17)
def test_unclogging_numbers_and_arch_sizes_have_their_known_answers(tmp_path, monkeypatch):
    """150 clogged states per L = 3.5 and 4.2, each vibrated at Gamma = 14 and 2.8 (unclogging times
    T = ceil(X), X exponential, censored at t_max) and 20 states of L = 4.2 at Gamma = 1 that all stay clogged.
    Per group: the median and its interval are lifelines', and the exact median ceil(m ln 2) lies within 3
    standard errors (from the interval's width); the RMST is lifelines' and within 3 se of the exact
    sum_{k<tau} exp(-k/m) at tau = t_max; the plain mean of the unclogged, biased low, falls 3 se below it at
    37 % censored. Arch sizes: one count per state (not per replica), N_phi = 1 .. 5 in turn. The CCDF figure
    draws every group, the fully censored one too, with the arrays of ccdf_curve."""
    from warpgran import analyze as module

    drawn = []
    original = module.ccdf_curve
    monkeypatch.setattr(module, "ccdf_curve", lambda km, start=0.0: drawn.append((km, original(km, start)))
                        or drawn[-1][1])
    rng = np.random.default_rng(41)
    replicas, per_group = [], {}
    for L in (3.5, 4.2):
        for k in range(150):
            for gamma, m, t_max in UNCLOG_GROUPS:
                t = float(np.ceil(rng.exponential(m)))
                replicas.append(dict(gamma=gamma, outlet_width=L, seed=k, arch_size=3 + k % 5, t_max=t_max,
                                     censored=t > t_max, unclog_time=np.nan if t > t_max else t))
                per_group.setdefault((gamma, L), []).append((min(t, t_max), t > t_max))
    replicas += [dict(gamma=1.0, outlet_width=4.2, seed=1000 + k, arch_size=7, t_max=300.0, censored=True)
                 for k in range(20)]
    doc, table, out = _analyze(tmp_path, replicas)
    groups = {(g["gamma"], g["outlet_width"]): g for g in doc["groups"]}
    assert len(groups) == 5
    from lifelines.utils import median_survival_times, restricted_mean_survival_time

    for gamma, m, t_max in UNCLOG_GROUPS:
        for L in (3.5, 4.2):
            g = groups[(gamma, L)]
            times, cens = map(np.array, zip(*per_group[(gamma, L)]))
            ref = _lifelines_km(times, cens)
            assert g["n"] == 150 and g["n_censored"] == cens.sum()
            lo, hi = median_survival_times(ref.confidence_interval_).values[0]
            assert g["median_unclog_time"] == ref.median_survival_time_ and g["median_ci"] == [lo, hi]
            half = (hi - lo) / (2 * 1.96)
            assert abs(g["median_unclog_time"] - math.ceil(m * math.log(2))) < 3 * half
            assert g["restricted_mean_tmax"] == t_max
            rmst, se = g["restricted_mean_unclog_time"], g["restricted_mean_se"]
            assert rmst == pytest.approx(restricted_mean_survival_time(ref, t=t_max), rel=1e-12)
            assert abs(rmst - _geometric_rmst(int(t_max), m)) < 3 * se
            assert g["mean_unclogged"] == g["mean_unclog_time"] == pytest.approx(times[~cens].mean())
            if gamma == 2.8:
                assert g["mean_unclogged"] < rmst - 3 * se  # the plain mean is biased low
    none = groups[(1.0, 4.2)]
    assert none["restricted_mean_unclog_time"] == 300.0 and none["restricted_mean_se"] is None
    assert none["median_ci"] == [None, None] and none["mean_unclogged"] is None

    assert doc["arch_sizes"] == {"3.5": {str(k): 30 for k in range(1, 6)},
                                 "4.2": {**{str(k): 30 for k in range(1, 5)}, "5": 30 + 20}}
    assert doc["arch_sizes_share_nphi_3_5"] == {"3.5": pytest.approx(0.6), "4.2": pytest.approx(110 / 170)}
    # the CCDF figure draws every group with ccdf_curve, the fully censored one as S = 1 up to t_max
    assert sorted((km.n, km.n_censored) for km, _ in drawn) == sorted(
        (g["n"], g["n_censored"]) for g in doc["groups"])
    for km, (t, s, _, _) in drawn:
        if km.n_censored == km.n:
            assert t[-1] == 300.0 and set(s) == {1.0}
    assert "Γ=1, L=4.2: no replica unclogged (all 20 censored): S = 1 up to t = 300" in _notes(doc, "ccdf.png")
    assert "Γ=1, L=4.2: too few distinct unclogging times for a PDF (n = 0" in _notes(doc, "pdf.png")
    header = table.splitlines()[0].split()
    row = next(r.split() for r in table.splitlines()[1:] if r.split()[:2] == ["14", "3.5"])
    g = groups[(14.0, 3.5)]
    assert row[header.index("median_95%CI")] == f"[{g['median_ci'][0]:.4g},{g['median_ci'][1]:.4g}]"
    assert row[header.index("RMST±se")].startswith(f"{g['restricted_mean_unclog_time']:.4g}±")


# -- the angle analyses: the paper's ranges, the collapse frame, N(T) ----------------------------------------
@pytest.mark.filterwarnings("error::RuntimeWarning", "error::UserWarning")
@pytest.mark.slow  # 6 s on 2 cores (measured 2026-12-17)
def test_angle_analysis_ranges_collapse_frame_and_ensemble_sizes(tmp_path):
    """12 unclogged arches (N_phi = 2, unclogging at 120 .. 300 periods, the collapse frame a 90-degree jump)
    and 2 censored at t_max = 300 (kept whole). alpha_msd is the fit over the requested range, up to the end
    of the longest series (the censored ones: frame 300; an unclogged series ends at t - 1) on the series
    without their collapse frames; the default range, 1500-50000, is longer than the series and says so;
    EB is the mean over the bins tiling Delta/T = [0.1, 0.4) exactly; N(T) counts the arches alive for
    T + margin."""
    from warpgran.analyze import EB_RATIO_EDGES, _grid

    rng = np.random.default_rng(42)
    ends = np.linspace(120, 300, 12).round().astype(int)
    replicas, analysed, life = [], [], []
    for t in ends:
        x = _walk(rng, t + 1, 2)
        x[-1] += 90.0  # the collapse, detected at frame t
        replicas.append(dict(unclog_time=float(t), arch_size=4, series=x))
        analysed.append(x[:-1])
        life.append(float(t))
    for _ in range(2):
        x = _walk(rng, 301, 2)
        replicas.append(dict(censored=True, t_max=300.0, arch_size=4, series=x))
        analysed.append(x)
        life.append(300.0)
    margin = 10
    doc, _, _ = _analyze(tmp_path, replicas, margin=margin, msd_range=(20, 5000))
    assert doc["msd_range"] == [20, 5000]
    a = doc["groups"][0]["arches"]["2"]
    assert a["msd_fit_range"] == [20, 300] and "fitted over t = 20-300" in a["msd_fit_range_note"]
    assert a["alpha_msd"] == stats.fit_alpha_msd(analysed, (20, 300), resamples=2)[0]
    with_collapse = [r["series"] for r in replicas]
    assert a["alpha_msd"] != pytest.approx(stats.fit_alpha_msd(with_collapse, (20, 300), resamples=2)[0], rel=1e-3)

    Ts, lags = _grid(301, margin)
    ens = stats.ensemble_tamsd(analysed, life, Ts, lags, margin=margin)
    assert a["tamsd_ensemble_sizes"] == {"T": Ts.tolist(), "N": ens.count.tolist()}
    brute = [sum(1 for x, t in zip(analysed, life) if t >= T + margin and len(x) > T) for T in Ts]
    assert ens.count.tolist() == brute and brute[0] == 14 and brute[-1] == 3
    plateau = np.geomspace(0.1, 0.4, 4)
    assert np.isin(plateau, EB_RATIO_EDGES).all() and EB_RATIO_EDGES[-1] == 0.5
    eb = stats.eb_by_ratio(ens, plateau)[1]
    assert a["eb_0.1_0.4"] == pytest.approx(np.nanmean(eb), rel=1e-12) and doc["eb_ratio_range"] == [0.1, 0.4]

    (tmp_path / "default").mkdir()
    doc, _, _ = _analyze(tmp_path / "default", replicas, margin=margin)
    a = doc["groups"][0]["arches"]["2"]
    assert doc["msd_range"] == [1500, 50000] and a["msd_fit_range"] == [min(100, int(Ts[0]) // 10), 300]
    assert "series too short for the fit range t = 1500-50000" in a["msd_fit_range_note"]


def test_msd_fit_range_within_the_series_needs_no_note():
    from warpgran.analyze import _msd_fit_range

    t = np.arange(400)
    msd = t**0.3
    assert _msd_fit_range(t, msd, 400, [30, 300], (20, 150)) == ((20, 150), None)
    (lo, hi), note = _msd_fit_range(t, msd, 400, [30, 300], (20, 5000))
    assert (lo, hi) == (20, 399) and "fitted over t = 20-399" in note


def test_the_collapse_frame_and_only_it_is_dropped():
    from warpgran.analyze import _before_collapse

    x = np.arange(31.0)[:, None]
    assert len(_before_collapse(x, 30.0)) == 30  # the protocol's series: frames 0 .. t, t the collapse
    assert len(_before_collapse(x, 30.0 + 1e-12)) == 30  # round-off of elapsed steps / steps per period
    assert len(_before_collapse(x, 12.3)) == 13  # frames at 0 .. 12 periods came before t = 12.3
    assert len(_before_collapse(x, 500.0)) == 31  # a series that stops before its collapse keeps every frame
    assert len(_before_collapse(x[:1], 0.0)) == 0


def test_how_the_clogs_ended_is_counted_from_the_chain_gaps(tmp_path):
    """Slide (every chain bond within CHAIN_GAP at the unclogging), collapse, and not recorded (NaN: a file from
    before the column); censored replicas are not counted."""
    gaps = [0.0, 0.05, 0.1, 0.3, 1.2, np.nan]
    reps = [dict(unclog_time=10.0 + k, unclog_gap=g) for k, g in enumerate(gaps)]
    reps.append(dict(censored=True, unclog_gap=np.nan))
    doc, _, _ = _analyze(tmp_path, reps)
    g = doc["groups"][0]
    assert g["unclog_modes"] == {"not_recorded": 1, "collapse": 2, "slide": 3}
    np.testing.assert_allclose(g["unclog_gap_quartiles"], np.quantile([0.0, 0.05, 0.1, 0.3, 1.2], (0.25, 0.5, 0.75)))


def test_arch_geometry_hazard_recovers_a_known_hazard_ratio():
    """Exponential times whose rate doubles per 10 degrees of the largest opening angle and does not depend on
    N_phi, 25 % censored: the Cox fit finds HR = 2 per 10 degrees and 1 for N_phi, within 3 of its standard
    errors; with too few events it says so instead of fitting."""
    from warpgran.analyze import COX_EVENTS_PER_COVARIATE, arch_geometry_hazard

    rng = np.random.default_rng(4)
    n = 600
    n_phi = rng.integers(2, 6, n)
    angles = np.full((n, 16), np.nan)
    max_angle = rng.uniform(140.0, 200.0, n)
    for i in range(n):
        angles[i, : n_phi[i]] = max_angle[i] - rng.uniform(0.0, 30.0, n_phi[i])
        angles[i, rng.integers(n_phi[i])] = max_angle[i]
    t = rng.exponential(100.0 / 2.0 ** ((max_angle - 170.0) / 10.0))
    t_max = np.quantile(t, 0.75)
    out = arch_geometry_hazard(np.minimum(t, t_max), t < t_max, angles, n_phi)
    assert out["covariates"] == ["max_angle_per_10deg", "n_phi"] and out["events"] == int((t < t_max).sum())
    for key, truth in (("max_angle_per_10deg", 2.0), ("n_phi", 1.0)):
        lo, hi = out["hazard_ratio_ci95"][key]
        se = (np.log(hi) - np.log(lo)) / (2 * 1.96)
        assert abs(np.log(out["hazard_ratio"][key]) - np.log(truth)) < 3 * se, (key, out)
    assert out["p"]["max_angle_per_10deg"] < 1e-6 and 0.6 < out["concordance"] < 0.8
    few = arch_geometry_hazard(t[:15], np.ones(15, bool), angles[:15], n_phi[:15])
    assert "hazard_ratio" not in few and f"need >= {2 * COX_EVENTS_PER_COVARIATE}" in few["note"]


def _cox_log_partial_likelihood(beta, t, e, x, ties):
    """Cox's log partial likelihood of one covariate with tied event times handled by Efron's (J. Am. Stat.
    Assoc. 72, 557, 1977) or Breslow's (Biometrics 30, 89, 1974) approximation, written out directly."""
    out = 0.0
    for time in np.unique(t[e]):
        dead = (t == time) & e
        risk = np.exp(beta * x[t >= time]).sum()
        tied = np.exp(beta * x[dead]).sum()
        d = int(dead.sum())
        out += beta * x[dead].sum()
        out -= (np.log(risk - np.arange(d) / d * tied).sum() if ties == "efron" else d * np.log(risk))
    return out


def test_arch_geometry_hazard_handles_ties_by_efron():
    """The Cox fit's coefficient maximises Efron's partial likelihood, not Breslow's (whole-period times with
    many ties): the docstring used to say "Breslow ties"."""
    from scipy.optimize import minimize_scalar

    from warpgran.analyze import arch_geometry_hazard

    rng = np.random.default_rng(8)
    n = 120
    max_angle = rng.uniform(140.0, 200.0, n)
    t = np.ceil(rng.exponential(4.0 / 2.0 ** ((max_angle - 170.0) / 10.0)))  # mean 4 periods: heavy ties
    e = t < 12.0
    t = np.minimum(t, 12.0)
    out = arch_geometry_hazard(t, e, max_angle[:, None], np.full(n, 3))
    assert out["covariates"] == ["max_angle_per_10deg"] and "Efron" in out["model"]
    beta = math.log(out["hazard_ratio"]["max_angle_per_10deg"])
    x = max_angle / 10.0
    fits = {ties: minimize_scalar(lambda b: -_cox_log_partial_likelihood(b, t, e, x, ties), bounds=(-3, 3),
                                  method="bounded", options={"xatol": 1e-9}).x for ties in ("efron", "breslow")}
    assert beta == pytest.approx(fits["efron"], abs=1e-5)
    assert abs(fits["breslow"] - fits["efron"]) > 0.05  # 0.515 against 0.630 here


def test_tamsd_at_chosen_lags(tmp_path):
    """--lags: <delta^2>(T) at those lags, each the mean over the arches alive at T + margin; a lag beyond
    T_max / 2 is named as left out."""
    rng = np.random.default_rng(7)
    reps = [dict(unclog_time=400.0 + 10 * k, arch_size=5, series=_walk(rng, 401 + 10 * k, 3)) for k in range(6)]
    doc, _, _ = _analyze(tmp_path, reps, margin=10, lags=(7, 5000))
    a = doc["groups"][0]["arches"]["3"]
    got = a["tamsd_at_lags"]["7"]
    assert "5000" not in a["tamsd_at_lags"] and "[5000]" in a["tamsd_at_lags_note"]
    for T, N, mean in zip(got["T"], got["N"], got["mean"]):
        # the arches alive for T + margin; their series without the collapse frame; the direct TAMSD twin
        alive = [r["series"][:-1] for r in reps if r["unclog_time"] >= T + 10]
        assert N == len(alive)
        if N:
            want = np.mean([stats.tamsd_direct(x, [7], T)[0] for x in alive])
            assert np.isclose(mean, want, rtol=1e-9), (T, mean, want)


@pytest.mark.slow  # 12 s on 2 cores (measured 2026-12-17)
def test_analyze_reads_alpha_and_eb_of_ctrw_arches_like_the_reference(tmp_path):
    """End to end on arches whose answer is known: frame-sampled CTRW angles (alpha = 0.3, two independent
    angles, Pareto waits) as the angle series of 300 replicas of 3000-10000 periods. analyze's exact-form
    alpha_TAMSD recovers 0.3 within 3 of its errors (0.32 +- 0.03 on two other seeds) while the paper's one-lag
    reading is higher (0.38-0.40), and the data's EB on the plateau lies within 3 ensemble scatters of the
    reference built like the data (the same CTRW, so it must). (Shorter series, 800-3000 periods, give
    alpha_TAMSD 0.43 +- 0.06: t0 = 1 period is then not far enough below the T of the grid.)"""
    from warpgran.ctrw_reference import ctrw_arches

    rng = np.random.default_rng(11)
    lengths = rng.integers(3000, 10000, 300)
    series = ctrw_arches(0.3, lengths + 1, n_phi=2, jumps="independent", rng=rng)
    reps = [dict(unclog_time=float(n), arch_size=4, series=150.0 + x) for n, x in zip(lengths, series)]
    doc, _, _ = _analyze(tmp_path, reps, margin=10, reference_batches=4)
    a = doc["groups"][0]["arches"]["2"]
    assert abs(a["alpha_tamsd"] - 0.3) < 3 * a["alpha_tamsd_err"], a
    assert a["alpha_tamsd_single_lag"] > a["alpha_tamsd"]
    ref = a["eb_reference"]["independent"]
    on_plateau = {r: v for r, v in ref.items() if 0.1 <= float(r) < 0.4}
    assert on_plateau and a["eb_reference_alpha"] == a["alpha_tamsd"]
    ref_mean = np.mean([v["eb"] for v in on_plateau.values()])
    spread = np.mean([v["spread"] for v in on_plateau.values()])
    assert abs(a["eb_0.1_0.4"] - ref_mean) < 3 * spread, (a["eb_0.1_0.4"], ref_mean, spread)
