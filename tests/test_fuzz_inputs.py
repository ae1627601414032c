"""Fuzzed inputs (hypothesis): the HDF5 readers on truncated and bit-flipped copies of a real results file, and
the command line on random argument lists, always end in warpgran's one-line error (a ConfigError, exit 2) or in
success, never in another exception, a traceback or a changed file. (The scene loader's fuzz tests are in
test_scene_fuzz.py.)"""

import contextlib
import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import warpgran as wg
from warpgran.io import ResultsWriter, read_ensemble, read_pool, read_results
from warpgran.pool import ClogState

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "scenes" / "hopper_small.toml"


def _state(seed: int, n: int = 12) -> ClogState:
    rng = np.random.default_rng(seed)
    return ClogState(seed=seed, outlet_width=2.6, x=rng.random((n, 2)) * 10, v=rng.normal(size=(n, 2)),
                     omega=rng.normal(size=n), f=rng.normal(size=(n, 2)), torque=rng.normal(size=n),
                     radius=np.full(n, 0.5), mass=np.ones(n), material=np.zeros(n, np.int32),
                     plane_touch=np.zeros(n, np.int32), plane_history=np.zeros((n, 2, 2)),
                     contact_grain=np.arange(5, dtype=np.int32), contact_partner=np.arange(1, 6, dtype=np.int32),
                     contact_history=rng.normal(size=(5, 2)) * 1e-3, pair_list="half",
                     arch_grains=np.array([0, 3, 5, 7]), arch_angles=np.array([150.0, 170.0]), time=30.0)


class _Data(bytes):
    """A file's bytes that hypothesis prints by size, not in full."""

    def __repr__(self):
        return f"<{len(self)} bytes>"


@pytest.fixture(scope="module")
def results_bytes(tmp_path_factory) -> bytes:
    """A results file with every group a run writes: pool, rejected seeds, replicas with series, a failure and a
    checkpoint."""
    from warpgran.guards import Failure
    from warpgran.scene import load_scene

    path = tmp_path_factory.mktemp("fuzz") / "real.h5"
    with ResultsWriter(path, attrs={"scene": load_scene(SMALL).text, "precision": "float64"}) as w:
        w.add_pool([_state(1), _state(2)], [(3, 20)], outlet_width=2.6)
        for k in range(2):
            w.add_replica(angles=[150.0, 170.0], series=np.full((5, 2), 160.0 + k), gamma=14.0, outlet_width=2.6,
                          unclog_time=10.0 + k, censored=False, grains_left=12, arch_size=4, t_max=500.0,
                          seed=k + 1, pool_state=k, failed=False)
        w.add_failure(Failure(world=0, step=10, quantity="overlap", value=0.7, suggested_dt=5e-5), seed=3,
                      stage="pool")
        w.save_checkpoints([(0, 5.6, _state(1), 2000, [np.array([150.0, 170.0])])])
    data = path.read_bytes()
    assert read_results(path)["replicas"]["gamma"].shape == (2,)
    assert len(read_ensemble([path])["replicas"]["gamma"]) == 3  # the checkpointed replica as censored
    return _Data(data)


READERS = (read_results, lambda p: read_ensemble([p]), read_pool, lambda p: read_pool(p, group="checkpoint"))


def _damage(data: bytes, cut, flips) -> bytes:
    b = bytearray(data if cut is None else data[:cut])
    for pos, bit in flips:
        if b:
            b[pos % len(b)] ^= 1 << bit
    return bytes(b)


damage = st.tuples(st.one_of(st.none(), st.integers(0, 200_000)),
                   st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 7)), max_size=8))


def _check_readers(tmp: Path, data: bytes) -> None:
    path = tmp / "damaged.h5"
    path.write_bytes(data)
    for read in READERS:
        try:
            read(path)
        except wg.ConfigError as e:
            assert "\n" not in str(e) and str(path) in str(e), str(e)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=damage)
@pytest.mark.slow  # 5 s on 2 cores (measured 2026-12-17)
def test_damaged_results_files_read_or_fail_in_one_line(results_bytes, tmp_path, damage):
    _check_readers(tmp_path, _damage(results_bytes, *damage))


@pytest.mark.slow  # ~1 min
@settings(max_examples=5000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(damage=damage)
def test_damaged_results_files_read_or_fail_in_one_line_long(results_bytes, tmp_path, damage):
    _check_readers(tmp_path, _damage(results_bytes, *damage))


def test_every_truncation_of_a_results_file_fails_in_one_line(results_bytes, tmp_path):
    for cut in np.linspace(0, len(results_bytes) - 1, 60).astype(int):
        _check_readers(tmp_path, results_bytes[:cut])


# -- the command line -------------------------------------------------------------------------------------------
class _Reached(BaseException):
    """Raised in place of the long work of a command: every check passed."""


VALUES = ["0", "-1", "1", "2", "2.5", "1e309", "nan", "inf", "-inf", "x", "", "cpu", "cuda", "cuda:7", "gpu",
          "small.toml", "missing.toml", "small.h5", "other.h5", "folder", "new.h5", "new.png", "1x1", "64x64",
          "species", "--", "-", "3.8", "14"]
OPTIONS = ["--replicas", "--fill-seeds", "--gamma", "--outlet", "--pool", "--seed", "--slots", "--check-steps",
           "--t-max", "--precision", "--out", "--time-limit", "--commit-every", "--device", "--margin",
           "--reference-batches", "--lags", "--msd-range", "--replica", "--frame", "--gif", "--frames", "--vtp",
           "--color-by", "--size", "--gif-size", "--worlds", "--grains", "--width", "--dt", "--ke-per-grain",
           "--max-time", "--bogus"]
FLAGS = ["--resume", "--overwrite", "--record-angles", "--force-chains", "--angles", "--debug"]
COMMANDS = ["run", "sweep", "analyze", "render", "check", "settle", "bogus"]

# mostly the command's own kind of positional argument, so that many lines get past it to their options
POSITIONAL = {"run": "small.toml", "sweep": "small.toml", "check": "small.toml", "analyze": "small.h5",
              "render": "small.h5"}
argv_lists = st.sampled_from(COMMANDS).flatmap(lambda cmd: st.tuples(
    st.just(cmd),
    st.one_of(st.just([POSITIONAL[cmd]] if cmd in POSITIONAL else []), st.lists(st.sampled_from(VALUES), max_size=2)),
    st.lists(st.one_of(st.tuples(st.sampled_from(OPTIONS), st.lists(st.sampled_from(VALUES), max_size=2)),
                       st.tuples(st.sampled_from(FLAGS), st.just([]))), max_size=4),
)).map(lambda t: [t[0], *t[1], *[x for opt, vals in t[2] for x in (opt, *vals)]])


@pytest.fixture
def workdir(tmp_path, monkeypatch, results_bytes):
    """A folder with a scene, two results files and a folder; the long work of each command replaced by _Reached."""
    import warpgran.analyze
    import warpgran.protocol
    import warpgran.render
    import warpgran.simulate

    shutil.copy(SMALL, tmp_path / "small.toml")
    (tmp_path / "small.h5").write_bytes(results_bytes)
    (tmp_path / "other.h5").write_bytes(results_bytes)
    (tmp_path / "folder").mkdir()

    def reached(*a, **k):
        raise _Reached

    for mod, name in ((warpgran.protocol, "make_pool"), (warpgran.protocol, "run_vibration"),
                      (warpgran.protocol, "replay"), (warpgran.analyze, "analyze"), (warpgran.render, "snapshot"),
                      (warpgran.simulate, "Simulator")):
        monkeypatch.setattr(mod, name, reached)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir() if p.is_file()}


def _check_argv(folder: Path, argv, capsys) -> None:
    from warpgran.cli import main

    before = _digests(folder)
    code = None
    with contextlib.suppress(_Reached):
        try:
            code = main(argv)
        except SystemExit as e:  # --help and --version only
            assert e.code == 0, argv
    err = capsys.readouterr().err
    event(f"{argv[0]}: " + ("reached its work" if code is None else f"exit {code}"))  # --hypothesis-show-statistics
    if "--debug" not in argv:  # (which shows the traceback of every error, on purpose)
        assert "Traceback" not in err, (argv, err)
        if code is not None and code != 0:
            assert len(err.strip().splitlines()) == 1, (argv, err)
    assert code in (None, 0, 2), (argv, err)
    if "--overwrite" not in argv:  # an existing file is never changed without --overwrite ...
        after = _digests(folder)
        changed = {n for n in before if after.get(n) != before[n]}
        # ... except one continued with --resume (a run that reached its work)
        assert changed <= ({"small.h5"} if "--resume" in argv else set()), (argv, changed)
    for p in list(folder.iterdir()):  # the next example starts from the same folder
        if p.name not in ("small.toml", "small.h5", "other.h5", "folder"):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=argv_lists)
@pytest.mark.slow  # 4 s on 2 cores (measured 2026-12-17)
def test_random_command_lines_end_in_one_line_or_reach_their_work(workdir, argv, capsys, results_bytes):
    (workdir / "small.h5").write_bytes(results_bytes)
    _check_argv(workdir, argv, capsys)


@pytest.mark.slow  # ~1 min
@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=argv_lists)
def test_random_command_lines_end_in_one_line_or_reach_their_work_long(workdir, argv, capsys, results_bytes):
    (workdir / "small.h5").write_bytes(results_bytes)
    _check_argv(workdir, argv, capsys)


def test_a_dataset_of_impossible_size_is_refused_before_it_is_read(results_bytes, tmp_path):
    """A flipped bit in a dataspace once declared replicas of 8.6e9 rows in a 1 MB file (found by the fuzz test
    above): reading it would allocate 32 GB. A small file that declares a huge dataset is refused unread."""
    import h5py

    path = tmp_path / "huge.h5"
    path.write_bytes(results_bytes)
    with h5py.File(path, "r+") as f:
        del f["replicas/seed"]
        f["replicas"].create_dataset("seed", shape=(8_589_934_616,), dtype="i8", chunks=(1024,))
    for read in READERS[:2]:
        with pytest.raises(wg.ConfigError, match="claims .*more than a file of"):
            read(path)


def test_contacts_that_point_outside_their_state_are_refused(results_bytes, tmp_path):
    """A damaged contact index (a partner < 0, a grain past the state's) would load another world's grain into
    the slot: the reader refuses it in one line."""
    import h5py

    for column, value in (("contact_partner", -3), ("contact_grain", 99)):
        path = tmp_path / f"{column}.h5"
        path.write_bytes(results_bytes)
        with h5py.File(path, "r+") as f:
            f[f"pool/{column}"][1] = value
        with pytest.raises(wg.ConfigError, match="index outside its 12 grains"):
            read_pool(path)
