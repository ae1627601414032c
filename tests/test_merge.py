"""One ensemble in parts (docs/results.md, "An ensemble in parts"): ``warpgran analyze`` reads files and folders of
parts as one ensemble, and ``warpgran merge`` (:func:`warpgran.io.merge_results`) writes them into one results file
that holds what one run of all their fill seeds holds, or refuses, in one line and before anything is written,
parts that cannot be one ensemble. A merge killed at any moment leaves no file (or the old one)."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from warpgran.cli import main
from warpgran.errors import ConfigError, ResultsFileError
from warpgran.io import (RESULTS_FIELDS, ResultsWriter, merge_results, read_ensemble, read_failures, read_pool,
                         read_rejected, read_results, result_paths, write_light_copy)
from warpgran.pool import ClogState
from conftest import tiny_scene

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "scenes" / "hopper_small.toml"
RUN = ["--gamma", "14", "100", "--t-max", "5", "--record-angles"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Parts of fill seeds 1 and 2-3 in a folder, and one run of seeds 1-3, each at two Gammas."""
    d = tmp_path_factory.mktemp("runs")
    scene = tiny_scene(d)
    parts = d / "parts"
    parts.mkdir()
    for seed, count, out in ((1, 1, parts / "a.h5"), (2, 2, parts / "b.h5")):
        assert main(["run", str(scene), "--fill-seeds", str(count), "--seed", str(seed), *RUN, "--out", str(out)]) == 0
    whole = d / "whole.h5"
    assert main(["run", str(scene), "--fill-seeds", "3", "--seed", "1", *RUN, "--out", str(whole)]) == 0
    return d, parts, whole


def _ordered(res):
    """A results dict's rows ordered by (gamma, outlet_width, seed)."""
    rep = res["replicas"]
    return np.lexsort((rep["seed"], rep["outlet_width"], rep["gamma"]))


def _same_rows(a, b, *, pool_a=None, pool_b=None):
    """Two results dicts hold the same replicas bitwise (every column but pool_state, the arch angles, the series);
    with their pools given, each replica's pool_state names the same clogged state in both."""
    ia, ib = _ordered(a), _ordered(b)
    ra, rb = a["replicas"], b["replicas"]
    assert len(ia) == len(ib)
    for k in RESULTS_FIELDS:
        if k != "pool_state":
            assert ra[k][ia].tobytes() == rb[k][ib].tobytes(), k
    w = min(a["arch_angles"].shape[1], b["arch_angles"].shape[1])
    np.testing.assert_array_equal(a["arch_angles"][ia, :w], b["arch_angles"][ib, :w])
    for i, j in zip(ia, ib):
        assert (int(i) in a["series"]) == (int(j) in b["series"])
        if int(i) in a["series"]:
            assert a["series"][int(i)].tobytes() == b["series"][int(j)].tobytes()
    if pool_a is not None:
        for i, j in zip(ia, ib):
            sa, sb = pool_a[int(ra["pool_state"][i])], pool_b[int(rb["pool_state"][j])]
            assert sa.seed == ra["seed"][i] and sb.seed == rb["seed"][j]
            for field in ("x", "v", "omega", "f", "torque", "radius", "mass", "material", "plane_touch",
                          "plane_history", "contact_grain", "contact_partner", "contact_history", "arch_grains",
                          "arch_angles"):
                assert getattr(sa, field).tobytes() == getattr(sb, field).tobytes(), field
            assert (sa.outlet_width, sa.time, sa.pair_list) == (sb.outlet_width, sb.time, sb.pair_list)


def test_merged_parts_are_the_one_run_of_all_their_seeds(runs, tmp_path, capsys):
    d, parts, whole = runs
    merged = tmp_path / "merged.h5"
    assert main(["merge", str(parts), "--out", str(merged)]) == 0
    printed = capsys.readouterr()
    assert f"wrote {merged}: 6 replicas, 3 clogged states" in printed.out
    assert printed.err.count(" merge: part ") == 2 and "part 2/2" in printed.err  # a line per part copied
    m, w = read_results(merged), read_results(whole)
    assert len(m["replicas"]["gamma"]) == 6 and len(m["series"]) == 6
    _same_rows(m, w, pool_a=read_pool(merged), pool_b=read_pool(whole))
    # pool rows in part order: seed 1 of a.h5, then 2, 3 of b.h5
    assert [s.seed for s in read_pool(merged)] == [1, 2, 3]
    assert sorted(read_rejected(merged)["seed"].tolist()) == sorted(read_rejected(whole)["seed"].tolist())
    a = m["attrs"]
    assert list(a["sources"]) == [str(parts / "a.h5"), str(parts / "b.h5")] and "merged" in a
    assert a["scene"] == w["attrs"]["scene"] and a["steps_per_period"] == w["attrs"]["steps_per_period"]
    # the merged file is an ordinary results file: read alike whole and as an ensemble of one
    _same_rows(read_ensemble(merged), m)


def test_a_folder_its_files_and_the_merged_file_read_as_one_ensemble(runs, tmp_path):
    d, parts, whole = runs
    merged = tmp_path / "merged.h5"
    merge_results(result_paths([parts]), merged)
    files = [parts / "a.h5", parts / "b.h5"]
    assert result_paths([parts]) == files
    by_folder, by_files, one = read_ensemble(result_paths(parts)), read_ensemble(files), read_results(merged)
    # the same rows in the same order (file order), pool_state aside (per file in the ensemble, merged in one)
    for k in one["replicas"]:
        if k != "pool_state":
            assert by_folder["replicas"][k].tobytes() == by_files["replicas"][k].tobytes() \
                == one["replicas"][k].tobytes(), k
    assert not by_folder["replicas"]["running"].any()
    _same_rows(by_folder, one)
    _same_rows(by_files, one)


@pytest.mark.slow
def test_analyze_reads_a_folder_of_parts_as_the_merged_file(runs, tmp_path, capsys):
    d, parts, whole = runs
    merged = tmp_path / "merged.h5"
    merge_results(result_paths(parts), merged)
    docs = []
    for src, out in ((parts, tmp_path / "by_folder"), (merged, tmp_path / "by_merged")):
        assert main(["analyze", str(src), "--out", str(out), "--reference-batches", "2"]) == 0
        doc = json.loads((out / "summary.json").read_text())
        docs.append({k: v for k, v in doc.items() if k not in ("source", "figures", "figure_notes")})
        err = capsys.readouterr().err  # a line as each group starts, and before the figures
        assert " analyze: Gamma = " in err and "drawing the figures" in err, err
    assert docs[0] == docs[1]
    assert json.loads((tmp_path / "by_folder" / "summary.json").read_text())["source"] == \
        f"{parts / 'a.h5'}, {parts / 'b.h5'}"


# -- synthetic parts: every column, the failures, and the refusals ------------------------------------------------
def _state(seed, n=3, outlet_width=4.2, angles=(170.0,)):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, 2))
    return ClogState(seed=seed, outlet_width=outlet_width, x=z + seed, v=z * 0.1, omega=rng.normal(size=n), f=z,
                     torque=rng.normal(size=n), radius=np.full(n, 0.5), mass=np.ones(n),
                     material=np.zeros(n, np.int32), plane_touch=np.arange(n, dtype=np.int32) % 2,
                     plane_history=rng.normal(size=(n, 2, 2)), contact_grain=np.array([0, 1], np.int32),
                     contact_partner=np.array([1, n], np.int32), contact_history=rng.normal(size=(2, 2)),
                     pair_list="half", arch_grains=np.arange(n), arch_angles=np.array(angles), time=100.0 + seed)


class _Failure:
    def __init__(self, step, value, cause):
        self.step, self.quantity, self.value, self.suggested_dt, self.limit, self.cause = \
            step, "overlap", value, 5e-5, 0.1, cause


def _part(path, seeds, *, outlet_width=4.2, scene=None, attrs=None, rejected=(), failures=False, max_angles=16,
          checkpoint=False):
    """A results file of a pool of ``seeds`` (at L = outlet_width), a replica per state at Gamma 14 and 28 (one
    unclogged, one censored, one failed), angle series of varying width, and with ``failures`` a failure of a
    fill world (-1) and of its last replica."""
    text = scene if scene is not None else SMALL.read_text()
    a = {"scene": text, "precision": "float64", "dt": 1e-4, "steps_per_period": 1000, **(attrs or {})}
    with ResultsWriter(path, attrs=a, max_angles=max_angles) as w:
        first = w.add_pool([_state(s, n=3 + s % 3, outlet_width=outlet_width, angles=(150.0 + s, 160.0))
                            for s in seeds], list(rejected), outlet_width=outlet_width)
        row = -1
        for k, s in enumerate(seeds):
            for gamma in (14.0, 28.0):
                unclogged = gamma == 14.0 and s % 2 == 1
                row = w.add_replica(
                    angles=[150.0 + s, 160.0], series=np.full((2 + s % 3, 1 + s % 2), 100.0 + s + gamma),
                    gamma=gamma, outlet_width=outlet_width, unclog_time=12.5 + s if unclogged else np.nan,
                    censored=not unclogged and s % 3 != 0, grains_left=40 + s, arch_size=4, t_max=500.0, seed=s,
                    pool_state=first + k, failed=not unclogged and s % 3 == 0,
                    unclog_gap=0.05 * s if unclogged else np.nan)
        if failures:
            w.add_failure(_Failure(1000, 0.5, "a deep overlap"), seed=seeds[0] + 100, stage="pool")
            w.add_failure(_Failure(2000, 0.7, "a deeper overlap"), seed=seeds[-1], stage="vibrate", replica=row)
        if checkpoint:  # a replica of another Gamma still running (a real checkpoint holds no finished one)
            w.save_checkpoints([(first, 42.0, _state(seeds[0]), 3000, np.full((3, 1), 1.0))])
    return path


def test_merge_copies_every_column_and_remaps_the_rows_that_name_others(tmp_path):
    a = _part(tmp_path / "a.h5", [1, 2, 3], rejected=[(9, 20)], failures=True, max_angles=16)
    b = _part(tmp_path / "b.h5", [4, 5], rejected=[(10, 21)], failures=True, max_angles=20)
    out = tmp_path / "m.h5"
    counts = merge_results([a, b], out)
    assert counts == dict(parts=2, states=5, replicas=10, rejected=2, failures=4, left_running=0)
    m, ra, rb = read_results(out), read_results(a), read_results(b)
    for k in m["replicas"]:
        want = np.concatenate([ra["replicas"][k], rb["replicas"][k] + 3 if k == "pool_state" else rb["replicas"][k]])
        assert m["replicas"][k].tobytes() == want.tobytes(), k
    assert m["arch_angles"].shape == (10, 20)
    np.testing.assert_array_equal(m["arch_angles"][:6, :16], ra["arch_angles"])
    assert np.isnan(m["arch_angles"][:6, 16:]).all()
    assert m["series"].keys() == set(range(10))
    for r in range(10):
        src, k = (ra, r) if r < 6 else (rb, r - 6)
        assert m["series"][r].tobytes() == src["series"][k].tobytes()
    pool = read_pool(out)
    assert [s.seed for s in pool] == [1, 2, 3, 4, 5]
    for s, t in zip(pool, read_pool(a) + read_pool(b)):
        for field in ("x", "v", "plane_history", "contact_partner", "contact_history", "arch_grains", "arch_angles"):
            assert getattr(s, field).tobytes() == getattr(t, field).tobytes()
    assert read_rejected(out)["seed"].tolist() == [9, 10]
    fm, fa, fb = read_failures(out), read_failures(a), read_failures(b)
    assert fm["replica"].tolist() == [-1, 5, -1, 6 + 3]  # -1 stays -1; b's replica 3 is merged row 9
    assert fa["replica"].tolist() == [-1, 5] and fb["replica"].tolist() == [-1, 3]
    for k in ("seed", "step", "value", "suggested_dt", "stage", "quantity", "limit", "cause"):
        assert fm[k].tolist() == fa[k].tolist() + fb[k].tolist(), k
    # the failed replica named by b's failure is the same replica in the merged file
    assert (m["replicas"]["seed"][9] == rb["replicas"]["seed"][3]
            and m["replicas"]["failed"][9] == rb["replicas"]["failed"][3])


def test_parts_of_other_outlet_widths_are_a_sweep_over_L(tmp_path):
    """Same seeds at another L are other clogged states; the scene text may name either L, and comments do not
    count."""
    text = SMALL.read_text()
    a = _part(tmp_path / "a.h5", [1, 2], outlet_width=2.6)
    b = _part(tmp_path / "b.h5", [1, 2], outlet_width=3.0, scene=text.replace("outlet = 2.6", "outlet = 3.0")
              + "\n# a comment\n")
    out = tmp_path / "m.h5"
    assert merge_results([a, b], out)["states"] == 4
    rep = read_results(out)["replicas"]
    assert sorted(set(zip(rep["outlet_width"].tolist(), rep["seed"].tolist()))) == \
        [(2.6, 1), (2.6, 2), (3.0, 1), (3.0, 2)]
    pool = read_pool(out)
    assert all(pool[p].seed == s and pool[p].outlet_width == L
               for p, s, L in zip(rep["pool_state"], rep["seed"], rep["outlet_width"]))


def _refused(argv, capsys, match):
    capsys.readouterr()  # what earlier commands printed (a merge's progress) is not this refusal's output
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_overlapping_fill_seeds_are_refused(tmp_path, capsys):
    a = _part(tmp_path / "a.h5", [1, 2, 3])
    b = _part(tmp_path / "b.h5", [3, 4])
    out = tmp_path / "m.h5"
    err = _refused(["merge", str(a), str(b), "--out", str(out)], capsys, "fill seed(s) 3 of L = 4.2 also in")
    assert str(b) in err and str(a) in err and not out.exists()
    # a seed rejected in one part and tried again in another is a fill twice too
    c = _part(tmp_path / "c.h5", [5], rejected=[(4, 20)])
    _refused(["merge", str(b), str(c), "--out", str(out)], capsys, "fill seed(s) 4 of L = 4.2 also in")
    # and so is the same file twice, as a folder and a file in it
    _refused(["merge", str(tmp_path), str(a), "--out", str(out)], capsys, "given twice")


@pytest.mark.parametrize("case,match", [
    ("precision", "run in precision float32"),
    ("scene", "another scene than"),
    ("steps_per_period", "steps_per_period = 500"),
])
def test_parts_of_other_runs_are_refused(tmp_path, capsys, case, match):
    a = _part(tmp_path / "a.h5", [1, 2])
    if case == "precision":
        b = _part(tmp_path / "b.h5", [3], attrs={"precision": "float32"})
    elif case == "scene":
        b = _part(tmp_path / "b.h5", [3], scene=SMALL.read_text().replace("mu = 0.8", "mu = 0.7"))
    else:
        b = _part(tmp_path / "b.h5", [3], attrs={"steps_per_period": 500})
    out = tmp_path / "m.h5"
    err = _refused(["merge", str(a), str(b), "--out", str(out)], capsys, match)
    assert str(b) in err and not out.exists()
    if case == "scene":
        assert "materials.grain_grain.mu" in err


def test_a_running_part_is_refused_unless_allowed_and_then_only_its_finished_replicas_merge(tmp_path, capsys):
    a = _part(tmp_path / "a.h5", [1, 2])
    b = _part(tmp_path / "b.h5", [3, 4], checkpoint=True)
    out = tmp_path / "m.h5"
    _refused(["merge", str(a), str(b), "--out", str(out)], capsys, "its checkpoint holds 1 replicas still running")
    assert not out.exists()
    assert main(["merge", str(a), str(b), "--out", str(out), "--allow-running"]) == 0
    assert "1 running replicas left in their parts' checkpoints" in capsys.readouterr().out
    m = read_results(out)
    assert len(m["replicas"]["gamma"]) == 8
    with h5py.File(out, "r") as f:
        assert "checkpoint" not in f
    # the running replica is the ensemble reader's business: censored there
    assert read_ensemble([a, b])["replicas"]["running"].sum() == 1
    assert not read_ensemble(out)["replicas"]["running"].any()
    # and the merged file says it: an analysis of it alone notes the bias toward short times
    assert m["attrs"]["left_running"] == 1
    from warpgran.analyze import analyze

    doc = analyze(out, tmp_path / "an", reference_batches=2)["summary"]
    assert doc["left_running"] == 1 and "biased short" in doc["left_running_note"]


def test_a_part_still_being_written_or_an_unfinished_shard_is_refused(tmp_path, capsys):
    a = _part(tmp_path / "a.h5", [1, 2])
    b = _part(tmp_path / "b.h5", [3, 4])
    out = tmp_path / "m.h5"
    with ResultsWriter(b, resume=True):  # a run writing b holds its lock
        _refused(["merge", str(a), str(b), "--out", str(out)], capsys, "a warpgran process is still writing it")
        assert main(["merge", str(a), str(b), "--out", str(out), "--allow-running"]) == 0
    shard = _part(tmp_path / "c.h5", [5], attrs={"shard": json.dumps({"outlet": 4.2}), "host": "h"})
    _refused(["merge", str(a), str(shard), "--out", str(out), "--overwrite"], capsys, "a sweep's shard not marked "
             "complete")
    with h5py.File(shard, "r+") as f:  # what a shard's writer does at its end
        f.attrs["complete"] = True
    assert main(["merge", str(shard), str(a), "--out", str(out), "--overwrite"]) == 0
    attrs = read_results(out)["attrs"]
    assert not {"shard", "complete", "host"} & set(attrs) and attrs["precision"] == "float64"


def test_refusals_of_the_output_and_the_inputs(tmp_path, capsys):
    parts = tmp_path / "parts"
    parts.mkdir()
    a = _part(parts / "a.h5", [1, 2])
    _part(parts / "b.h5", [3])
    out = tmp_path / "m.h5"
    out.write_bytes(b"old")
    _refused(["merge", str(parts), "--out", str(out)], capsys, "the file exists; pass --overwrite")
    assert out.read_bytes() == b"old"
    assert main(["merge", str(parts), "--out", str(out), "--overwrite"]) == 0
    assert len(read_results(out)["replicas"]["gamma"]) == 6
    # the output among the inputs (a folder merged into itself)
    inside = parts / "all.h5"
    merge_results([a], inside)
    _refused(["merge", str(parts), "--out", str(inside), "--overwrite"], capsys, "is one of the parts")
    # a folder without results files: hidden files and other names do not count
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / ".a.h5.warpgran-work").write_bytes(b"x")
    (empty / ".hidden.h5").write_bytes(b"x")
    (empty / "notes.txt").write_text("x")
    _refused(["merge", str(empty), "--out", str(tmp_path / "n.h5")], capsys, "a folder without results files")
    _refused(["analyze", str(empty), "--out", str(tmp_path / "an")], capsys, "a folder without results files")
    _refused(["merge", "--out", str(tmp_path / "n.h5")], capsys, "the following arguments are required: PART")
    _refused(["merge", str(a)], capsys, "the following arguments are required: --out")
    # parts that are no whole results file
    light = tmp_path / "light.h5"
    write_light_copy(a, light)
    _refused(["merge", str(light), "--out", str(tmp_path / "n.h5")], capsys, "a light copy")
    _refused(["merge", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "n.h5")], capsys, "no such file")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    _refused(["merge", str(tmp_path / "junk.h5"), "--out", str(tmp_path / "n.h5")], capsys, "not an HDF5 file")
    assert not (tmp_path / "n.h5").exists()


def test_analyze_expands_folders_among_its_files(tmp_path, capsys):
    """analyze takes files and folders mixed; a folder's files come in name order (here none has replicas, so it
    stops at the read with the expanded list, before any figure)."""
    d = tmp_path / "parts"
    d.mkdir()
    for name in ("b.h5", "a.h5"):
        with ResultsWriter(d / name, attrs={"scene": SMALL.read_text()}):
            pass
    lone = tmp_path / "lone.h5"
    with ResultsWriter(lone, attrs={"scene": SMALL.read_text()}):
        pass
    _refused(["analyze", str(lone), str(d), "--out", str(tmp_path / "an")], capsys,
             f"{lone}, {d / 'a.h5'}, {d / 'b.h5'}: no replicas yet")
    assert result_paths([lone, d]) == [lone, d / "a.h5", d / "b.h5"]
    with pytest.raises(ConfigError, match="given twice"):
        result_paths([d, d / "a.h5"])


# -- a kill during the merge -----------------------------------------------------------------------------------
def _leftovers(folder: Path) -> list:
    return sorted(p.name for p in folder.iterdir() if ".warpgran-" in p.name)


def test_an_interrupted_merge_leaves_no_file_or_the_old_one(tmp_path, capsys, monkeypatch):
    """The merged file appears by one rename at the end: while the parts are copied it does not exist (a new
    file) or is the old one untouched (--overwrite); an interruption leaves it so, and no copy behind."""
    import warpgran.io as io

    a, b = _part(tmp_path / "a.h5", [1, 2]), _part(tmp_path / "b.h5", [3, 4])
    out = tmp_path / "m.h5"
    seen = []
    real = io._merge_part

    def copy_then_stop(o, f, info, **kw):
        seen.append(out.exists() and out.read_bytes())
        real(o, f, info, **kw)
        if len(seen) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(io, "_merge_part", copy_then_stop)
    assert main(["merge", str(a), str(b), "--out", str(out)]) == 130
    assert seen == [False, False] and not out.exists()
    assert _leftovers(tmp_path) == []
    out.write_bytes(b"old")
    seen.clear()
    assert main(["merge", str(a), str(b), "--out", str(out), "--overwrite"]) == 130
    assert seen == [b"old", b"old"] and out.read_bytes() == b"old"
    assert _leftovers(tmp_path) == []
    capsys.readouterr()
    monkeypatch.setattr(io, "_merge_part", real)
    assert main(["merge", str(a), str(b), "--out", str(out), "--overwrite"]) == 0
    assert len(read_results(out)["replicas"]["gamma"]) == 8


def test_a_merge_killed_by_sigkill_leaves_no_file_and_the_next_merge_cleans_up(tmp_path):
    a, b = _part(tmp_path / "a.h5", [1, 2]), _part(tmp_path / "b.h5", [3, 4])
    out = tmp_path / "m.h5"
    code = ("import os, signal, sys\n"
            "import warpgran.io as io\n"
            "real = io._merge_part\n"
            "def kill_after_first(*a, **k):\n"
            "    real(*a, **k)\n"
            "    os.kill(os.getpid(), signal.SIGKILL)\n"
            "io._merge_part = kill_after_first\n"
            "from warpgran.cli import main\n"
            "sys.exit(main(['merge', sys.argv[1], sys.argv[2], '--out', sys.argv[3]]))\n")
    done = subprocess.run([sys.executable, "-c", code, str(a), str(b), str(out)], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert not out.exists()
    assert ".m.h5.warpgran-work" in _leftovers(tmp_path)  # the kill left its work copy, half written
    assert main(["merge", str(a), str(b), "--out", str(out)]) == 0
    assert _leftovers(tmp_path) == [] and len(read_results(out)["replicas"]["gamma"]) == 8


def test_the_ensemble_reader_counts_no_replica_twice(tmp_path):
    # a file read twice, or parts whose fill seeds overlap: every estimator would count those replicas twice
    a = _part(tmp_path / "a.h5", [1, 2])
    b = _part(tmp_path / "b.h5", [2, 3])
    with pytest.raises(ResultsFileError, match=r"a.h5: the replica of L = 4.2, fill seed 1, Gamma 14 is there twice"):
        read_ensemble([a, a])
    with pytest.raises(ResultsFileError, match=r"a.h5 and .*b.h5: the replica of L = 4.2, fill seed 2"):
        read_ensemble([a, b])
    # a checkpointed replica that finished later (a resumed run killed before its next checkpoint) counts once,
    # as finished
    c = _part(tmp_path / "c.h5", [5])
    with ResultsWriter(c, resume=True) as w:
        w.save_checkpoints([(0, 28.0, _state(5), 3000, None)])
    rows = read_ensemble(c)["replicas"]
    assert len(rows["gamma"]) == 2 and not rows["running"].any()
