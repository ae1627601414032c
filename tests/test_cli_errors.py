"""Every user error of the command line is one line on stderr naming the argument or key, the value and what is
allowed, with exit status 2 and no traceback, and leaves every existing file as it was. Each case runs
``warpgran`` as a subprocess, as a user would."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "scenes" / "hopper_small.toml"


def _scene_with(folder: Path, name: str, old: str, new: str) -> Path:
    text = SMALL.read_text()
    assert old in text
    path = folder / name
    path.write_text(text.replace(old, new))
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A folder of inputs: a results file of the small scene, one of another scene, a settle file, damaged copies,
    odd scenes."""
    import warpgran as wg
    from warpgran.io import ResultsWriter, SettleWriter
    from warpgran.scene import load_scene

    d = tmp_path_factory.mktemp("inputs")
    row = dict(gamma=14.0, outlet_width=2.6, unclog_time=12.0, censored=False, grains_left=100, arch_size=4,
               t_max=500.0, seed=1, pool_state=0, failed=False)
    for name, scene in (("small.h5", load_scene(SMALL)), ("other.h5", None)):
        with ResultsWriter(d / name, attrs={"scene": scene.text if scene else "name = 'other'",
                                            "precision": "float64"}) as w:
            w.add_replica(angles=[150.0, 160.0], **row)
    with ResultsWriter(d / "empty.h5", attrs={"scene": load_scene(SMALL).text}):
        pass
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.paper_grain_contact())
    b = wg.ModelBuilder(materials=mats)
    b.add_grain(x=1.0, y=1.0, radius=0.5)
    with SettleWriter(d / "settle.h5", model=b.finalize("cpu"), dt=1e-4) as s:
        s.append(0.5, np.array([1.0]))
    data = (d / "small.h5").read_bytes()
    (d / "truncated.h5").write_bytes(data[: len(data) // 2])
    (d / "stub96.h5").write_bytes(data[:96])  # what a kill during the pool once left
    import h5py

    (d / "nocolumn.h5").write_bytes(data)
    with h5py.File(d / "nocolumn.h5", "r+") as f:
        del f["replicas/arch_size"]
    (d / "badtype.h5").write_bytes(data)
    with h5py.File(d / "badtype.h5", "r+") as f:
        del f["replicas/gamma"]
        f["replicas"].create_dataset("gamma", data=np.array([b"14"]))
    (d / "picture.png").write_bytes(b"not really a picture")
    (d / "a_file").write_text("not a folder")
    _scene_with(d, "dt3e-4.toml", "dt = 1.0e-4", "dt = 3.0e-4")
    _scene_with(d, "dt0.004.toml", "dt = 1.0e-4", "dt = 0.004")
    _scene_with(d, "dt0.05.toml", "dt = 1.0e-4", "dt = 0.05")
    _scene_with(d, "nooutlet.toml", "outlet = 2.6\n", "")
    _scene_with(d, "nokn.toml", "kn = 2.0e5\n", "")
    _scene_with(d, "wide.toml", "width = 10.0", "width = 12.0")
    _scene_with(d, "halfperiod.toml", "t_max_periods = 500.0", "t_max_periods = 500.5")
    _scene_with(d, "mingrains.toml", "min_grains = 50", "min_grains = 5000")
    _scene_with(d, "bigcap.toml", "neighbor_capacity = 32", "neighbor_capacity = 2000000")
    _scene_with(d, "tinygrain.toml", "diameters = [1.0, 1.2]", "diameters = [1e-300, 1.2]")
    (d / "bom.toml").write_bytes(b"\xef\xbb\xbf" + SMALL.read_bytes())
    _scene_with(d, "gammas.toml", "gamma = [14.0]", "gamma = [2.8, 14.0]")
    return d


R = ["run", str(SMALL), "--replicas", "1"]
# (arguments, exit status, a fragment of the one line, files that must stay unchanged)
CASES = {
    "cuda-without-gpu": (R + ["--device", "cuda", "--out", "small.h5", "--overwrite"], 2, "--device cuda",
                         ["small.h5"]),
    "gpu-is-no-device": (R + ["--device", "gpu", "--out", "new.h5"], 2, "must be cpu, cuda or cuda:N", []),
    "existing-out": (R + ["--out", "other.h5"], 2, "the file exists; pass --overwrite", ["other.h5"]),
    "pool-is-out": (["run", str(SMALL), "--pool", "small.h5", "--out", "small.h5", "--resume"], 2, "same file",
                    ["small.h5"]),
    "resume-other-scene": (R + ["--resume", "--out", "other.h5"], 2, "another scene text", ["other.h5"]),
    # states made in a 10-wide hopper are not vibrated in a 12-wide one; other Gammas are fine (and this file
    # then has no pool)
    "pool-of-another-hopper": (["run", "wide.toml", "--pool", "small.h5", "--replicas", "1", "--out", "new.h5"], 2,
                               "--pool small.h5: its clogged states were made under another hopper.width",
                               ["small.h5"]),
    "pool-under-other-gammas": (["run", "gammas.toml", "--pool", "small.h5", "--replicas", "1", "--out", "new.h5"],
                                2, "no pool group", ["small.h5"]),
    "resume-stub": (R + ["--resume", "--out", "stub96.h5"], 2, "stub96.h5", ["stub96.h5"]),
    "resume-and-overwrite": (R + ["--resume", "--overwrite", "--out", "small.h5"], 2, "give one of them",
                             ["small.h5"]),
    "check-dt-not-whole": (["check", "dt3e-4.toml"], 2, "numerics.dt = 0.0003", []),
    "run-dt-not-whole": (["run", "dt3e-4.toml", "--out", "new.h5"], 2, "numerics.dt = 0.0003", []),
    "run-dt-odd": (["run", "dt0.004.toml", "--out", "new.h5"], 2, "numerics.dt = 0.004", []),
    "run-dt-unstable": (["run", "dt0.05.toml", "--out", "new.h5"], 2, "numerics.dt = 0.05", []),
    "no-outlet": (["run", "nooutlet.toml", "--out", "new.h5"], 2, "hopper.outlet: required key missing", []),
    "no-kn": (["check", "nokn.toml"], 2, "materials.grain_grain.kn: required key missing", []),
    "no-scene-file": (["check", "missing.toml"], 2, "missing.toml", []),
    "seed-negative": (R + ["--seed", "-1"], 2, "argument --seed: -1: must be an integer 0 .. 2^62", []),
    "seed-beyond-int64": (R + ["--seed", str(2**63)], 2, f"argument --seed: {2**63}: must be an integer 0 .. 2^62", []),
    "settle-seed-negative": (["settle", "--seed", "-1", "--out", "new.h5"], 2, "argument --seed: -1", []),
    "settle-too-wide": (["settle", "--width", "1e9", "--out", "new.h5"], 2,
                        "--width 1e+09: allowed range is (0, 1000] d1", []),
    "replicas-zero": (R[:2] + ["--replicas", "0"], 2, "argument --replicas: 0: must be an integer >= 1", []),
    "slots-not-a-number": (R + ["--slots", "x"], 2, "argument --slots: 'x': not a number", []),
    "time-limit-negative": (R + ["--time-limit", "-1"], 2, "argument --time-limit", []),
    # the unclogging is looked at once per period: a t_max between looks would be recorded where it was not
    "min-grains-above-candidates": (["check", "mingrains.toml"], 2,
                                    "protocol.min_grains = 5000 exceeds grains.candidates = 4000", []),
    "scene-extreme-diameter": (["check", "tinygrain.toml"], 2, "the scene's values give no critical time step", []),
    "batch-too-large": (["run", "bigcap.toml", "--replicas", "1", "--out", "new.h5"], 2,
                        "neighbour slots in one batch: at most 2147483647", []),
    "gamma-twice": (R + ["--gamma", "14", "14", "--out", "new.h5"], 2, "--gamma 14 14: 14 given twice", []),
    "outlet-twice-within-rounding": (["sweep", str(SMALL), "--replicas", "1", "--outlet", "2.6", "2.6000000000001",
                                      "--out", "new.h5"], 2, "given twice (2.6 and 2.6000000000001 are one L)", []),
    "t-max-not-whole": (R + ["--t-max", "3.5", "--out", "new.h5"], 2,
                        "argument --t-max: 3.5: must be a whole number of periods > 0", []),
    "scene-t-max-not-whole": (["check", "halfperiod.toml"], 2, "protocol.t_max_periods", []),
    "unknown-option": (R + ["--replicaz", "2"], 2, "unrecognized arguments: --replicaz", []),
    "no-command": ([], 2, "the following arguments are required", []),
    "settle-existing-out": (["settle", "--out", "settle.h5"], 2, "the file exists", ["settle.h5"]),
    "analyze-truncated": (["analyze", "truncated.h5", "--out", "an"], 2, "truncated.h5", ["truncated.h5"]),
    "analyze-toml": (["analyze", str(SMALL), "--out", "an"], 2, "not an HDF5 file", []),
    "analyze-settle-file": (["analyze", "settle.h5", "--out", "an"], 2, "a warpgran settle file", ["settle.h5"]),
    "analyze-out-is-file": (["analyze", "small.h5", "--out", "a_file"], 2, "is a file; name a folder", ["a_file"]),
    "analyze-no-replicas": (["analyze", "empty.h5", "--out", "an"], 2, "no replicas yet", ["empty.h5"]),
    "analyze-missing-column": (["analyze", "nocolumn.h5", "--out", "an"], 2, "arch_size", ["nocolumn.h5"]),
    "analyze-wrong-type": (["analyze", "badtype.h5", "--out", "an"], 2, "replicas/gamma", ["badtype.h5"]),
    "analyze-missing-file": (["analyze", "nothere.h5", "--out", "an"], 2, "nothere.h5: no such file", []),
    "analyze-one-reference-batch": (["analyze", "small.h5", "--out", "an", "--reference-batches", "1"], 2,
                                    "an integer >= 2", ["small.h5"]),
    "render-missing-folder": (["render", "small.h5", "--out", "nofolder/snap.png"], 2, "does not exist", []),
    "render-existing-png": (["render", "small.h5", "--out", "picture.png"], 2, "the file exists", ["picture.png"]),
    "render-replica-out-of-range": (["render", "small.h5", "--replica", "7", "--out", "new.png"], 2,
                                    "--replica 7", []),
    "render-wrong-type": (["render", "badtype.h5", "--out", "new.png"], 2, "replicas/gamma", ["badtype.h5"]),
    "render-settle-file": (["render", "settle.h5", "--out", "new.png"], 2, "settle file", ["settle.h5"]),
    "render-bad-size": (["render", "small.h5", "--size", "big", "--out", "new.png"], 2, "--size = 'big'", []),
    "render-gif-is-the-results": (["render", "small.h5", "--out", "new.png", "--gif", "small.h5", "--overwrite"], 2,
                                  "--gif small.h5: is the results file", ["small.h5"]),
    "render-gif-is-out": (["render", "small.h5", "--out", "new.png", "--gif", "new.png"], 2, "is --out", []),
    "render-vtp-is-out": (["render", "small.h5", "--out", "new.png", "--vtp", "new.png"], 2, "is --out", []),
    "render-out-not-an-image": (["render", "small.h5", "--out", "new.h5"], 2, "an image file must end in", []),
    "render-gif-not-a-gif": (["render", "small.h5", "--out", "new.png", "--gif", "l.avi"], 2,
                             "a time lapse must end in", []),
    "render-frame-past-the-end": (["render", "small.h5", "--frame", "1e6", "--out", "new.png"], 2,
                                  "--frame 1e+06: replica 0 ran up to", ["small.h5"]),
    "render-too-many-frames": (["render", "small.h5", "--out", "new.png", "--gif", "l.gif", "--frames", "100000"],
                               2, "at most 2000 frames", []),
}


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_user_error_is_one_line_and_touches_nothing(files, case):
    argv, status, fragment, keep = CASES[case]
    before = {name: _digest(files / name) for name in keep}
    listing = sorted(p.name for p in files.iterdir())
    done = subprocess.run([sys.executable, "-m", "warpgran.cli", *argv], cwd=files, capture_output=True, text=True,
                          timeout=120, env={k: v for k, v in os.environ.items() if k != "WARPGRAN_DEBUG"})
    lines = done.stderr.strip().splitlines()
    assert done.returncode == status, done.stderr
    assert "Traceback" not in done.stderr
    assert len(lines) == 1, done.stderr
    assert fragment in lines[0], lines[0]
    assert lines[0].startswith("warpgran")
    assert {name: _digest(files / name) for name in keep} == before
    assert sorted(p.name for p in files.iterdir()) == listing  # nothing written, nothing left behind


def test_a_scene_file_with_a_byte_order_mark_loads(files):
    done = subprocess.run([sys.executable, "-m", "warpgran.cli", "check", "bom.toml"], cwd=files, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and "valid" in done.stdout, done.stderr


def test_debug_shows_the_traceback(files):
    done = subprocess.run([sys.executable, "-m", "warpgran.cli", "check", "nokn.toml", "--debug"], cwd=files,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("warpgran check: ")


def test_an_internal_error_shows_its_traceback_and_says_it_is_a_bug(monkeypatch, capsys):
    from warpgran import cli

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setitem(cli._COMMANDS, "check", broken)
    assert cli.main(["check", str(SMALL)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError: a bug" in err
    assert err.strip().splitlines()[-1] == ("warpgran check: internal error: this is a bug in warpgran; please "
                                            "report it with the traceback above")


@pytest.mark.parametrize("module", ["warpgran", "warpgran.cli"])
def test_version(module):
    done = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stdout.startswith("warpgran 0.1.0 (warp-lang 1.19.0)")
