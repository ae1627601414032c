"""HDF5 output (h5py, imported lazily): run metadata, the results of a batched settle, and hopper results
(one row per replica, schema in docs/results.md).

Schema of a settle file (every length in d1, time in sqrt(d1/g), energy in M g d1):

* root attributes: ``warpgran_version``, ``warp_version``, ``device``, ``precision``, ``dt``, ``created``
  (ISO date-time), ``command``;
* ``settle/grain_world`` (N,) int32, ``settle/radius`` (N,), ``settle/x`` (N, 2) final positions;
* ``settle/time`` (T,) and ``settle/kinetic_energy`` (T, R): total kinetic energy per world, appended as
  the run goes (resizable, flushed after each append, so a killed run leaves a readable file).
"""

import contextlib
import datetime
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .errors import ResultsFileError

__all__ = ["SettleWriter", "read_settle", "RESULTS_FIELDS", "ADDED_FIELDS", "ResultsWriter", "read_results", "read_ensemble",
           "SnapshotFile", "CHECKSUM", "open_results"]

CHECKSUM = {"fletcher32": True}
"""Keyword arguments of every chunked dataset warpgran writes: a Fletcher-32 checksum per chunk, so that a
corrupted file fails to read (h5py raises, :func:`read_results` turns it into a ResultsFileError) instead of
returning wrong numbers."""

# -- files that are always whole: a snapshot per commit ------------------------------------------------------
class SnapshotFile:
    """An HDF5 file that is only ever replaced whole: what a reader, or a run after a crash, finds at ``path``
    is the last complete snapshot, never a half-written file.

    The writer works on a private copy beside ``path`` (``.NAME.warpgran-work``, same folder so that the final
    rename is atomic). :meth:`commit` closes that copy, copies it to ``.NAME.warpgran-tmp``, fsyncs it and
    renames it over ``path`` (POSIX rename: a reader, or a process killed at any instant, sees the old file or
    the new one), then reopens the copy. So:

    * a kill at any moment (SIGKILL included) leaves no file (before the first commit) or the last snapshot,
      which plain h5py opens; it loses at most the work since that commit;
    * the file can be read while a run writes it: readers open ``path``, the writer never holds it open (HDF5
      file locking, which refuses a reader of a file open for writing, never meets the two);
    * an existing file is untouched until the first commit replaces it (``mode="new"``, which the caller only
      asks for when the user said ``--overwrite`` or the file did not exist), or is continued from a copy
      (``mode="resume"``).

    A lock (``fcntl.flock`` on ``.NAME.warpgran-lock``, released by the kernel when the process dies, even by
    SIGKILL) refuses a second writer of the same path with a :class:`~warpgran.errors.ConfigError`. The work and
    temporary copies a killed run left behind are removed under that lock.

    :meth:`commit` with ``force=False`` is throttled: it copies at most every ``interval`` seconds, and at
    least ``COST_FACTOR`` copy durations apart, so the copies take at most 1/COST_FACTOR of a long run's wall
    time (a paper-scale pool is ~300 MB); ``interval = 0`` commits every change, whatever it costs. Files are written in the HDF5 1.10 format (``libver="v110"``), whose
    metadata carry checksums, and chunked data with Fletcher-32 checksums (:data:`CHECKSUM`), so a corrupted
    copy fails to read instead of returning wrong numbers.
    """

    COST_FACTOR = 20.0

    def __init__(self, path, *, mode: str, interval: float = 5.0):
        import h5py

        if mode not in ("new", "resume"):
            raise ValueError(f"SnapshotFile mode = {mode!r}: must be 'new' or 'resume'")
        self.path = Path(path)
        folder, name = self.path.parent, self.path.name
        self.work = folder / f".{name}.warpgran-work"
        self.tmp = folder / f".{name}.warpgran-tmp"
        self.interval = float(interval)
        self._lock = _lock_beside(folder / f".{name}.warpgran-lock", self.path)
        try:
            for stale in (self.work, self.tmp):
                stale.unlink(missing_ok=True)
            if mode == "resume":
                shutil.copyfile(self.path, self.work)
                self.file = h5py.File(self.work, "r+")
            else:
                self.file = h5py.File(self.work, "w", libver=("v110", "latest"))
        except BaseException:
            self._release()
            raise
        self._last = -math.inf
        self._cost = 0.0
        self.dirty = mode == "new"

    def commit(self, *, force: bool = True) -> bool:
        """Make ``path`` the current content (see the class); returns whether it did. Without ``force``, only
        if ``interval`` and COST_FACTOR copy durations have passed since the last commit."""
        import h5py

        now = time.monotonic()
        wait = max(self.interval, self.COST_FACTOR * self._cost) if self.interval > 0 else 0.0
        if not self.dirty or (not force and now - self._last < wait):
            return False
        self.file.close()
        shutil.copyfile(self.work, self.tmp)
        with open(self.tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(self.tmp, self.path)
        _fsync_dir(self.path.parent)
        self.file = h5py.File(self.work, "r+")
        self._last = time.monotonic()
        self._cost = self._last - now
        self.dirty = False
        return True

    def changed(self) -> None:
        """Mark the work copy as changed since the last commit."""
        self.dirty = True

    def close(self, *, commit: bool = True) -> None:
        """Commit (unless ``commit`` is False: after an error the last snapshot stands) and remove the copy."""
        try:
            if commit and self.file.id.valid:
                self.commit()
        finally:
            if self.file.id.valid:
                self.file.close()
            self.work.unlink(missing_ok=True)
            self._release()

    def _release(self):
        if self._lock is not None:
            _unlock(self._lock)
            self._lock = None


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot sync a directory; the rename is still atomic
        pass
    finally:
        os.close(fd)


def _lock_beside(lock_path: Path, target: Path):
    """An exclusive ``flock`` on ``lock_path`` (created), or a ConfigError naming ``target`` when another process
    holds it. Re-checks that the locked file is still the one at ``lock_path`` (a finishing writer unlinks it)."""
    import fcntl

    from .errors import ConfigError

    while True:
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise ConfigError(f"{target}: cannot write in {lock_path.parent} ({e.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConfigError(f"{target}: another warpgran process is writing this file") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(lock_path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return (fd, lock_path)
        os.close(fd)  # the holder removed it between our open and our lock: lock the new one


def _unlock(lock) -> None:
    fd, lock_path = lock
    try:
        lock_path.unlink(missing_ok=True)
    finally:
        os.close(fd)


def _warp_version() -> str:
    """The installed warp-lang's version, without importing warp (the analysis runs without it)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("warp-lang")
    except PackageNotFoundError:
        return "unknown"


@contextlib.contextmanager
def _reading(path, what: str = "warpgran results file"):
    """Turn whatever h5py or a malformed layout raises while reading ``path`` into one ResultsFileError line."""
    try:
        yield
    except ResultsFileError:
        raise
    except FileNotFoundError:
        raise ResultsFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ResultsFileError(f"{path}: is a folder, not a {what}") from None
    except OSError as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if "signature" in msg:
            raise ResultsFileError(f"{path}: not an HDF5 file") from None
        raise ResultsFileError(f"{path}: cannot be read as a {what} (truncated or corrupted: {msg})") from None
    except (KeyError, ValueError, TypeError, IndexError, AttributeError, RuntimeError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ResultsFileError(f"{path}: not a readable {what} ({msg})") from None
    except MemoryError:
        raise ResultsFileError(f"{path}: a dataset too large for memory (damaged?)") from None


COMPRESSION_BOUND = 1000
"""No dataset of a warpgran file holds more bytes than this many times the file's size (gzip reaches ~1000x on
runs of zeros only; warpgran never leaves chunks unwritten): a dataset that claims more is damaged (a flipped bit
in its dataspace), and reading it would allocate that much memory."""


def open_results(path):
    """``path`` opened read-only with h5py, as a ResultsFileError where it is missing, not HDF5, or declares a
    dataset of impossible size (:data:`COMPRESSION_BOUND`)."""
    import h5py

    with _reading(path):
        f = h5py.File(path, "r")
        limit = COMPRESSION_BOUND * os.path.getsize(path) + (1 << 20)
        try:
            def check(name, obj):
                if isinstance(obj, h5py.Dataset) and obj.size * obj.dtype.itemsize > limit:
                    raise ResultsFileError(f"{path}: dataset {name} claims {obj.shape} {obj.dtype}, more than a file "
                                           f"of {os.path.getsize(path)} bytes can hold (damaged?)")

            f.visititems(check)
        except BaseException:
            f.close()
            raise
        return f



class SettleWriter:
    """Writes a settle run incrementally into a :class:`SnapshotFile` (a kill leaves the last committed
    snapshot); use as a context manager. ``overwrite``: replace an existing ``path`` (else refused)."""

    def __init__(self, path, *, model, dt: float, command: str = "", overwrite: bool = False,
                 interval: float = 5.0):
        from . import __version__

        _refuse_existing(path, overwrite)
        self._snap = SnapshotFile(path, mode="new", interval=interval)
        a = self.file.attrs
        a["warpgran_version"] = __version__
        a["warp_version"] = _warp_version()
        a["device"] = str(model.device)
        a["precision"] = model.precision.value
        a["dt"] = dt
        a["created"] = datetime.datetime.now().isoformat(timespec="seconds")
        a["command"] = command or " ".join(sys.argv)
        g = self.file.create_group("settle")
        g.create_dataset("grain_world", data=model.grain_world_np)
        g.create_dataset("radius", data=model.grain_radius_np)
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(256,), **CHECKSUM)
        g.create_dataset("kinetic_energy", shape=(0, model.world_count), maxshape=(None, model.world_count),
                         dtype="f8", chunks=(256, model.world_count), **CHECKSUM)
        g["time"].attrs["units"] = "sqrt(d1/g)"
        g["kinetic_energy"].attrs["units"] = "M g d1"
        self._snap.commit()

    @property
    def file(self):
        return self._snap.file

    def append(self, time: float, kinetic_energy: np.ndarray) -> None:
        g = self.file["settle"]
        t, ke = g["time"], g["kinetic_energy"]
        n = t.shape[0]
        t.resize((n + 1,))
        ke.resize((n + 1, ke.shape[1]))
        t[n] = time
        ke[n] = kinetic_energy
        self._snap.changed()
        self._snap.commit(force=False)

    def finish(self, x: np.ndarray) -> None:
        self.file["settle"].create_dataset("x", data=x)
        self._snap.changed()
        self._snap.commit()

    def close(self, *, commit: bool = True) -> None:
        self._snap.close(commit=commit)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _refuse_existing(path, overwrite: bool) -> None:
    from .errors import ConfigError

    if Path(path).exists() and not overwrite:
        raise ConfigError(f"--out {path}: the file exists; pass --overwrite to replace it")


def read_settle(path) -> dict:
    """Everything in a settle file as numpy arrays (``x`` is absent if the run was killed before the end)."""
    with _reading(path, "warpgran settle file"), open_results(path) as f:
        if "settle" not in f:
            raise ResultsFileError(f"{path}: not a warpgran settle file (no settle group)")
        out = {k: f["settle"][k][()] for k in f["settle"]}
        out["attrs"] = dict(f.attrs)
    return out


# -- results of hopper runs -------------------------------------------------------------------------------------
RESULTS_FIELDS = {
    "gamma": "f8", "outlet_width": "f8", "unclog_time": "f8", "censored": "?", "grains_left": "i4",
    "arch_size": "i4", "t_max": "f8", "seed": "i8", "pool_state": "i8", "failed": "?", "unclog_gap": "f8",
}
"""Per-replica columns of ``replicas`` (see docs/results.md): unclog_time in vibration periods, NaN if censored;
unclog_gap the arch's largest chain gap at the unclogging (d1, :func:`warpgran.arches.chain_gap`), NaN if not
unclogged."""

ADDED_FIELDS = {"unclog_gap": np.nan}
"""Columns added to ``replicas`` after files were first written, with the value that says "not recorded" in a
file without them (NaN, never a value that could be a measurement): such a file reads with that value, and a
run resuming it adds the column with that value for its earlier rows."""


FAILURE_CAUSE_BYTES = 512
"""Room for a failure's likely cause in ``failures/cause`` (the longest the watch writes is about 420 bytes)."""

FAILURE_FIELDS = (("replica", "i8", 256, -1), ("seed", "i8", 256, -1), ("step", "i8", 256, -1),
                  ("value", "f8", 256, np.nan), ("suggested_dt", "f8", 256, np.nan), ("stage", "S32", 256, b""),
                  ("quantity", "S32", 256, b""), ("limit", "f8", 256, np.nan),
                  ("cause", f"S{FAILURE_CAUSE_BYTES}", 16, b""))
"""The columns of ``failures`` (docs/results.md): name, dtype, chunk rows, and the value of a row written before
the column existed (``limit`` and ``cause`` came later; the others are there in every file with the group)."""


class ResultsWriter:
    """Appends replicas (and optional stroboscopic arch-angle series), clogged states, failures and
    checkpoints to a results file as they come, through a :class:`SnapshotFile`: ``path`` is always a whole
    file; a clogged-state batch and a checkpoint are committed at once, replicas and failures at most every
    ``interval`` seconds (and at :meth:`close`), so a kill loses at most that much finished work, which
    ``warpgran run --resume`` redoes bitwise.

    ``attrs``: run metadata stored as root attributes (scene text, versions, device, dt, ...). ``resume``:
    continue the existing file at ``path`` (its datasets kept as they are); else a new file, which replaces
    an existing ``path`` at its first commit only with ``overwrite`` (else refused).
    """

    def __init__(self, path, *, attrs: dict | None = None, max_angles: int = 16, resume: bool = False,
                 pool_dtype: str = "f8", overwrite: bool = False, interval: float = 5.0):
        from . import __version__

        self.pool_dtype = pool_dtype
        self._busy = False
        if resume:
            with _reading(path):
                self._snap = SnapshotFile(path, mode="resume", interval=interval)
            if "replicas/arch_angles" not in self.file:
                self._snap.close(commit=False)
                raise ResultsFileError(f"{path}: not a warpgran results file (no replicas group); cannot resume")
            self.max_angles = int(self.file["replicas/arch_angles"].shape[1])
            with self._edit(force=False) as f:
                f.attrs["resumed"] = datetime.datetime.now().isoformat(timespec="seconds")
                g = f["replicas"]
                for name, missing in ADDED_FIELDS.items():
                    if name not in g:
                        n = g["gamma"].shape[0]
                        g.create_dataset(name, data=np.full(n, missing, dtype=RESULTS_FIELDS[name]), maxshape=(None,),
                                         chunks=(1024,), **CHECKSUM)
            return
        _refuse_existing(path, overwrite)
        self._snap = SnapshotFile(path, mode="new", interval=interval)
        with self._edit(force=True) as f:
            f.attrs["warpgran_version"] = __version__
            f.attrs["warp_version"] = _warp_version()
            f.attrs["created"] = datetime.datetime.now().isoformat(timespec="seconds")
            for k, v in (attrs or {}).items():
                f.attrs[k] = v
            g = f.create_group("replicas")
            for name, dt in RESULTS_FIELDS.items():
                g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,), **CHECKSUM)
            g["unclog_time"].attrs["units"] = "vibration periods (NaN: censored at t_max)"
            g.create_dataset("arch_angles", shape=(0, max_angles), maxshape=(None, max_angles), dtype="f8",
                             chunks=(1024, max_angles), fillvalue=np.nan, **CHECKSUM)
            g["arch_angles"].attrs["units"] = "degrees, measured on the outlet side, NaN-padded"
            s = f.create_group("arch_series")
            s.create_dataset("angles", shape=(0, max_angles), maxshape=(None, max_angles), dtype="f8",
                             chunks=(4096, max_angles), fillvalue=np.nan, **CHECKSUM)
            for name in ("replica", "start", "length"):
                s.create_dataset(name, shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,), **CHECKSUM)
        self.max_angles = max_angles

    @property
    def file(self):
        """The open h5py file of the work copy (replaced at every commit: do not keep it)."""
        return self._snap.file

    @contextlib.contextmanager
    def _edit(self, *, force: bool):
        """One complete change of the file: committed (``force``) or marked for the next throttled commit once
        it has ended; an exception inside leaves it out of every later commit (the last snapshot stands)."""
        self._busy = True
        yield self.file
        self._busy = False
        self._snap.changed()
        self._snap.commit(force=force)

    @staticmethod
    def _append(ds, values):
        values = np.asarray(values)
        n = ds.shape[0]
        ds.resize((n + values.shape[0],) + ds.shape[1:])
        ds[n:] = values
        return n

    def add_replica(self, *, angles=None, series=None, **fields) -> int:
        """Append one replica: every field of RESULTS_FIELDS, its initial arch angles (degrees) and, optionally,
        its stroboscopic angle series (frames, N_phi), one frame per vibration period. Returns its row."""
        fields = {**ADDED_FIELDS, **fields}  # a caller that does not know a later column writes "not recorded"
        missing = set(RESULTS_FIELDS) - set(fields)
        unknown = set(fields) - set(RESULTS_FIELDS)
        if missing or unknown:
            raise ValueError(f"replica fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
        with self._edit(force=False):
            return self._add_replica(angles, series, fields)

    def _add_replica(self, angles, series, fields) -> int:
        g = self.file["replicas"]
        row = None
        for name in RESULTS_FIELDS:
            row = self._append(g[name], [fields[name]])
        pad = np.full((1, self.max_angles), np.nan)
        if angles is not None:
            a = np.asarray(angles, dtype=np.float64).ravel()
            pad[0, : a.size] = a
        self._append(g["arch_angles"], pad)
        if series is not None:
            x = np.asarray(series, dtype=np.float64)
            x = x.reshape(len(x), -1)
            block = np.full((len(x), self.max_angles), np.nan)
            block[:, : x.shape[1]] = x
            s = self.file["arch_series"]
            start = self._append(s["angles"], block)
            self._append(s["replica"], [row])
            self._append(s["start"], [start])
            self._append(s["length"], [len(x)])
        return row

    def add_pool(self, states, rejected=(), *, outlet_width: float = float("nan")) -> int:
        """Append clogged states (:class:`~warpgran.pool.ClogState`) to the file's pool and the rejected clogs
        ((seed, grains_left) pairs, at ``outlet_width``) to ``pool_rejected``; returns the pool row of
        the first appended state (replicas refer to pool rows in ``pool_state``)."""
        from .pool import write_pool

        first = self.pool_size
        with self._edit(force=True) as f:
            write_pool(f, list(states), dtype=self.pool_dtype)
            g = f.require_group("pool_rejected")
            if "seed" not in g:
                for name, dt in (("seed", "i8"), ("grains_left", "i4"), ("outlet_width", "f8")):
                    g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,), **CHECKSUM)
            rejected = list(rejected)
            if rejected:
                L = states[0].outlet_width if states else outlet_width
                self._append(g["seed"], [s for s, _ in rejected])
                self._append(g["grains_left"], [n for _, n in rejected])
                self._append(g["outlet_width"], [L] * len(rejected))
        return first

    def add_failure(self, failure, *, seed: int, stage: str, replica: int = -1) -> None:
        """Record a world stopped by the watch (:class:`~warpgran.guards.Failure`) in ``failures``: the replica
        row (-1 while making the pool), the fill seed, the stage, the step, the quantity, its value, its limit,
        the suggested dt (NaN where dt is not the likely cause) and the likely cause (UTF-8, at most
        ``FAILURE_CAUSE_BYTES``). ``limit`` and ``cause`` came later: a file written before them gets them on its
        next failure, NaN and empty for its earlier rows ("not recorded")."""
        with self._edit(force=False) as f:
            g = f.require_group("failures")
            rows = g["replica"].shape[0] if "replica" in g else 0
            for name, dt, chunk, missing in FAILURE_FIELDS:
                if name not in g:
                    g.create_dataset(name, data=np.full(rows, missing, dtype=dt), maxshape=(None,), chunks=(chunk,),
                                     **CHECKSUM)
            cause = failure.cause.encode()[:FAILURE_CAUSE_BYTES].decode(errors="ignore").encode()
            for name, value in (("replica", replica), ("seed", seed), ("step", failure.step),
                                ("value", failure.value), ("suggested_dt", failure.suggested_dt),
                                ("stage", stage.encode()), ("quantity", failure.quantity.encode()),
                                ("limit", failure.limit), ("cause", cause)):
                self._append(g[name], [value])

    def save_checkpoints(self, items) -> None:
        """Replace the file's ``checkpoint`` group by the replicas still running when a run stopped early:
        ``items`` of (pool_state row, gamma, current ClogState, elapsed steps, angle series or None)."""
        with self._edit(force=True):
            self._save_checkpoints(list(items))

    def _save_checkpoints(self, items) -> None:
        from .pool import write_pool

        if "checkpoint" in self.file:
            del self.file["checkpoint"]
        if not items:
            return
        write_pool(self.file, [it[2] for it in items], dtype="f8", group="checkpoint")
        g = self.file["checkpoint"]
        g.create_dataset("pool_state", data=np.array([it[0] for it in items], dtype=np.int64))
        g.create_dataset("gamma", data=np.array([it[1] for it in items], dtype=np.float64))
        g.create_dataset("elapsed_steps", data=np.array([it[3] for it in items], dtype=np.int64))
        frames = [np.zeros((0, self.max_angles)) if it[4] is None else np.asarray(it[4], dtype=np.float64).reshape(len(it[4]), -1)
                  for it in items]
        g.create_dataset("series_offset", data=np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64))
        width = max([f.shape[1] for f in frames] + [1])
        block = np.full((sum(len(f) for f in frames), width), np.nan)
        row = 0
        for f in frames:
            block[row:row + len(f), : f.shape[1]] = f
            row += len(f)
        g.create_dataset("series", data=block)
        g.attrs["what"] = ("replicas running when the run stopped early: their state at that check (pool layout), "
                           "elapsed steps and angle series; warpgran run --resume continues them")

    def checkpoints(self) -> dict:
        """{(pool_state row, gamma): (ClogState, elapsed steps, list of angle frames)} from ``checkpoint``."""
        from .pool import read_pool

        if "checkpoint" not in self.file:
            return {}
        g = self.file["checkpoint"]
        states = read_pool(self.file, group="checkpoint")
        return {(int(g["pool_state"][k]), float(g["gamma"][k])): (st, int(g["elapsed_steps"][k]), list(frames))
                for k, (st, frames) in enumerate(zip(states, _checkpoint_series(g)))}

    def done(self) -> set:
        """(pool_state, gamma) of every replica already in the file."""
        g = self.file["replicas"]
        if "pool_state" not in g:
            return set()
        return set(zip(g["pool_state"][()].tolist(), g["gamma"][()].tolist()))

    @property
    def pool_size(self) -> int:
        return int(self.file["pool/seed"].shape[0]) if "pool/seed" in self.file else 0

    def close(self):
        """Commit what has come since the last commit (unless a change was cut off by an exception) and end."""
        self._snap.close(commit=not self._busy)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_results(path) -> dict:
    """A results file as numpy arrays: ``replicas`` (dict of columns), ``arch_angles`` (n, max_angles),
    ``series`` (dict replica row -> (frames, N_phi) angle array), ``attrs``. A file that is missing, not HDF5,
    damaged, or not of the layout of docs/results.md (a missing column, columns of unequal length, a series
    outside its table) is a :class:`~warpgran.errors.ResultsFileError` naming the file and the fault."""
    with _reading(path), open_results(path) as f:
        if "replicas" not in f:
            what = " (a warpgran settle file)" if "settle" in f else ""
            raise ResultsFileError(f"{path}: not a warpgran results file{what}: no replicas group")
        g = f["replicas"]
        missing = [k for k in list(RESULTS_FIELDS) + ["arch_angles"] if k not in g and k not in ADDED_FIELDS]
        if missing:
            raise ResultsFileError(f"{path}: replicas lacks the column(s) {', '.join(missing)}")
        out = {"replicas": {k: g[k][()] for k in RESULTS_FIELDS if k in g}, "arch_angles": g["arch_angles"][()],
               "attrs": dict(f.attrs), "series": {}}
        n = len(out["replicas"]["gamma"])
        for k, missing_value in ADDED_FIELDS.items():
            out["replicas"].setdefault(k, np.full(n, missing_value, dtype=RESULTS_FIELDS[k]))
        for k, v in out["replicas"].items():
            if v.shape != (n,) or v.dtype.kind != np.dtype(RESULTS_FIELDS[k]).kind:
                raise ResultsFileError(f"{path}: replicas/{k} is {v.shape} {v.dtype}, expected ({n},) "
                                       f"{np.dtype(RESULTS_FIELDS[k])}")
        if out["arch_angles"].ndim != 2 or len(out["arch_angles"]) != n:
            raise ResultsFileError(f"{path}: replicas/arch_angles is {out['arch_angles'].shape}, expected ({n}, k)")
        s = f["arch_series"]
        angles = s["angles"][()]
        reps, starts, lengths = s["replica"][()], s["start"][()], s["length"][()]
        if not (len(reps) == len(starts) == len(lengths)):
            raise ResultsFileError(f"{path}: arch_series/replica, start and length differ in length")
        for r, start, length in zip(reps, starts, lengths):
            if not (0 <= r < n and 0 <= start and 0 <= length and start + length <= len(angles)):
                raise ResultsFileError(f"{path}: arch_series entry (replica {r}, start {start}, length {length}) "
                                       f"lies outside its tables ({n} replicas, {len(angles)} frames)")
            block = angles[start:start + length]
            keep = ~np.all(np.isnan(block), axis=0)
            out["series"][int(r)] = block[:, keep]
    return out


def _checkpoint_series(g) -> list:
    """The angle series of each replica of a ``checkpoint`` group: (frames, N_phi) arrays, NaN padding cut."""
    off, block = g["series_offset"][()], g["series"][()]
    out = []
    for k in range(len(off) - 1):
        frames = block[off[k]:off[k + 1]]
        out.append(frames[:, ~np.all(np.isnan(frames), axis=0)] if len(frames) else frames[:, :0])
    return out


def read_ensemble(paths, *, running_as_censored: bool = True) -> dict:
    """Several results files (disjoint fill seeds: one ensemble made in parts, docs/results.md) as one
    :func:`read_results` dict, rows in file order. With ``running_as_censored``, each replica a run left in
    its ``checkpoint`` (still running when it stopped at ``--time-limit``) is a row too, right-censored at
    the periods it had run (``t_max`` = elapsed steps / steps per period, ``unclog_time`` NaN), marked in the
    extra column ``running``; its angle series so far is kept. ``attrs`` are the first file's, with
    ``sources`` listing every file."""
    from .scene import scene_from_text

    cols = {k: [] for k in RESULTS_FIELDS}
    cols["running"] = []
    angles, series, row = [], {}, 0
    attrs = None
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    for path in paths:
        res = read_results(path)
        attrs = dict(res["attrs"]) if attrs is None else attrs
        rep = res["replicas"]
        n = len(rep["gamma"])
        for k in RESULTS_FIELDS:
            cols[k].append(rep[k])
        cols["running"].append(np.zeros(n, dtype=bool))
        angles.append(res["arch_angles"])
        series.update({row + r: s for r, s in res["series"].items()})
        row += n
        if not running_as_censored:
            continue
        with _reading(path), open_results(path) as f:
            if "checkpoint/pool_state" not in f:
                continue
            g, pool = f["checkpoint"], f["pool"]
            scene = scene_from_text(str(f.attrs["scene"]))
            per_period = 1.0 / (scene.vibration.frequency * scene.numerics.dt)
            ps, gam, steps = g["pool_state"][()], g["gamma"][()], g["elapsed_steps"][()]
            m = len(ps)
            n_grains = np.diff(g["grain_offset"][()])
            arch_off = pool["arch_offset"][()]
            ang_off = pool["angle_offset"][()]
            init = np.full((m, res["arch_angles"].shape[1]), np.nan)
            for k, p in enumerate(ps):
                a = pool["arch_angles"][ang_off[p]:ang_off[p + 1]]
                init[k, : len(a)] = a
            values = {"gamma": gam, "outlet_width": pool["outlet_width"][()][ps], "unclog_time": np.full(m, np.nan),
                      "censored": np.ones(m, bool), "grains_left": n_grains.astype(np.int32),
                      "arch_size": np.diff(arch_off)[ps].astype(np.int32), "t_max": steps / per_period,
                      "seed": pool["seed"][()][ps], "pool_state": ps, "failed": np.zeros(m, bool),
                      "unclog_gap": np.full(m, np.nan)}
            for k in RESULTS_FIELDS:
                cols[k].append(np.asarray(values[k]).astype(RESULTS_FIELDS[k]))
            cols["running"].append(np.ones(m, dtype=bool))
            angles.append(init)
            series.update({row + k: s for k, s in enumerate(_checkpoint_series(g)) if len(s)})
            row += m
    width = max(a.shape[1] for a in angles)
    angles = [np.pad(a, ((0, 0), (0, width - a.shape[1])), constant_values=np.nan) for a in angles]
    attrs["sources"] = [str(p) for p in paths]
    return {"replicas": {k: np.concatenate(v) for k, v in cols.items()}, "arch_angles": np.concatenate(angles),
            "attrs": attrs, "series": series}
