"""warpgran.io, the one owner of the file formats: the steps of a period stored in a results file (and derived
from the stored scene for files written before), the readers of the pool's rows, the rejected clogs and the
failures, the writer's views the command line reads, the resume check, and the light copy."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from warpgran.cli import main
from warpgran.errors import ConfigError, ResultsFileError
from warpgran.io import (ResultsWriter, SettleWriter, check_resumable, merge_results, read_attrs, read_ensemble,
                         read_failures, read_pool, read_pool_rows, read_rejected, read_results, replica_summary,
                         write_light_copy)
from warpgran.pool import ClogState
from warpgran.scene import load_scene

SMALL = Path(__file__).parents[1] / "scenes" / "hopper_small.toml"


def _state(seed, n=3, outlet_width=4.2, angles=(170.0,)):
    z = np.zeros((n, 2))
    return ClogState(seed=seed, outlet_width=outlet_width, x=z + seed, v=z, omega=np.zeros(n), f=z,
                     torque=np.zeros(n), radius=np.full(n, 0.5), mass=np.ones(n), material=np.zeros(n, np.int32),
                     plane_touch=np.zeros(n, np.int32), plane_history=np.zeros((n, 2, 2)),
                     contact_grain=np.zeros(1, np.int32), contact_partner=np.ones(1, np.int32),
                     contact_history=np.full((1, 2), 1e-3), pair_list="half", arch_grains=np.arange(n),
                     arch_angles=np.array(angles), time=100.0 + seed)


def _row(**kw):
    return dict(dict(gamma=14.0, outlet_width=4.2, unclog_time=12.0, censored=False, grains_left=3, arch_size=3,
                     t_max=2000.0, seed=1, pool_state=0, failed=False), **kw)


def _file_with_a_checkpoint(path, attrs, steps=3000):
    """A pool of two states, one finished replica and one still running ``steps`` steps in (a checkpoint)."""
    with ResultsWriter(path, attrs=attrs) as w:
        first = w.add_pool([_state(1), _state(2, n=4, angles=(150.0, 160.0))], [(7, 20)], outlet_width=4.2)
        w.add_replica(angles=[170.0], series=np.full((4, 1), 170.0), **_row(pool_state=first))
        w.save_checkpoints([(first + 1, 14.0, _state(2, n=4), steps, np.full((3, 2), 155.0))])
    return path


def test_an_overwritten_file_stands_until_the_new_one_holds_something(tmp_path):
    """--overwrite: the new file's skeleton does not replace the old one; a run stopped (or failing) before its
    first pool batch, replica or failure leaves the old file bitwise; the first content replaces it."""
    old = _file_with_a_checkpoint(tmp_path / "r.h5", {"scene": "old"})
    data = old.read_bytes()
    with ResultsWriter(old, attrs={"scene": "new"}, overwrite=True):
        assert old.read_bytes() == data
    assert old.read_bytes() == data
    with pytest.raises(RuntimeError):
        with ResultsWriter(old, attrs={"scene": "new"}, overwrite=True):
            raise RuntimeError("stopped before the first clog")
    assert old.read_bytes() == data
    with ResultsWriter(old, attrs={"scene": "new"}, overwrite=True) as w:
        w.add_pool([_state(5)], outlet_width=4.2)
        assert read_results(old)["attrs"]["scene"] == "new" and len(read_pool(old)) == 1

    class Model:  # what SettleWriter reads of a model
        device, grain_world_np, grain_radius_np, world_count = "cpu", np.zeros(2, np.int32), np.full(2, 0.5), 1

        class precision:
            value = "float64"

    settle = tmp_path / "s.h5"
    with SettleWriter(settle, model=Model, dt=1e-4) as sw:
        sw.append(1.0, np.ones(1))
    data = settle.read_bytes()
    with SettleWriter(settle, model=Model, dt=1e-4, overwrite=True):
        pass
    assert settle.read_bytes() == data
    with SettleWriter(settle, model=Model, dt=1e-4, overwrite=True) as sw:
        sw.append(2.0, np.zeros(1))
    with h5py.File(settle) as f:
        assert f["settle/time"][()].tolist() == [2.0]


def test_saving_the_checkpoints_of_some_replicas_keeps_the_others(tmp_path):
    """A resumed sweep saves after each L the entries of the replicas it ran there: every other entry (a later L's,
    a Gamma this resume did not give, a lab waveform) stays bitwise, and one it ran and finished is gone."""
    path = tmp_path / "r.h5"
    with ResultsWriter(path, attrs={"scene": "x"}) as w:
        first = w.add_pool([_state(1), _state(2, n=4), _state(3)], outlet_width=4.2)
        w.save_checkpoints([(first, 14.0, _state(1), 3000, None),
                            (first + 1, 14.0, _state(2, n=4), 5000, np.full((3, 2), 155.0)),
                            (first + 2, 2.8, _state(3), 7000, None, -1, None),
                            (first + 2, 14.0, _state(3), 9000, None, 2, (1.0, 2.0, 3.0, 4.0))])
        before = w.checkpoints()
        # this L ran replica (first, 14) to its end and (first + 1, 14) on to 6000 steps
        w.save_checkpoints([(first + 1, 14.0, _state(2, n=4), 6000, np.full((4, 2), 156.0))],
                           ran=[(first, 14.0), (first + 1, 14.0)])
        after = w.checkpoints()
    assert sorted(after, key=str) == sorted([(first + 1, 14.0), (first + 2, 2.8), (first + 2, "waveform", 2)], key=str)
    assert after[(first + 1, 14.0)][1] == 6000 and np.array_equal(after[(first + 1, 14.0)][2], np.full((4, 2), 156.0))
    for key in ((first + 2, 2.8), (first + 2, "waveform", 2)):
        (st0, n0, s0, c0), (st1, n1, s1, c1) = before[key], after[key]
        assert (n0, c0) == (n1, c1) and len(s0) == len(s1) == 0
        assert all(np.array_equal(getattr(st0, k), getattr(st1, k)) for k in ("x", "v", "contact_history"))
    assert after[(first + 2, "waveform", 2)][3] == (1.0, 2.0, 3.0, 4.0)


def test_the_checkpoint_entry_of_a_replica_whose_row_is_in_the_file_goes(tmp_path):
    """A resumed run killed after it wrote the row of a checkpointed replica, before it saved its checkpoint, leaves
    the stale entry beside the row; the next resume does not run that replica again (its row is there), and must
    drop its entry when it saves: kept, the finished file held a checkpoint (never complete, refused by merge)."""
    path = tmp_path / "r.h5"
    with ResultsWriter(path, attrs={"scene": "x"}) as w:
        first = w.add_pool([_state(1), _state(2, n=4)], outlet_width=4.2)
        w.save_checkpoints([(first, 14.0, _state(1), 3000, None), (first + 1, 14.0, _state(2, n=4), 5000, None)])
        w.add_replica(angles=[170.0], **_row(pool_state=first))  # the killed resume finished (first, 14)
        w.save_checkpoints([], ran=[(first + 1, 14.0)])  # the next resume ran only the other one, to its end
        assert w.checkpoints() == {}
    with h5py.File(path, "r") as f:
        assert "checkpoint" not in f


def test_the_command_line_stores_the_steps_of_a_period(tmp_path):
    out = tmp_path / "r.h5"
    assert main(["run", str(SMALL), "--replicas", "1", "--slots", "1", "--time-limit", "0", "--out", str(out)]) == 0
    attrs = read_results(out)["attrs"]
    assert isinstance(attrs["steps_per_period"], np.integer)
    assert attrs["steps_per_period"] == load_scene(SMALL).steps_per_period == 1000


def test_running_replicas_count_their_periods_with_the_stored_steps_per_period(tmp_path):
    """The attribute is what counts (500 here, against the scene's 1000, to tell the two apart); a file written
    before it existed counts with its stored scene's; one with neither, or a damaged value, is refused."""
    text = SMALL.read_text()
    stored = read_ensemble(_file_with_a_checkpoint(tmp_path / "new.h5", {"scene": text, "steps_per_period": 500}))
    old = read_ensemble(_file_with_a_checkpoint(tmp_path / "old.h5", {"scene": text}))
    for res, periods in ((stored, 6.0), (old, 3.0)):
        rep = res["replicas"]
        assert rep["running"].tolist() == [False, True]
        assert rep["t_max"][1] == periods and rep["censored"][1] and np.isnan(rep["unclog_time"][1])
        # the running replica's row from the pool's rows (seed, L, arch) and its held state (grains now)
        assert (rep["seed"][1], rep["pool_state"][1], rep["arch_size"][1], rep["grains_left"][1]) == (2, 1, 4, 4)
        assert res["arch_angles"][1, :2].tolist() == [150.0, 160.0]
        assert res["series"][1].shape == (3, 2)
    for name, attrs, match in (("none.h5", {}, "neither a steps_per_period nor a scene"),
                               ("zero.h5", {"scene": text, "steps_per_period": 0}, "steps_per_period = 0"),
                               ("real.h5", {"scene": text, "steps_per_period": 1000.5}, "not a whole number")):
        path = _file_with_a_checkpoint(tmp_path / name, attrs)
        with pytest.raises(ResultsFileError, match=match):
            read_ensemble(path)
        assert len(read_ensemble(path, running_as_censored=False)["replicas"]["gamma"]) == 1


def test_a_light_copy_keeps_every_result_with_checksums_and_replaces_its_target_whole(tmp_path):
    """An angle series of 9 MB (a long --record-angles run) is kept (the results, whatever their size; the pool's
    grain arrays are what is left out), every chunked dataset carries its checksum, and a copy that fails leaves
    the earlier copy standing."""
    whole = tmp_path / "whole.h5"
    with ResultsWriter(whole, attrs={"scene": SMALL.read_text(), "steps_per_period": 1000}) as w:
        first = w.add_pool([_state(1)], outlet_width=4.2)
        w.add_replica(angles=[170.0] * 16, series=np.full((70000, 16), 150.0), **_row(pool_state=first))
    light = tmp_path / "light.h5"
    light.write_bytes(b"an earlier copy")
    (tmp_path / "bad.h5").write_bytes(b"not a results file")
    with pytest.raises((ResultsFileError, OSError)):
        write_light_copy(tmp_path / "bad.h5", light)
    (tmp_path / "bad.h5").unlink()
    assert light.read_bytes() == b"an earlier copy"
    write_light_copy(whole, light)
    res = read_ensemble(light)
    assert res["series"][0].shape == (70000, 16) and (res["series"][0] == 150.0).all()
    with h5py.File(light) as f:
        assert f["arch_series/angles"].fletcher32 and f["replicas/gamma"].fletcher32 and f["pool/seed"].fletcher32
        assert "left_out:x" in f["pool"].attrs and "x" not in f["pool"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["light.h5", "whole.h5"]
    with pytest.raises(ConfigError, match="is the results file itself"):
        write_light_copy(whole, whole)


def test_a_light_copy_reads_as_the_whole_file(tmp_path):
    whole = _file_with_a_checkpoint(tmp_path / "whole.h5", {"scene": SMALL.read_text(), "steps_per_period": 1000})
    light = tmp_path / "light.h5"
    write_light_copy(whole, light)
    a, b = read_ensemble(whole), read_ensemble(light)
    for k in a["replicas"]:
        assert a["replicas"][k].tobytes() == b["replicas"][k].tobytes(), k
    assert a["arch_angles"].tobytes() == b["arch_angles"].tobytes()
    assert a["series"].keys() == b["series"].keys()
    for group in ("pool", "checkpoint"):
        ra, rb = read_pool_rows(whole, group), read_pool_rows(light, group)
        assert ra.keys() == rb.keys()
        for k in ra:
            same = ([x.tolist() for x in ra[k]] == [x.tolist() for x in rb[k]] if k.startswith("arch_") else
                    ra[k].tobytes() == rb[k].tobytes())
            assert same, (group, k)
    assert read_pool_rows(light)["grain_count"].tolist() == [3, 4]
    with h5py.File(light) as f:
        assert "x" not in f["pool"] and read_attrs(f["pool"])["left_out:x"] == "(7, 2) float64"
    with pytest.raises(ResultsFileError, match="pool lacks"):  # the states are not whole
        read_pool(light)
    assert read_rejected(light)["seed"].tolist() == [7]


def test_the_writer_answers_what_the_command_line_asks(tmp_path):
    with ResultsWriter(tmp_path / "r.h5", attrs={"scene": "x"}) as w:
        assert w.pool_states(4.2) == [] and w.rejected_seeds(4.2) == [] and w.summary() == []
        w.add_pool([_state(1), _state(2)], [(5, 10), (6, 12)], outlet_width=4.2)
        w.add_pool([_state(8, outlet_width=3.8)], [(9, 11)], outlet_width=3.8)
        assert [(r, s.seed) for r, s in w.pool_states(4.2)] == [(0, 1), (1, 2)]
        assert [(r, s.seed) for r, s in w.pool_states()] == [(0, 1), (1, 2), (2, 8)]
        assert w.rejected_seeds(4.2) == [5, 6] and w.rejected_seeds(3.8) == [9]
        w.add_replica(**_row(unclog_time=10.0))
        w.add_replica(**_row(unclog_time=20.0, pool_state=1))
        w.add_replica(**_row(unclog_time=np.nan, censored=True, gamma=2.8))
        w.add_replica(**_row(unclog_time=np.nan, failed=True, gamma=2.8, pool_state=1))
        rows = w.summary()
    # the Kaplan-Meier median: 10 (S = 1/2 after it) at Gamma 14; at 2.8 not reached, the censored replica followed
    # to 2000 (the failed one has no follow-up recorded and is left out)
    assert rows == [{"outlet_width": 4.2, "gamma": 2.8, "waveform": -1, "replicas": 2, "censored": 1, "failed": 1,
                     "unclogged": 0, "median_unclog_time": rows[0]["median_unclog_time"], "followed": 2000.0,
                     "mean_unclog_time": rows[0]["mean_unclog_time"]},
                    {"outlet_width": 4.2, "gamma": 14.0, "waveform": -1, "replicas": 2, "censored": 0, "failed": 0,
                     "unclogged": 2, "median_unclog_time": 10.0, "followed": 20.0, "mean_unclog_time": 15.0}]
    assert np.isnan(rows[0]["mean_unclog_time"]) and np.isnan(rows[0]["median_unclog_time"])
    assert replica_summary(read_results(tmp_path / "r.h5")["replicas"])[1] == rows[1]
    rej = read_rejected(tmp_path / "r.h5")
    assert rej["seed"].tolist() == [5, 6, 9] and rej["grains_left"].tolist() == [10, 12, 11]
    assert rej["outlet_width"].tolist() == [4.2, 4.2, 3.8]


def test_failures_read_with_the_columns_a_file_predates(tmp_path):
    from warpgran.guards import Failure

    path = tmp_path / "r.h5"
    with ResultsWriter(path, attrs={"scene": "x"}) as w:
        pass
    empty = read_failures(path)
    assert all(len(v) == 0 for v in empty.values()) and "cause" in empty
    with ResultsWriter(path, resume=True) as w:
        w.add_failure(Failure(world=0, step=10, quantity="overlap", value=0.7, suggested_dt=5e-5, limit=0.5,
                              cause="too deep"), seed=3, stage="pool")
    with h5py.File(path, "r+") as f:  # as written before a failure had a limit and a cause
        del f["failures/limit"], f["failures/cause"]
    got = read_failures(path)
    assert got["stage"].tolist() == ["pool"] and got["quantity"].tolist() == ["overlap"]
    assert (got["seed"][0], got["step"][0], got["value"][0]) == (3, 10, 0.7)
    assert np.isnan(got["limit"][0]) and got["cause"].tolist() == [""]


def test_resume_is_refused_for_another_file_scene_or_precision(tmp_path):
    text = SMALL.read_text()
    with ResultsWriter(tmp_path / "r.h5", attrs={"scene": text, "precision": "float64"}):
        pass
    with ResultsWriter(tmp_path / "old.h5", attrs={"scene": text}):  # before the precision attribute
        pass
    with h5py.File(tmp_path / "settle.h5", "w") as f:
        f.create_group("settle")
    ok = dict(scene_text=text, precision="float64", scene_name="small.toml")
    check_resumable(tmp_path / "r.h5", **ok)
    check_resumable(tmp_path / "old.h5", **ok)
    for path, kw, match in (
            ("settle.h5", ok, "settle.h5 is not a warpgran results file \\(no replicas group\\)"),
            ("r.h5", dict(ok, scene_text="name = 'other'"), "r.h5 was written for another scene text than small.toml"),
            ("r.h5", dict(ok, precision="float32"), "in precision float64, not float32 \\(pass --precision float64\\)"),
            # a file from before the attribute ran in its scene's precision (float64), not in whatever is asked
            ("old.h5", dict(ok, precision="float32"), "in precision float64, not float32"),
            ("missing.h5", ok, "missing.h5: no such file")):
        with pytest.raises(ConfigError, match=match) as e:
            check_resumable(tmp_path / path, **kw)
        assert str(e.value).startswith("--resume: ") or path == "missing.h5"


def _variable_length_strings(path) -> list[str]:
    """Every attribute of the file at ``path`` whose strings live in the global heap (variable length)."""
    found = []

    def visit(name, obj):
        for k in obj.attrs:
            info = h5py.check_string_dtype(obj.attrs.get_id(k).dtype)
            if info is not None and info.length is None:
                found.append(f"{name}:{k}")

    with h5py.File(path) as f:
        visit("/", f)
        f.visititems(visit)
    return found


def test_every_string_attribute_warpgran_writes_has_a_fixed_length(tmp_path):
    """HDF5 loops forever on a damaged global heap, where variable-length strings live (io.put_attrs): no file
    warpgran writes holds one, and the strings read back as str (lists of str) whatever their characters."""
    from types import SimpleNamespace

    text = SMALL.read_text() + "# d\u2081 = 1, \u0393 = 14\n"
    whole = _file_with_a_checkpoint(tmp_path / "whole.h5", {"scene": text, "steps_per_period": 1000, "empty": ""})
    write_light_copy(whole, tmp_path / "light.h5")
    with ResultsWriter(tmp_path / "b.h5", attrs={"scene": text, "steps_per_period": 1000}) as w:
        w.add_pool([_state(5)], [], outlet_width=4.2)
        w.add_replica(angles=[170.0], series=np.full((4, 1), 170.0), **_row(seed=5))
        w.mark_complete({"shard": "0/2"})
    merge_results([tmp_path / "b.h5"], tmp_path / "merged.h5")
    model = SimpleNamespace(device="cpu", precision=SimpleNamespace(value="float64"), world_count=1,
                            grain_world_np=np.zeros(2, np.int32), grain_radius_np=np.full(2, 0.5))
    with SettleWriter(tmp_path / "settle.h5", model=model, dt=1e-4, command="warpgran settle \u0393") as s:
        s.append(0.0, np.zeros(1))
        s.finish(np.zeros((2, 2)))
    for name in ("whole.h5", "light.h5", "b.h5", "merged.h5", "settle.h5"):
        assert _variable_length_strings(tmp_path / name) == [], name
    a = read_results(tmp_path / "light.h5")["attrs"]
    assert a["scene"] == text and a["empty"] == "" and isinstance(a["warpgran_version"], str)
    assert read_results(tmp_path / "merged.h5")["attrs"]["sources"] == [str(tmp_path / "b.h5")]
    with h5py.File(tmp_path / "settle.h5") as f:
        assert read_attrs(f)["command"] == "warpgran settle \u0393"


def test_files_with_variable_length_strings_still_read(tmp_path):
    """Files written before io.put_attrs hold h5py's default variable-length strings: they read as before."""
    path = _file_with_a_checkpoint(tmp_path / "old.h5", {"steps_per_period": 1000})
    with h5py.File(path, "r+") as f:
        f.attrs["scene"] = SMALL.read_text()
        f.attrs["sources"] = ["a.h5", "b.h5"]
    assert _variable_length_strings(path)
    a = read_results(path)["attrs"]
    assert a["scene"] == SMALL.read_text() and a["sources"] == ["a.h5", "b.h5"]


def test_write_whole_leaves_the_old_file_when_it_fails(tmp_path, monkeypatch):
    """A text file is replaced whole or not at all: a failure before the rename (a kill, a full disk) leaves the
    old contents and no temporary file."""
    import os

    from warpgran.io import write_whole

    path = tmp_path / "summary.json"
    write_whole(path, "old")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]

    def fail(src, dst):
        raise OSError("no space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="no space"):
        write_whole(path, "new")
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    monkeypatch.undo()
    write_whole(path, "new")
    assert path.read_text() == "new"


def test_benchmark_records_are_appended_and_a_foreign_file_is_refused(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
    from records import append_records

    path = tmp_path / "bench" / "engine.json"
    append_records(path, {"a": 1})
    assert append_records(path, {"b": 2}, {"c": 3}) == [{"a": 1}, {"b": 2}, {"c": 3}]
    assert json.loads(path.read_text()) == [{"a": 1}, {"b": 2}, {"c": 3}]
    other = tmp_path / "other.json"
    other.write_text('{"not": "a list"}')
    with pytest.raises(SystemExit, match="not a list of benchmark records"):
        append_records(other, {"a": 1})
    assert json.loads(other.read_text()) == {"not": "a list"}
    broken = tmp_path / "broken.json"
    broken.write_text('[{"a": 1}, {"b"')
    with pytest.raises(SystemExit, match="not a readable JSON file"):
        append_records(broken, {"a": 1})
    assert broken.read_text() == '[{"a": 1}, {"b"'


def test_two_benchmarks_appending_to_one_record_file_keep_every_record(tmp_path):
    """Four processes append 25 records each at once: all 100 are there (a read-extend-write without the lock,
    or a shared temporary name, loses some), and the written file has the usual permissions."""
    import stat
    import subprocess
    import sys

    tools = Path(__file__).resolve().parents[1] / "tools"
    path = tmp_path / "engine.json"
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from records import append_records\n"
            "for k in range(25): append_records(sys.argv[2], {'writer': sys.argv[3], 'k': k})")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tools), str(path), str(w)]) for w in range(4)]
    assert [p.wait(timeout=120) for p in procs] == [0] * 4
    records = json.loads(path.read_text())
    assert sorted((r["writer"], r["k"]) for r in records) == [(str(w), k) for w in range(4) for k in range(25)]
    assert stat.S_IMODE(path.stat().st_mode) == 0o644 & ~_umask_now()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".engine.json.lock", "engine.json"]


def _umask_now() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_an_ensemble_numbers_the_pool_states_across_its_files(tmp_path):
    """Two parts, each with a pool of two states and a replica of each: read together their pool_state counts the
    first file's pool, then the second's, as merge_results numbers them (a lab's pairs are keyed by it); a
    checkpointed replica of the second file is numbered so too."""
    paths = []
    for part, seeds in enumerate(((1, 2), (3, 4))):
        path = tmp_path / f"part{part}.h5"
        with ResultsWriter(path, attrs={"scene": SMALL.read_text(), "steps_per_period": 1000}) as w:
            first = w.add_pool([_state(s) for s in seeds], outlet_width=4.2)
            w.add_replica(angles=[170.0], **_row(pool_state=first, seed=seeds[0]))
            if part == 1:
                w.save_checkpoints([(first + 1, 14.0, _state(seeds[1]), 2000, None)])
            else:
                w.add_replica(angles=[170.0], **_row(pool_state=first + 1, seed=seeds[1]))
        paths.append(path)
    rep = read_ensemble(paths)["replicas"]
    assert rep["pool_state"].tolist() == [0, 1, 2, 3] and rep["seed"].tolist() == [1, 2, 3, 4]
    assert rep["running"].tolist() == [False, False, False, True]
    merged = tmp_path / "merged.h5"
    merge_results(paths, merged, allow_running=True)
    assert read_results(merged)["replicas"]["pool_state"].tolist() == [0, 1, 2]


def test_a_linked_results_file_is_written_through_its_link(tmp_path):
    """--out a symbolic link: a resumed (or replaced) file is its target, updated; the link stays a link, and a
    second writer through the target's own name is refused by the one lock."""
    store = tmp_path / "store"
    store.mkdir()
    real = _file_with_a_checkpoint(store / "real.h5", {"scene": "x"})
    link = tmp_path / "link.h5"
    link.symlink_to(real)
    with ResultsWriter(link, resume=True) as w:
        w.add_replica(angles=[170.0], **_row(seed=9))
        with pytest.raises(ConfigError):
            ResultsWriter(real, resume=True)
    assert link.is_symlink() and len(read_results(real)["replicas"]["seed"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.h5", "store"]


def test_a_labs_waveforms_are_stored_as_strict_json_and_read_by_one_owner():
    """run_attrs writes a ramp's missing RMS level as null (JSON has no NaN), lab_waveforms reads it, and reads an
    older file's NaN tokens too; a file that is no lab's has none; a part attribute run_attrs does not know is
    refused (a merge would copy it as shared)."""
    import math

    from warpgran.io import lab_waveforms, run_attrs
    from warpgran.waveforms import lab_from_text

    lab = lab_from_text('[[waveform]]\nname = "ramp"\nkind = "ramp"\nfrequency = 10.0\ngamma_rate = 0.5\n'
                        'gamma_max = 14.0\n')
    scene = load_scene(SMALL)
    attrs = run_attrs(scene, device="cpu", first_seed=1, command="x", lab=lab, lab_path="l.toml", pool_source="p.h5")

    def refuse(name):
        raise AssertionError(f"{name} in the waveforms attribute: not JSON")

    (stored,) = json.loads(attrs["waveforms"], parse_constant=refuse)
    assert stored["name"] == "ramp" and stored["rms_acceleration"] is None
    assert lab_waveforms(attrs)[0]["rms_acceleration"] is None and attrs["steps_per_period"] == 1000
    assert math.isnan(lab_waveforms({"lab": "x", "waveforms": '[{"rms_acceleration": NaN}]'})[0]["rms_acceleration"])
    assert lab_waveforms(run_attrs(scene, device="cpu", first_seed=1, command="x")) is None
    with pytest.raises(ValueError, match="not part attributes"):
        run_attrs(scene, device="cpu", first_seed=1, command="x", seed_count=3)


def test_a_file_of_a_newer_format_is_refused_and_an_older_one_is_brought_up_on_resume(tmp_path):
    from warpgran.io import FORMAT_VERSION

    path = _file_with_a_checkpoint(tmp_path / "r.h5", {"scene": SMALL.read_text(), "steps_per_period": 1000})
    assert read_results(path)["attrs"]["format_version"] == FORMAT_VERSION
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(ResultsFileError, match=f"format_version = {FORMAT_VERSION + 1}: this warpgran reads versions"):
        read_results(path)
    with h5py.File(path, "r+") as f:
        del f.attrs["format_version"]  # a file from before the attribute: version 1, read as before
        del f["replicas/healthy_until"]
    assert np.isnan(read_results(path)["replicas"]["healthy_until"]).all()
    with ResultsWriter(path, resume=True):
        pass
    assert read_results(path)["attrs"]["format_version"] == FORMAT_VERSION


def test_a_failed_replica_and_its_failure_are_committed_together(tmp_path, monkeypatch):
    """Every commit of the file (interval 0: one after each edit) holds as many vibrate-stage failure rows as
    failed replica rows: a kill between two commits cannot leave a failed row without its failure's record,
    which a resume (it skips a replica whose row is in the file) would never write."""
    from warpgran.guards import Failure
    from warpgran.io import SnapshotFile

    path = tmp_path / "r.h5"
    seen = []
    commit = SnapshotFile.commit

    def counting(self, *, force=True):
        f = self.file
        failed = int(f["replicas/failed"][:].sum()) if "replicas/failed" in f else 0
        fails = int((f["failures/stage"][:] == b"vibrate").sum()) if "failures/stage" in f else 0
        seen.append((failed, fails))
        return commit(self, force=force)

    monkeypatch.setattr(SnapshotFile, "commit", counting)
    row = dict(gamma=14.0, outlet_width=2.6, unclog_time=float("nan"), censored=False, failed=True, grains_left=12,
               arch_size=4, t_max=100.0, seed=7, pool_state=0)
    fail = Failure(world=0, step=500, quantity="overlap", value=0.7, suggested_dt=5e-5, limit=0.5, cause="deep")
    with ResultsWriter(path, attrs={"scene": "x"}, interval=0.0) as w:
        w.add_replica(angles=[150.0, 170.0], **dict(row, failed=False, censored=True))
        r = w.add_replica(angles=[150.0, 170.0], failure=fail, **row)
    assert r == 1 and seen and all(a == b for a, b in seen) and seen[-1] == (1, 1)
    got = read_failures(path)
    assert got["replica"].tolist() == [1] and got["seed"].tolist() == [7] and got["stage"].tolist() == ["vibrate"]
    assert got["outlet_width"].tolist() == [2.6] and got["step"].tolist() == [500]
