"""A sweep in shards on Dask workers (warpgran.sweep): the same replicas as the serial run, bitwise, with a worker
killed mid-shard, and with the whole sweep killed and resumed; the one-line refusals; the GPU-worker plan."""

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from warpgran.cli import main
from warpgran.io import read_ensemble, read_results
from conftest import tiny_scene

ROOT = Path(__file__).resolve().parents[1]
GAMMAS = ["5.6", "14"]
SWEEP = ["--fill-seeds", "4", "--gamma", *GAMMAS, "--t-max", "60", "--record-angles", "--commit-every", "0"]
KEYS = ("gamma", "outlet_width", "seed", "unclog_time", "censored", "failed", "grains_left", "arch_size", "t_max",
        "unclog_gap")
ENV = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))

distributed = pytest.importorskip("distributed")


def table(paths) -> dict:
    """{(gamma, L, seed): (row bytes, angle series bytes)} of the replicas in ``paths``, none there twice."""
    res = read_ensemble([str(p) for p in paths], running_as_censored=False)
    rep = res["replicas"]
    out = {}
    for i in range(len(rep["seed"])):
        key = (float(rep["gamma"][i]), float(rep["outlet_width"][i]), int(rep["seed"][i]))
        assert key not in out, f"replica {key} is there twice"
        out[key] = (tuple(np.asarray(rep[k][i]).tobytes() for k in KEYS), res["series"][i].tobytes())
    return out


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    """The serial run of the sweep: in-process, one file."""
    d = tmp_path_factory.mktemp("serial")
    scene = tiny_scene(d)
    assert main(["sweep", str(scene), *SWEEP, "--out", str(d / "serial.h5")]) == 0
    rows = table([d / "serial.h5"])
    assert len(rows) == 8
    return scene, rows


def parts_of(folder: Path) -> list[Path]:
    return sorted(folder.glob("L*.h5"))


@pytest.mark.slow
def test_two_workers_give_the_serial_replicas_bitwise(serial, tmp_path):
    scene, rows = serial
    out = tmp_path / "parts"
    assert main(["sweep", str(scene), *SWEEP, "--workers", "2", "--shard-seeds", "2", "--out", str(out)]) == 0
    parts = parts_of(out)
    assert len(parts) == 2
    assert table(parts) == rows
    attrs = read_results(parts[0])["attrs"]  # provenance of each part
    assert attrs["complete"] and attrs["host"] and attrs["device_name"].startswith("cpu")
    assert '"first_seed": 1' in attrs["shard"] and attrs["warp_version"] and attrs["warpgran_version"]
    # a sweep run again with --resume finds every shard complete and recomputes nothing
    before = [p.stat().st_mtime_ns for p in parts]
    assert main(["sweep", str(scene), *SWEEP, "--workers", "2", "--shard-seeds", "2", "--out", str(out),
                 "--resume"]) == 0
    assert [p.stat().st_mtime_ns for p in parts] == before


@pytest.mark.slow
def test_a_worker_killed_mid_shard_is_retried_and_nothing_is_lost_or_doubled(serial, tmp_path):
    from warpgran.sweep import ShardJob, make_client, plan_shards, run_sweep

    from warpgran.scene import load_scene

    scene, rows = serial
    out = tmp_path / "parts"
    out.mkdir()
    job = ShardJob(scene=load_scene(scene).model_copy(update={"protocol": load_scene(scene).protocol.model_copy(
        update={"t_max_periods": 60.0})}), gammas=(5.6, 14.0), slots=64, device="cpu", check_steps=1000,
        record_angles=True, out_dir=str(out), commit_every=0.0)
    shards = plan_shards([2.6], fill_seeds=4, seed=1, shard_seeds=2)
    killed = []
    with make_client(workers=2) as client:
        pids = list(client.run(os.getpid).values())

        def kill_one():  # once a part has committed replicas (the shard is mid-way), SIGKILL its worker's process
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and not killed:
                for part in parts_of(out):
                    try:
                        n = len(read_results(part)["replicas"]["gamma"])
                    except Exception:  # noqa: BLE001 -- not yet a whole snapshot
                        continue
                    if n >= 1:
                        os.kill(pids[0], signal.SIGKILL)
                        killed.append(part)
                        return
                time.sleep(0.05)

        t = threading.Thread(target=kill_one)
        t.start()
        counts = run_sweep(client, job, shards, progress=None)
        t.join()
    assert killed, "no part reached a first replica: the kill never happened"
    assert sum(c["replicas"] for c in counts) == 8
    assert table(parts_of(out)) == rows


@pytest.mark.slow
def test_a_killed_sweep_resumes_to_the_serial_replicas(serial, tmp_path):
    scene, rows = serial
    out = tmp_path / "parts"
    cmd = [sys.executable, "-m", "warpgran.cli", "sweep", str(scene), *SWEEP, "--workers", "2", "--shard-seeds",
           "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV,
                            cwd=tmp_path, start_new_session=True)
    deadline = time.monotonic() + 300
    killed = False
    for line in proc.stderr:  # the first shard done: kill the sweep, its cluster and workers with it (SIGKILL)
        if "sweep: shards 1/4" in line or time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            killed = True
            break
    proc.wait(timeout=60)
    time.sleep(1.0)
    assert killed and proc.returncode == -signal.SIGKILL, "the sweep ended before it could be killed"
    assert 1 <= len(parts_of(out)) <= 4
    assert main(["sweep", str(scene), *SWEEP, "--workers", "2", "--shard-seeds", "1", "--out", str(out),
                 "--resume"]) == 0
    assert table(parts_of(out)) == rows


@pytest.mark.slow  # about 20 s: the client tries to connect until its timeout
def test_a_bad_scheduler_address_is_one_line_and_touches_no_output(tmp_path, capsys):
    """Also with --overwrite over an earlier sweep: its parts and manifest stand (the cluster comes first)."""
    from warpgran.sweep import Shard, part_path

    scene = tiny_scene(tmp_path)
    out = tmp_path / "p"
    out.mkdir()
    part = part_path(out, Shard(2.6, 1, 2))
    part.write_bytes(b"an earlier sweep's part")
    (out / "sweep.json").write_text('{"old": 1}')
    code = main(["sweep", str(scene), "--fill-seeds", "2", "--shard-seeds", "2", "--outlet", "2.6", "--scheduler",
                 "tcp://127.0.0.1:9", "--overwrite", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("warpgran sweep: --scheduler tcp://127.0.0.1:9: cannot reach a Dask scheduler there")
    assert part.read_bytes() == b"an earlier sweep's part" and (out / "sweep.json").read_text() == '{"old": 1}'


def test_an_overwriting_sweep_replaces_a_part_at_its_first_commit_and_continues_its_own(tmp_path, monkeypatch):
    """run_shard under --overwrite (a token per sweep): a complete part of an earlier sweep, or a damaged one, is run
    again and replaced only when the new part holds something; a part this sweep wrote (a retried shard) goes on."""
    import warpgran.sweep as sw
    from warpgran.io import ResultsWriter, part_status
    from warpgran.scene import load_scene

    scene = load_scene(tiny_scene(tmp_path))
    calls = []

    def fake_run_outlet(writer, sc, **kw):  # the shard's work: one replica row, as run_outlet would add
        calls.append(writer)
        writer.add_replica(angles=[170.0], gamma=14.0, outlet_width=sc.hopper.outlet, unclog_time=3.0,
                           censored=False, grains_left=10, arch_size=3, t_max=60.0, seed=kw["seed"], pool_state=0,
                           failed=False)
        return [], False

    monkeypatch.setattr(sw, "run_outlet", fake_run_outlet)
    shard = sw.Shard(scene.hopper.outlet, 1, 1)
    job = sw.ShardJob(scene=scene, gammas=(14.0,), slots=1, device="cpu", check_steps=1000, record_angles=False,
                      out_dir=str(tmp_path), replace_token="new")
    part = sw.part_path(tmp_path, shard)
    with ResultsWriter(part, attrs={"scene": scene.text, "precision": scene.numerics.precision}) as w:
        w.mark_complete()
    assert sw.run_shard(job, shard, progress=None)["skipped"] is False and len(calls) == 1
    st = part_status(part)
    assert st["complete"] and st["replace_token"] == "new" and st["replicas"] == 1
    # the same sweep's complete part is skipped; a plain --resume (no token) skips it too
    assert sw.run_shard(job, shard, progress=None)["skipped"] and len(calls) == 1
    assert sw.run_shard(dataclasses.replace(job, replace_token=None), shard, progress=None)["skipped"]
    part.write_bytes(b"damaged")
    with pytest.raises(Exception):
        sw.run_shard(dataclasses.replace(job, replace_token=None), shard, progress=None)
    assert sw.run_shard(dataclasses.replace(job, replace_token="third"), shard, progress=None)["replicas"] == 1


@pytest.mark.parametrize("argv,match", [
    (["--workers", "2"], "takes --fill-seeds K"),
    (["--fill-seeds", "2", "--workers", "2", "--scheduler", "tcp://x:1"], "give one of them"),
    (["--fill-seeds", "2", "--workers", "2", "--time-limit", "5"], "--time-limit: not available"),
    (["--fill-seeds", "2", "--workers", "0"], "must be an integer >= 1"),
    (["--fill-seeds", "2", "--workers", "2", "--shard-seeds", "0"], "must be an integer >= 1"),
])
def test_sweep_in_shards_refusals(tmp_path, capsys, argv, match):
    scene = tiny_scene(tmp_path)
    code = main(["sweep", str(scene), *argv, "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and match in err[0], err


def test_an_existing_sweep_folder_is_refused_or_checked(tmp_path, capsys):
    import json

    scene = tiny_scene(tmp_path)
    out = tmp_path / "p"
    out.mkdir()
    (out / "other.txt").write_text("a user's file")
    assert main(["sweep", str(scene), "--fill-seeds", "2", "--workers", "2", "--out", str(out)]) == 2
    assert "pass --resume to continue the sweep or --overwrite" in capsys.readouterr().err
    (out / "sweep.json").write_text(json.dumps({"fill_seeds": 3}))
    assert main(["sweep", str(scene), "--fill-seeds", "2", "--workers", "2", "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert "is a sweep with other" in err and "fill_seeds" in err
    assert (out / "other.txt").read_text() == "a user's file"


def test_gpu_workers_and_their_devices():
    from warpgran.errors import ConfigError
    from warpgran.sweep import gpu_workers, plan_shards

    assert gpu_workers(None, ["0", "3"]) == ["0", "3"]
    assert gpu_workers(3, ["0", "3"]) == ["0", "3", "0"]  # more workers than GPUs share them
    with pytest.raises(ConfigError, match="no CUDA device is visible"):
        gpu_workers(None, [])
    shards = plan_shards([2.6, 3.0], fill_seeds=5, seed=11, shard_seeds=2)
    assert [(s.outlet, s.first_seed, s.seed_count) for s in shards] == [
        (2.6, 11, 2), (2.6, 13, 2), (2.6, 15, 1), (3.0, 11, 2), (3.0, 13, 2), (3.0, 15, 1)]
    assert sorted(s.name for s in shards) == [s.name for s in shards]  # part names sort as the plan


@pytest.mark.slow
def test_each_gpu_worker_sees_only_its_gpu():
    # the one-worker-per-GPU cluster, two workers sharing GPU 0 (nothing touches CUDA: the workers only report
    # what they were given)
    from warpgran.sweep import make_client

    with make_client(gpus=["0", "0"]) as client:
        seen = client.run(lambda: os.environ.get("CUDA_VISIBLE_DEVICES"))
        nthreads = client.nthreads()
    assert sorted(seen.values()) == ["0", "0"] and set(nthreads.values()) == {1}
