"""Nothing is lost: a run killed at any moment (SIGKILL, chosen from its progress output) leaves no results file
or one that plain h5py opens, and ``--resume`` finishes the job with the uninterrupted run's replicas, bitwise
(same seeds, same unclogging times), none lost or doubled. SIGINT and SIGTERM save the running replicas as a
checkpoint, print one line and exit with 130 and 143.

The runs are subprocesses of ``warpgran run`` on a shortened small scene (the fill lower and the settle
bounded, so that the whole job takes ~8 s on one core) with three replicas at Gamma = 5.6, and
``--commit-every 0`` so that kills during the vibration also fall between committed replicas.
"""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from warpgran.io import read_results
from conftest import tiny_scene

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["--replicas", "3", "--gamma", "5.6", "--t-max", "150", "--commit-every", "0", "--record-angles"]
KEYS = ("seed", "gamma", "unclog_time", "censored", "grains_left", "arch_size", "t_max", "failed")


def command(scene, out, *extra):
    return [sys.executable, "-m", "warpgran.cli", "run", str(scene), *ARGS, "--out", str(out), *extra]


ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def table(path) -> dict:
    """{(seed, gamma): row} of a results file, checking that no replica is there twice."""
    with h5py.File(path, "r") as f:
        g = f["replicas"]
        cols = {k: g[k][()] for k in KEYS}
    rows = {}
    for i in range(len(cols["seed"])):
        key = (int(cols["seed"][i]), float(cols["gamma"][i]))
        assert key not in rows, f"replica {key} is in {path} twice"
        rows[key] = tuple(np.asarray(cols[k][i]).tobytes() for k in KEYS)
    return rows


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    d = tmp_path_factory.mktemp("baseline")
    scene = tiny_scene(d)
    out = d / "baseline.h5"
    done = subprocess.run(command(scene, out), capture_output=True, text=True, env=ENV, cwd=d, timeout=600)
    assert done.returncode == 0, done.stderr
    rows = table(out)
    assert len(rows) == 3
    return scene, out, rows


def run_until(cmd, cwd, trigger: str, delay: float, sig=signal.SIGKILL):
    """Start ``cmd``, wait for a stderr line matching ``trigger``, wait ``delay`` seconds more, send ``sig``;
    returns (return code, stderr text, whether the process was still running when signalled)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=cwd)
    lines = []
    pattern = re.compile(trigger)
    try:
        for line in proc.stderr:
            lines.append(line)
            if pattern.search(line):
                break
        else:
            raise AssertionError(f"the run ended before {trigger!r}:\n{''.join(lines)}")
        time.sleep(delay)
        alive = proc.poll() is None
        proc.send_signal(sig)
        _, rest = proc.communicate(timeout=300)
        return proc.returncode, "".join(lines) + (rest or ""), alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# (the progress line that marks a stage, seconds after it): fill and model build, settle, flow, clog capture,
# the pool's commit, the vibration, between committed replicas, the end
MOMENTS = [
    ("making 3 clogged states", 0.0), ("making 3 clogged states", 0.4), ("making 3 clogged states", 0.9),
    ("pool .*settle 4", 0.0), ("pool .*settle 4", 0.8), ("pool .*settle 4", 1.6), ("pool .*settle 4", 2.4),
    ("pool .*flow [1-4]", 0.0), ("pool .*flow [1-4]", 0.5), ("pool .*flow [1-4]", 1.0),
    ("pool .*clogged [1-4]", 0.0), ("pool .*clogged [1-4]", 0.3),
    ("pool of 3 states", 0.0), ("vibrating 3 replicas", 0.0),
    ("unclog .*done 0/3", 0.05), ("unclog .*done 0/3", 0.4), ("unclog .*done 0/3", 0.8),
    ("unclog .*done 1/3", 0.0), ("unclog .*done 1/3", 0.2), ("unclog .*done 2/3", 0.0),
]


@pytest.mark.slow  # 20 kills and resumes: ~4 min on 2 cores
@pytest.mark.parametrize("trigger,delay", MOMENTS, ids=[f"{t.split()[0]}-{t.split()[-1]}+{d}" for t, d in MOMENTS])
def test_a_killed_run_is_readable_and_resumes_to_the_same_replicas(baseline, tmp_path, trigger, delay):
    scene, _, expected = baseline
    out = tmp_path / "killed.h5"
    code, err, alive = run_until(command(scene, out), tmp_path, trigger, delay)
    assert alive and code == -signal.SIGKILL, err
    if out.exists():  # no file, or one that plain h5py opens
        with h5py.File(out, "r") as f:
            assert "replicas" in f
    resumed = subprocess.run(command(scene, out, "--resume"), capture_output=True, text=True, env=ENV,
                             cwd=tmp_path, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert table(out) == expected
    # the closing summary counts the file, not only this invocation's replicas
    assert "Gamma = 5.6: 3 replicas" in resumed.stdout
    # nothing of the writer's is left beside the file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed.h5"]


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
@pytest.mark.slow  # 16 s on 2 cores (measured 2026-12-17)
def test_a_signal_saves_the_running_replicas_and_resume_finishes_bitwise(baseline, tmp_path, sig, code):
    scene, _, expected = baseline
    out = tmp_path / "stopped.h5"
    rc, err, alive = run_until(command(scene, out), tmp_path, "unclog .*done 0/3", 0.0, sig=sig)
    assert alive and rc == code, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(rf"warpgran run: stopped by {sig.name}: [1-3] running replicas saved in .*stopped\.h5; "
                        r"continue with --resume", last), last
    with h5py.File(out, "r") as f:
        running = len(f["checkpoint/pool_state"])
        finished = len(f["replicas/seed"])
    assert running >= 1 and running + finished == 3
    resumed = subprocess.run(command(scene, out, "--resume"), capture_output=True, text=True, env=ENV,
                             cwd=tmp_path, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{running} replicas continue from the checkpoint" in resumed.stderr
    assert table(out) == expected


@pytest.mark.slow  # 9 s on 2 cores (measured 2026-12-17)
def test_a_signal_while_the_pool_is_made_stops_at_once_and_resume_makes_it(baseline, tmp_path):
    scene, _, expected = baseline
    out = tmp_path / "pool.h5"
    rc, err, alive = run_until(command(scene, out), tmp_path, "pool .*settle 4", 0.0, sig=signal.SIGINT)
    assert alive and rc == 130, err
    assert err.strip().splitlines()[-1].startswith("warpgran run: stopped by SIGINT: ")
    with h5py.File(out, "r") as f:
        assert "pool" not in f and len(f["replicas/seed"]) == 0
    resumed = subprocess.run(command(scene, out, "--resume"), capture_output=True, text=True, env=ENV,
                             cwd=tmp_path, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert table(out) == expected


@pytest.mark.slow  # 7 s on 2 cores (measured 2026-12-17)
def test_the_file_is_readable_while_a_run_writes_it(baseline, tmp_path):
    """Another process opens the results file with plain h5py at every stage of a run (HDF5 file locking would
    refuse a file held open for writing: the writer only ever renames whole snapshots onto it)."""
    scene, _, _ = baseline
    out = tmp_path / "live.h5"
    proc = subprocess.Popen(command(scene, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            cwd=tmp_path)
    seen = set()
    try:
        while proc.poll() is None:
            if out.exists():
                with h5py.File(out, "r") as f:
                    seen.add(("pool" in f, len(f["replicas/seed"])))
                assert len(read_results(out)["replicas"]["seed"]) >= 0  # and warpgran's own reader
            time.sleep(0.05)
    finally:
        proc.communicate(timeout=300)
    assert proc.returncode == 0
    assert (False, 0) in seen and any(has_pool for has_pool, _ in seen)
