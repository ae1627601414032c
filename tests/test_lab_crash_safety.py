"""Nothing is lost in a lab either: ``warpgran lab`` killed at any moment (SIGKILL, chosen from its progress output:
right after the pool's commit, during the vibration before any replica finished, right after a replica's commit,
between later commits, and a resumed lab killed right after it loaded a checkpoint or after a replica of it
finished) leaves no results file or one that plain h5py opens, and ``--resume`` finishes it with the uninterrupted
lab's rows, bitwise on every column of a row (the walls' cost and healthy_until included) and the arch angles and
their series, none lost or doubled. SIGINT and SIGTERM save the running replicas with their walls' cost so far, print
one line and exit with 130 and 143; a signal whose exception Python would swallow (raised inside a finalizer)
still stops the command at once in one line. And ``warpgran settle``: a kill leaves the old file (``--overwrite``)
or a readable one whose records are whole, bitwise the uninterrupted settle's first ones.

The lab runs on a pool of the tiny scene (tests/conftest.py, fill seeds 1-3, made once by ``warpgran run``) under
three waveforms (a sine, taps, noise; 9 replicas in 4 slots, ~2 s of vibration on one core) with
``--commit-every 0``, so that every replica is committed as it finishes.
"""

import os
import re
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from conftest import random_batch, three_waveform_lab, tiny_scene

from warpgran.cli import main
from warpgran.io import RESULTS_FIELDS, read_results, read_settle

ENV = dict(os.environ, PYTHONUNBUFFERED="1")
LAB = three_waveform_lab(40.0)
STATES, WAVES = 3, 3


def lab_args(scene, pool, text, out, *extra):
    return ["lab", str(scene), "--pool", str(pool), "--waveforms", str(text), "--slots", "4", "--commit-every", "0",
            "--record-angles", "--out", str(out), *extra]


def command(*args):
    return [sys.executable, "-m", "warpgran.cli", *map(str, args)]


def table(path) -> dict:
    """{(pool_state, waveform): every column of the row, its arch angles and its angle series, as bytes} of a lab's
    results file, checking that plain h5py opens it and that no replica is there twice."""
    with h5py.File(path, "r") as f:
        assert "replicas" in f
    res = read_results(path)
    rep = res["replicas"]
    rows = {}
    for i in range(len(rep["pool_state"])):
        key = (int(rep["pool_state"][i]), int(rep["waveform"][i]))
        assert key not in rows, f"replica {key} is in {path} twice"
        rows[key] = (tuple(np.asarray(rep[k][i]).tobytes() for k in RESULTS_FIELDS),
                     res["arch_angles"][i].tobytes(), res["series"][i].tobytes())
    return rows


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """The tiny scene, its pool (``warpgran run``), the lab file, and the uninterrupted lab's rows."""
    d = tmp_path_factory.mktemp("lab")
    scene = tiny_scene(d)
    pool = d / "pool.h5"
    assert main(["run", str(scene), "--fill-seeds", str(STATES), "--gamma", "14", "--t-max", "8",
                 "--out", str(pool)]) == 0
    assert len(read_results(pool)["replicas"]["pool_state"]) == STATES
    text = d / "lab.toml"
    text.write_text(LAB)
    whole = d / "whole.h5"
    assert main(lab_args(scene, pool, text, whole)) == 0
    rows = table(whole)
    assert sorted(rows) == [(p, w) for p in range(STATES) for w in range(WAVES)]
    rep = read_results(whole)["replicas"]
    # a lab whose replicas end at other times (so that kills fall between commits) with their walls' cost
    assert rep["censored"].any() and not rep["censored"].all() and np.isfinite(rep["wall_work"]).all()
    return scene, pool, text, rows


def run_until(cmd, cwd, trigger: str, delay: float = 0.0, sig=signal.SIGKILL, stream: str = "stderr"):
    """Start ``cmd``, wait for a line of ``stream`` matching ``trigger``, wait ``delay`` seconds more (a moment in
    the stage the line begins, not a synchronisation), send ``sig``; returns (return code, the stream's text,
    the other stream's text, whether the process was still running when signalled)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=cwd)
    lines = []
    pattern = re.compile(trigger)
    try:
        for line in getattr(proc, stream):
            lines.append(line)
            if pattern.search(line):
                break
        else:
            proc.wait()
            raise AssertionError(f"the process ended before {trigger!r}:\n{''.join(lines)}{proc.stderr.read()}")
        if delay:
            time.sleep(delay)
        alive = proc.poll() is None
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=300)
        mine, other = (out, err) if stream == "stdout" else (err, out)
        return proc.returncode, "".join(lines) + (mine or ""), other or "", alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def resume(args, cwd):
    done = subprocess.run(command(*args, "--resume"), capture_output=True, text=True, env=ENV, cwd=cwd, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    return done


def assert_finished_as_uninterrupted(args, out, expected, cwd):
    """``--resume`` finishes ``out`` with the uninterrupted lab's rows, bitwise, counts them all in its summary, and
    leaves nothing of the writer's beside the file."""
    done = resume(args, cwd)
    assert table(out) == expected
    for name in ("sine", "taps", "noise"):
        assert f"waveform {name}: {STATES} replicas" in done.stdout, done.stdout
    with h5py.File(out, "r") as f:
        assert len(f["pool/seed"]) == STATES and "checkpoint" not in f  # the pool once, no checkpoint left
    assert sorted(p.name for p in cwd.iterdir()) == [out.name]


# (the progress line that marks a moment, seconds after it): the pool's commit into the lab's file (the states from
# --pool), the vibration before any replica finished, right after the first replica's commit, between later ones
MOMENTS = [("clogged states from", 0.0), ("unclog .*done 0/9", 0.3), ("unclog .*done 1/9", 0.0),
           ("unclog .*done [4-6]/9", 0.05)]


@pytest.mark.slow  # each lab test ~5-7 s on one core, with the module's pool and lab ~14 s alone
@pytest.mark.parametrize("trigger,delay", MOMENTS, ids=["pool", "vibration", "after-commit", "later"])
def test_a_killed_lab_is_readable_and_resumes_to_the_same_rows(lab, tmp_path, trigger, delay):
    scene, pool, text, expected = lab
    out = tmp_path / "killed.h5"
    args = lab_args(scene, pool, text, out)
    code, err, _, alive = run_until(command(*args), tmp_path, trigger, delay)
    assert alive and code == -signal.SIGKILL, err
    if out.exists():  # no file, or one that plain h5py opens, with every row it holds whole
        part = table(out)
        assert all(expected[k] == v for k, v in part.items())
        if trigger.startswith("unclog .*done 1"):
            assert len(part) >= 1  # the replica whose commit the line reported
    assert_finished_as_uninterrupted(args, out, expected, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_a_signal_saves_the_running_replicas_with_their_cost_and_resume_finishes_bitwise(lab, tmp_path, sig, code):
    scene, pool, text, expected = lab
    out = tmp_path / "stopped.h5"
    args = lab_args(scene, pool, text, out)
    rc, err, _, alive = run_until(command(*args), tmp_path, "unclog .*done [1-3]/9", sig=sig)
    assert alive and rc == code, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(rf"warpgran lab: stopped by {sig.name}: [1-4] running replicas saved in .*stopped\.h5; "
                        r"continue with --resume", last), last
    with h5py.File(out, "r") as f:
        running = len(f["checkpoint/pool_state"])
        finished = len(f["replicas/seed"])
        cost = f["checkpoint/wall_cost"][()]
    assert running >= 1 and finished >= 1 and running + finished <= STATES * WAVES
    assert np.isfinite(cost).all() and (cost[:, 1] > 0).all()  # the walls' cost so far, for each running replica
    done = resume(args, tmp_path)
    assert f"{running} replicas continue from the checkpoint" in done.stderr
    assert table(out) == expected


SWALLOWED = """
import os, signal, sys
from warpgran import cli

class Finalised:
    def __del__(self):  # the signal lands here: Python only prints what a finalizer raises, and goes on
        os.kill(os.getpid(), signal.{sig})
        sum(range(100))

def command(args):
    with cli._GracefulStop() if {graceful} else open(os.devnull):
        if {graceful}:
            os.kill(os.getpid(), signal.SIGINT)  # the first signal: stop at the next check
        Finalised()
        print("went on", file=sys.stderr)
        return 0

cli._COMMANDS["check"] = command
sys.exit(cli.main(["check", "scene.toml"]))
"""


@pytest.mark.parametrize("sig,graceful", [("SIGINT", True), ("SIGTERM", True), ("SIGTERM", False)],
                         ids=["second-SIGINT", "second-SIGTERM", "SIGTERM"])
def test_a_signal_raised_inside_a_finalizer_still_stops_at_once_in_one_line(tmp_path, sig, graceful):
    """A lab's second SIGINT once landed in a weakref callback of h5py's: Python printed the exception as "Exception
    ignored" with its traceback and the lab went on to its graceful stop. Such a signal (the second one of a run, or
    the one SIGTERM of any other command) stops the command at once, with its one line."""
    done = subprocess.run([sys.executable, "-c", SWALLOWED.format(sig=sig, graceful=graceful)], capture_output=True,
                          text=True, env=ENV, cwd=tmp_path, timeout=120)
    assert done.returncode == 128 + getattr(signal, sig), done.stderr
    assert done.stderr.strip().splitlines()[-1] == f"warpgran check: interrupted ({sig})", done.stderr
    assert "went on" not in done.stderr and "Traceback" not in done.stderr and "Exception" not in done.stderr


@pytest.fixture
def checkpointed(lab, tmp_path):
    """A lab stopped at its first check (``--time-limit 0``): every replica of the first batch in the checkpoint."""
    scene, pool, text, expected = lab
    out = tmp_path / "checkpointed.h5"
    args = lab_args(scene, pool, text, out)
    assert main(args + ["--time-limit", "0"]) == 0
    with h5py.File(out, "r") as f:
        assert len(f["checkpoint/pool_state"]) == 4 and len(f["replicas/seed"]) == 0
    return args, out, expected


@pytest.mark.slow
@pytest.mark.parametrize("trigger", ["continue from the checkpoint", "unclog .*done [1-3]/9"],
                         ids=["loaded", "after-commit"])
def test_a_resumed_lab_killed_after_its_checkpoint_resumes_to_the_same_rows(checkpointed, tmp_path, trigger):
    """A resumed lab killed right after it read its checkpoint, or after a checkpointed replica's row was committed
    (the file then holds that row and its stale checkpoint entry: it must count once), is finished by the next
    --resume as if never stopped."""
    args, out, expected = checkpointed
    code, err, _, alive = run_until(command(*args, "--resume"), tmp_path, trigger)
    assert alive and code == -signal.SIGKILL, err
    part = table(out)
    assert all(expected[k] == v for k, v in part.items())
    assert_finished_as_uninterrupted(args, out, expected, tmp_path)
    # a finished lab: no replica left running (its checkpoint entries once stayed, and merge refused the file)
    merged = tmp_path.parent / f"{tmp_path.name}-merged.h5"
    assert main(["merge", str(out), "--out", str(merged)]) == 0
    assert table(merged) == expected


# -- warpgran settle ----------------------------------------------------------------------------------------------
SETTLE = ["settle", "--worlds", "2", "--grains", "100", "--max-time", "3"]


@pytest.fixture(scope="module")
def settled(tmp_path_factory):
    """The records (time, kinetic energy per world) of the uninterrupted settle."""
    out = tmp_path_factory.mktemp("settle") / "whole.h5"
    assert main(SETTLE + ["--out", str(out)]) in (0, 1)  # 1: not settled by --max-time, which is all it needs
    s = read_settle(out)
    return s["time"], s["kinetic_energy"]


def assert_whole_records(path, settled, at_least: int):
    """``path`` reads as a settle file without the final positions, its records whole and bitwise the first of the
    uninterrupted settle's."""
    s = read_settle(path)
    n = len(s["time"])
    assert n >= at_least and "x" not in s
    assert s["time"].tobytes() == settled[0][:n].tobytes()
    assert s["kinetic_energy"].tobytes() == settled[1][:n].tobytes()


def test_settle_killed_over_an_existing_file_leaves_it_or_a_readable_new_one(settled, tmp_path):
    """--overwrite: the old file stands until the new one holds a record (replaced then at once); a kill after that
    leaves the new file, readable, its records whole."""
    out = tmp_path / "settle.h5"
    old = tmp_path / "old.h5"
    assert main(SETTLE + ["--max-time", "0.5", "--out", str(old)]) in (0, 1)
    shutil.copy(old, out)
    before = out.read_bytes()
    args = SETTLE + ["--out", str(out), "--overwrite"]
    code, _, _, alive = run_until(command(*args), tmp_path, "^settling", stream="stderr")
    assert alive and code == -signal.SIGKILL
    if out.read_bytes() != before:
        assert_whole_records(out, settled, 1)
    code, text, _, alive = run_until(command(*args), tmp_path, r"settle: t = +1\.5", stream="stderr")
    assert alive and code == -signal.SIGKILL, text
    assert out.read_bytes() != before
    assert_whole_records(out, settled, 1)
    # (a SIGKILL leaves the writer's hidden work copy and lock beside the file: the next writer of it removes them)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == ["old.h5", "settle.h5"]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_settle_stopped_by_a_signal_keeps_whole_records_and_says_so_in_one_line(settled, tmp_path, sig, code):
    """The records so far are committed (all of them, or the last snapshot's where the signal cut one off)."""
    out = tmp_path / "settle.h5"
    rc, err, _, alive = run_until(command(*SETTLE, "--out", out), tmp_path, r"settle: t = +1\.5", sig=sig,
                                  stream="stderr")
    assert alive and rc == code, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == f"warpgran settle: interrupted ({sig.name})", err
    assert_whole_records(out, settled, 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["settle.h5"]


def test_a_settle_record_cut_off_by_an_exception_is_not_committed(tmp_path):
    """A record whose append raised half-way (a signal, a full disk) must not reach the file: the last snapshot
    stands, with whole records (the time and the kinetic energy of equal length)."""
    from warpgran.io import SettleWriter

    model = random_batch(0, "float64", worlds=2)
    out = tmp_path / "settle.h5"
    out.write_bytes(b"the old file")
    with pytest.raises(TypeError):  # h5py: cannot broadcast (3,) -> (2,)
        with SettleWriter(out, model=model, dt=1e-4, overwrite=True, interval=3600.0) as w:
            w.append(0.5, np.array([1.0, 2.0]))  # replaces the old file at once (its first record)
            w.append(1.0, np.array([3.0, 4.0]))  # throttled: in the work copy only
            w.append(1.5, np.array([5.0, 6.0, 7.0]))  # the time written, the energy refused
    s = read_settle(out)
    assert s["time"].tolist() == [0.5] and s["kinetic_energy"].tolist() == [[1.0, 2.0]]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["settle.h5"]
