"""Every warpgran file format, written and read here alone (h5py, imported lazily): settle files and results files,
the latter's root attributes and their ``replicas``, ``arch_series``, ``pool``, ``pool_rejected``, ``failures``
and ``checkpoint`` groups (schema in docs/results.md), and the light copy of a results file.

Why one module: a layout known in several places drifts (the pool's offsets were once decoded in three modules
and the steps of a period re-derived from the stored scene); here each group has one writer and one reader,
every reader checks the layout it reads and turns whatever a damaged file raises into one
:class:`~warpgran.errors.ResultsFileError` line naming the file, and every other module and tool (the CLI, the
protocol, the analysis, ``tools/``) goes through these functions: ``tests/test_imports.py`` checks that no other
module of the package opens an HDF5 file or names a group of one. The clogged states themselves
(:class:`~warpgran.pool.ClogState`) are :mod:`warpgran.pool`'s, which imports only numpy, so this module and the
analysis load no Warp. Files are only ever replaced whole (:class:`SnapshotFile`).

Schema of a settle file (every length in d1, time in sqrt(d1/g), energy in M g d1):

* root attributes: ``warpgran_version``, ``warp_version``, ``device``, ``precision``, ``dt``, ``created``
  (ISO date-time), ``command``;
* ``settle/grain_world`` (N,) int32, ``settle/radius`` (N,), ``settle/x`` (N, 2) final positions;
* ``settle/time`` (T,) and ``settle/kinetic_energy`` (T, R): total kinetic energy per world, appended as
  the run goes (whole records only, committed as snapshots, so a killed run leaves a readable file).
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
from .pool import ClogState

__all__ = ["SettleWriter", "read_settle", "RESULTS_FIELDS", "ADDED_FIELDS", "ResultsWriter", "read_results",
           "read_ensemble", "SnapshotFile", "CHECKSUM", "open_results", "POOL_GRAIN_FIELDS", "write_pool", "read_pool",
           "read_pool_rows", "read_rejected", "read_failures", "replica_summary", "check_resumable",
           "write_light_copy", "part_status", "result_paths", "merge_results", "put_attrs", "read_attrs",
           "write_whole", "wall_cost_fields", "observations", "replica_scene",
           "check_pool_scene", "POOL_STATE_KEYS",
           "run_attrs", "lab_waveforms"]

CHECKSUM = {"fletcher32": True}
"""Keyword arguments of every chunked dataset warpgran writes: a Fletcher-32 checksum per chunk, so that a
corrupted file fails to read (h5py raises, :func:`read_results` turns it into a ResultsFileError) instead of
returning wrong numbers."""


# -- attributes: strings of fixed length -----------------------------------------------------------------------
def put_attrs(obj, mapping: dict) -> None:
    """Set the attributes ``mapping`` on the HDF5 group or dataset ``obj``: a str as a fixed-length UTF-8 string,
    a list of str as an array of them, anything else as h5py stores it.

    Why fixed length: h5py's default for a str is a variable-length string, whose bytes live in the file's global
    heap, and HDF5 (2.0) loops forever deserialising a damaged global-heap collection (found by the damaged-file
    fuzz test: every string attribute of such a file hung in ``H5HG__cache_heap_deserialize``). A fixed-length
    string lives in the attribute message itself, so a damaged one reads as wrong bytes (or fails) instead.
    Files written before hold variable-length strings; :func:`read_attrs` reads both."""
    import h5py

    for k, v in mapping.items():
        if isinstance(v, (list, tuple)) and v and all(isinstance(x, str) for x in v):
            data = np.array([x.encode("utf-8") for x in v])
            obj.attrs.create(k, data=data, dtype=h5py.string_dtype("utf-8", max(data.dtype.itemsize, 1)))
        elif isinstance(v, str):
            b = v.encode("utf-8")
            obj.attrs.create(k, data=np.array(b), dtype=h5py.string_dtype("utf-8", max(len(b), 1)))
        else:
            obj.attrs[k] = v


def _attr_value(v):
    if isinstance(v, bytes):  # np.bytes_ included: a fixed-length string
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray) and v.dtype.kind in "SO" and v.ndim == 1:
        return [_attr_value(x) for x in v.tolist()]
    return v


def read_attrs(obj) -> dict:
    """The attributes of an HDF5 group or dataset, strings as str (fixed-length ones, :func:`put_attrs`, decoded
    from UTF-8) and arrays of strings as lists of str."""
    return {k: _attr_value(obj.attrs[k]) for k in obj.attrs}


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
    time (a paper-scale pool is ~300 MB); ``interval = 0`` commits every change, whatever it costs. Files are written in
    the HDF5 1.10 format (``libver="v110"``), whose metadata carry checksums, and chunked data with Fletcher-32
    checksums (:data:`CHECKSUM`), so a corrupted copy fails to read instead of returning wrong numbers.
    """

    COST_FACTOR = 20.0

    def __init__(self, path, *, mode: str, interval: float = 5.0):
        import h5py

        if mode not in ("new", "resume"):
            raise ValueError(f"SnapshotFile mode = {mode!r}: must be 'new' or 'resume'")
        # a symbolic link is written through: the snapshot replaces its target (and the lock guards the target,
        # whatever name a second writer uses), the link stays a link
        self.path = Path(os.path.realpath(path))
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


def write_whole(path, text: str) -> None:
    """Write the text file ``path`` whole or not at all: a temporary name beside it, synced, then renamed over it
    (atomic), so a kill at any moment leaves the old file or the new one, never half of either."""
    import tempfile

    path = Path(path)
    # a name of its own (not one fixed per target): two writers of one file at once cannot write into each other's
    fd, name = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(name)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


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
            version = f.attrs.get("format_version", 1)
            if not (isinstance(version, (int, np.integer)) and 1 <= version <= FORMAT_VERSION):
                raise ResultsFileError(f"{path}: format_version = {version}: this warpgran reads versions 1 .. "
                                       f"{FORMAT_VERSION} (a newer warpgran wrote it: update to read it)")
        except BaseException:
            f.close()
            raise
        return f


FORMAT_VERSION = 2
"""The results and settle files' layout version, the root attribute ``format_version`` every writer stores
(docs/results.md): 1, files without it; 2 (2026-12-17) adds ``replicas/healthy_until``, ``failures/outlet_width``
and the lab's strict-JSON waveforms. A reader refuses a version above its own, so an older warpgran cannot read a
newer file's rows the wrong way (a lab's rows as sine replicas); a new column the reader lacks raises the version."""



class SettleWriter:
    """Writes a settle run incrementally into a :class:`SnapshotFile` (a kill leaves the last committed
    snapshot); use as a context manager. ``overwrite``: replace an existing ``path`` (else refused)."""

    def __init__(self, path, *, model, dt: float, command: str = "", overwrite: bool = False,
                 interval: float = 5.0):
        from . import __version__

        _refuse_existing(path, overwrite)
        # an existing file (--overwrite) stands until the first record: a run stopped before it loses nothing
        self._hold = Path(path).exists()
        self._busy = False  # inside a record: one cut off by an exception (a signal, a full disk) is never committed
        self._snap = SnapshotFile(path, mode="new", interval=interval)
        put_attrs(self.file, {"warpgran_version": __version__, "warp_version": _warp_version(),
                              "format_version": FORMAT_VERSION, "device": str(model.device),
                              "precision": model.precision.value, "dt": dt,
                              "created": datetime.datetime.now().isoformat(timespec="seconds"),
                              "command": command or " ".join(sys.argv)})
        g = self.file.create_group("settle")
        g.create_dataset("grain_world", data=model.grain_world_np)
        g.create_dataset("radius", data=model.grain_radius_np)
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(256,), **CHECKSUM)
        g.create_dataset("kinetic_energy", shape=(0, model.world_count), maxshape=(None, model.world_count),
                         dtype="f8", chunks=(256, model.world_count), **CHECKSUM)
        put_attrs(g["time"], {"units": "sqrt(d1/g)"})
        put_attrs(g["kinetic_energy"], {"units": "M g d1"})
        if not self._hold:
            self._snap.commit()

    @property
    def file(self):
        return self._snap.file

    def append(self, time: float, kinetic_energy: np.ndarray) -> None:
        """Record the total kinetic energy per world (M g d1) at ``time`` (sqrt(d1/g)), committed at most every
        ``interval`` seconds (the first at once where it replaces an existing file). A record cut off half-way by an
        exception stays out of every commit (the last snapshot stands): its time was once committed beside a kinetic
        energy of zeros."""
        self._busy = True
        g = self.file["settle"]
        t, ke = g["time"], g["kinetic_energy"]
        n = t.shape[0]
        t.resize((n + 1,))
        ke.resize((n + 1, ke.shape[1]))
        t[n] = time
        ke[n] = kinetic_energy
        self._busy = False
        self._snap.changed()
        self._snap.commit(force=self._hold)
        self._hold = False

    def finish(self, x: np.ndarray) -> None:
        """Write the final positions ``x`` (N, 2) in d1 and commit."""
        self._busy = True
        self.file["settle"].create_dataset("x", data=x)
        self._busy = False
        self._snap.changed()
        self._snap.commit()
        self._hold = False

    def close(self, *, commit: bool = True) -> None:
        """Commit (``commit``) and end; a replaced file that got no record yet stands as it was, and a record cut
        off by an exception is left out (the last snapshot stands)."""
        self._snap.close(commit=commit and not self._hold and not self._busy)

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
        out["attrs"] = read_attrs(f)
    return out


# -- results of hopper runs -------------------------------------------------------------------------------------
RESULTS_FIELDS = {
    "gamma": "f8", "outlet_width": "f8", "unclog_time": "f8", "censored": "?", "grains_left": "i4",
    "arch_size": "i4", "t_max": "f8", "seed": "i8", "pool_state": "i8", "failed": "?", "unclog_gap": "f8",
    "waveform": "i4", "wall_work": "f8", "rms_acceleration": "f8", "peak_acceleration": "f8", "peak_velocity": "f8",
    "healthy_until": "f8",
}
"""Per-replica columns of ``replicas`` (see docs/results.md): unclog_time in vibration periods, NaN if censored;
unclog_gap the arch's largest chain gap at the unclogging (d1, :func:`warpgran.arches.chain_gap`), NaN if not
unclogged. The lab's (``warpgran lab``, docs/lab.md): ``waveform`` the row of the file's ``waveforms``
attribute the walls followed (-1: the scene's sine at ``gamma``, every row of a ``warpgran run``), and the
walls' cost up to the replica's end: ``wall_work`` (m1 g d1), ``rms_acceleration`` and ``peak_acceleration`` (g),
``peak_velocity`` (sqrt(g d1)); NaN outside a lab (a failed replica's: up to its ``healthy_until``).
``healthy_until``: a failed replica's follow-up, the periods it had run at the last look at which the numerical
watch found it sound and it was still clogged (the analysis censors it there); NaN for every other row. In a lab
``gamma`` is the waveform's nominal RMS acceleration (NaN for a ramp), kept for the record: a replica is named by
(pool_state, waveform) there (:func:`replica_key`)."""

def wall_cost_fields(cost, steps) -> dict:
    """Replica columns from the walls' cost accumulators (``cost`` (..., 4): work, sum of a^2, max |a|, max |v| over
    ``steps`` steps, the columns of :meth:`warpgran.walls.WallCost.read` and of ``checkpoint/wall_cost``):
    ``wall_work`` (m1 g d1), ``rms_acceleration`` = sqrt(sum a^2 / steps) (NaN after 0 steps) and
    ``peak_acceleration`` in g (g = 1 in warpgran's units), ``peak_velocity`` (sqrt(g d1)). The one decoder of the
    four columns, for finished rows (:mod:`warpgran.protocol`) and checkpointed ones (:func:`read_ensemble`)."""
    cost = np.asarray(cost, dtype=np.float64)
    steps = np.asarray(steps, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.where(steps > 0, np.sqrt(cost[..., 1] / np.where(steps > 0, steps, 1.0)), np.nan)
    return {"wall_work": cost[..., 0], "rms_acceleration": rms, "peak_acceleration": cost[..., 2],
            "peak_velocity": cost[..., 3]}


ADDED_FIELDS = {"unclog_gap": np.nan, "waveform": -1, "wall_work": np.nan, "rms_acceleration": np.nan,
                "peak_acceleration": np.nan, "peak_velocity": np.nan, "healthy_until": np.nan}
"""Columns added to ``replicas`` after files were first written, with the value that says "not recorded" in a
file without them (NaN, never a value that could be a measurement): such a file reads with that value, and a
run resuming it adds the column with that value for its earlier rows."""


FAILURE_CAUSE_BYTES = 512
"""Room for a failure's likely cause in ``failures/cause`` (the longest the watch writes is about 420 bytes)."""

FAILURE_FIELDS = (("replica", "i8", 256, -1), ("seed", "i8", 256, -1), ("step", "i8", 256, -1),
                  ("value", "f8", 256, np.nan), ("suggested_dt", "f8", 256, np.nan), ("stage", "S32", 256, b""),
                  ("quantity", "S32", 256, b""), ("limit", "f8", 256, np.nan),
                  ("cause", f"S{FAILURE_CAUSE_BYTES}", 16, b""), ("outlet_width", "f8", 256, np.nan))
"""The columns of ``failures`` (docs/results.md): name, dtype, chunk rows, and the value of a row written before
the column existed (``limit``, ``cause`` and ``outlet_width`` came later; the others are there in every file with
the group)."""


def replica_key(pool_state, gamma, waveform=-1) -> tuple:
    """What names a replica within a file: (pool_state, gamma) for the scene's sine, (pool_state, "waveform", w)
    for waveform w of a lab (whose ``gamma`` may be NaN, which equals nothing)."""
    w = int(waveform)
    return (int(pool_state), "waveform", w) if w >= 0 else (int(pool_state), float(gamma))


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
        self._busy = self._hold = False
        if resume:
            with _reading(path):
                self._snap = SnapshotFile(path, mode="resume", interval=interval)
            if "replicas/arch_angles" not in self.file:
                self._snap.close(commit=False)
                raise ResultsFileError(f"{path}: not a warpgran results file (no replicas group); cannot resume")
            self.max_angles = int(self.file["replicas/arch_angles"].shape[1])
            with self._edit(force=False) as f:
                # the columns added below bring an older file to this layout
                put_attrs(f, {"resumed": datetime.datetime.now().isoformat(timespec="seconds"),
                              "format_version": FORMAT_VERSION})
                g = f["replicas"]
                for name, missing in ADDED_FIELDS.items():
                    if name not in g:
                        n = g["gamma"].shape[0]
                        g.create_dataset(name, data=np.full(n, missing, dtype=RESULTS_FIELDS[name]), maxshape=(None,),
                                         chunks=(1024,), **CHECKSUM)
            return
        _refuse_existing(path, overwrite)
        # an existing file (--overwrite) stands until the new one holds something (a pool batch, a replica, a
        # failure, a checkpoint, the complete mark): a run stopped or failing before that loses nothing
        self._hold = Path(path).exists()
        self._snap = SnapshotFile(path, mode="new", interval=interval)
        with self._edit(force=True, content=False) as f:
            put_attrs(f, {"warpgran_version": __version__, "warp_version": _warp_version(),
                          "created": datetime.datetime.now().isoformat(timespec="seconds"), **(attrs or {}),
                          "format_version": FORMAT_VERSION})
            _create_replica_groups(f, max_angles)
        self.max_angles = max_angles

    @property
    def file(self):
        """The open h5py file of the work copy (replaced at every commit: do not keep it)."""
        return self._snap.file

    @contextlib.contextmanager
    def _edit(self, *, force: bool, content: bool = True):
        """One complete change of the file: committed (``force``) or marked for the next throttled commit once
        it has ended; an exception inside leaves it out of every later commit (the last snapshot stands). A new
        file's skeleton (``content`` False) replacing an existing file is held back until the first content."""
        self._busy = True
        yield self.file
        self._busy = False
        self._snap.changed()
        if content and self._hold:
            self._hold, force = False, True
        if not self._hold:
            self._snap.commit(force=force)

    @staticmethod
    def _append(ds, values):
        values = np.asarray(values)
        n = ds.shape[0]
        ds.resize((n + values.shape[0],) + ds.shape[1:])
        ds[n:] = values
        return n

    def add_replica(self, *, angles=None, series=None, failure=None, **fields) -> int:
        """Append one replica: every field of RESULTS_FIELDS, its initial arch angles (degrees) and, optionally,
        its stroboscopic angle series (frames, N_phi), one frame per vibration period. ``failure``: the
        :class:`~warpgran.guards.Failure` that stopped it while vibrated, recorded in ``failures`` (stage
        "vibrate", this row) in the same commit as the row: a kill cannot leave a failed row without its
        failure's record (a resume does not run a replica whose row is in the file again). Returns its row."""
        fields = {**ADDED_FIELDS, **fields}  # a caller that does not know a later column writes "not recorded"
        missing = set(RESULTS_FIELDS) - set(fields)
        unknown = set(fields) - set(RESULTS_FIELDS)
        if missing or unknown:
            raise ValueError(f"replica fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
        with self._edit(force=False) as f:
            row = self._add_replica(angles, series, fields)
            if failure is not None:
                self._failure_row(f, failure, seed=fields["seed"], stage="vibrate", replica=row,
                                  outlet_width=fields["outlet_width"])
            return row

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

    def add_pool(self, states, rejected=(), *, outlet_width: float = float("nan"), failures=()) -> int:
        """Append clogged states (:class:`~warpgran.pool.ClogState`) to the file's pool, the rejected clogs
        ((seed, grains_left) pairs, at ``outlet_width``) to ``pool_rejected`` and the batch's fill worlds the watch
        stopped ((seed, Failure) pairs) to ``failures``, in one commit: a batch is in the file whole or not at all,
        so a resumed run that fills it again records nothing twice. Returns the pool row of the first appended
        state (replicas refer to pool rows in ``pool_state``)."""
        first = self.pool_size
        with self._edit(force=True) as f:
            for seed, failure in failures:
                self._failure_row(f, failure, seed=seed, stage="pool", replica=-1, outlet_width=outlet_width)
            write_pool(f, list(states), dtype=self.pool_dtype)
            g = f.require_group("pool_rejected")
            if "seed" not in g:
                for name, dt in _REJECTED_FIELDS:
                    g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,), **CHECKSUM)
            rejected = list(rejected)
            if rejected:
                L = states[0].outlet_width if states else outlet_width
                self._append(g["seed"], [s for s, _ in rejected])
                self._append(g["grains_left"], [n for _, n in rejected])
                self._append(g["outlet_width"], [L] * len(rejected))
        return first

    def failed_pool_seeds(self, outlet_width: float) -> list[int]:
        """Fill seeds of outlet width L whose fill world the watch stopped (``failures`` of stage pool): tried, not
        to be tried again."""
        rows = read_failures(self.file)
        keep = (rows["stage"] == "pool") & np.isclose(rows["outlet_width"], outlet_width)
        return [int(s) for s in rows["seed"][keep]]

    def add_failure(self, failure, *, seed: int, stage: str, replica: int = -1,
                    outlet_width: float = float("nan")) -> None:
        """Record a world stopped by the watch (:class:`~warpgran.guards.Failure`) in ``failures``: the replica
        row (-1 while making the pool), the fill seed, the stage, the step, the quantity, its value, its limit,
        the suggested dt (NaN where dt is not the likely cause) and the likely cause (UTF-8, at most
        ``FAILURE_CAUSE_BYTES``), and the outlet width L of its hopper. ``limit``, ``cause`` and ``outlet_width``
        came later: a file written before them gets them on its next failure, NaN and empty for its earlier rows
        ("not recorded"). A pool batch's failures go in with its states (:meth:`add_pool`)."""
        with self._edit(force=False) as f:
            self._failure_row(f, failure, seed=seed, stage=stage, replica=replica, outlet_width=outlet_width)

    def _failure_row(self, f, failure, *, seed, stage, replica, outlet_width) -> None:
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
                            ("limit", failure.limit), ("cause", cause), ("outlet_width", outlet_width)):
            self._append(g[name], [value])

    def save_checkpoints(self, items, *, ran=None) -> None:
        """Replace the ``checkpoint`` entries of the replicas ``ran`` (:func:`replica_key`'s; None: every entry) by
        ``items``, those of them still running when a run stopped early: (pool_state row, gamma, current ClogState,
        elapsed steps, angle series or None[, waveform, walls' cost row or None]). The entries of other replicas
        stay, bitwise: a resumed sweep's later L, or a Gamma a resume did not give, continues from them later. Entries
        of replicas whose row is in the file are dropped: a resumed run killed after writing such a row, before it
        saved its checkpoint, leaves them stale, and kept they made a finished run's file look running (a sweep part
        never complete, refused by warpgran merge without --allow-running)."""
        items = list(items)
        if ran is not None and "checkpoint" in self.file:
            ran = set(ran) | self.done()
            with _opened(self.file) as (name, f):
                rows = _checkpoint_rows(name, f)
            states = read_pool(self.file, group="checkpoint")
            kept = [(int(p), float(g), st, int(n), list(frames) if len(frames) else None, int(w),
                     None if np.isnan(c).any() else tuple(c))
                    for p, g, w, c, n, st, frames in zip(rows["pool_state"], rows["gamma"], rows["waveform"],
                                                         rows["wall_cost"], rows["elapsed_steps"], states,
                                                         rows["series"])
                    if replica_key(p, g, w) not in ran]
            items = kept + items
        with self._edit(force=True):
            self._save_checkpoints(items)

    def _save_checkpoints(self, items) -> None:
        if "checkpoint" in self.file:
            del self.file["checkpoint"]
        if not items:
            return
        write_pool(self.file, [it[2] for it in items], dtype="f8", group="checkpoint")
        g = self.file["checkpoint"]
        g.create_dataset("pool_state", data=np.array([it[0] for it in items], dtype=np.int64))
        g.create_dataset("gamma", data=np.array([it[1] for it in items], dtype=np.float64))
        g.create_dataset("elapsed_steps", data=np.array([it[3] for it in items], dtype=np.int64))
        g.create_dataset("waveform", data=np.array([it[5] if len(it) > 5 else -1 for it in items], dtype=np.int32))
        g.create_dataset("wall_cost", data=np.array(
            [it[6] if len(it) > 6 and it[6] is not None else np.full(4, np.nan) for it in items], dtype=np.float64))
        frames = [np.zeros((0, self.max_angles)) if it[4] is None
                  else np.asarray(it[4], dtype=np.float64).reshape(len(it[4]), -1)
                  for it in items]
        g.create_dataset("series_offset",
                         data=np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64))
        width = max([f.shape[1] for f in frames] + [1])
        block = np.full((sum(len(f) for f in frames), width), np.nan)
        row = 0
        for f in frames:
            block[row:row + len(f), : f.shape[1]] = f
            row += len(f)
        g.create_dataset("series", data=block)
        put_attrs(g, {"what": "replicas running when the run stopped early: their state at that check (pool "
                              "layout), elapsed steps and angle series; warpgran run --resume continues them"})

    def checkpoints(self) -> dict:
        """{:func:`replica_key`: (ClogState, elapsed steps, list of angle frames, walls' cost row or None)} from
        ``checkpoint``."""
        if "checkpoint" not in self.file:
            return {}
        with _opened(self.file) as (name, f):
            rows = _checkpoint_rows(name, f)
        states = read_pool(self.file, group="checkpoint")
        return {replica_key(p, g, w): (st, int(n), list(frames), None if np.isnan(c).any() else tuple(c))
                for p, g, w, c, n, st, frames in zip(rows["pool_state"], rows["gamma"], rows["waveform"],
                                                     rows["wall_cost"], rows["elapsed_steps"], states, rows["series"])}

    def pool_states(self, outlet_width: float | None = None) -> list:
        """(pool row, :class:`~warpgran.pool.ClogState`) of every state of the file's pool (of outlet width L
        only, if given), in row order; [] before the pool has any."""
        return read_pool(self.file, outlet_width, with_rows=True) if self.pool_size else []

    def rejected_seeds(self, outlet_width: float) -> list[int]:
        """Fill seeds of the clogs of outlet width L rejected so far (``pool_rejected``): tried, not to be tried
        again."""
        rej = read_rejected(self.file)
        return [int(s) for s, L in zip(rej["seed"], rej["outlet_width"]) if np.isclose(L, outlet_width)]

    def summary(self) -> list[dict]:
        """:func:`replica_summary` of every replica in the file (every invocation of a resumed run)."""
        g = self.file["replicas"]
        cols = {k: g[k][()] for k in ("outlet_width", "gamma", "unclog_time", "censored", "failed", "t_max")}
        for k in ("waveform", "healthy_until"):
            if k in g:
                cols[k] = g[k][()]
        return replica_summary(cols)

    def done(self) -> set:
        """:func:`replica_key` of every replica already in the file."""
        g = self.file["replicas"]
        if "pool_state" not in g:
            return set()
        w = g["waveform"][()] if "waveform" in g else np.full(g["gamma"].shape[0], -1)
        return {replica_key(p, gam, k) for p, gam, k in zip(g["pool_state"][()].tolist(), g["gamma"][()].tolist(),
                                                            w.tolist())}

    @property
    def pool_size(self) -> int:
        return int(self.file["pool/seed"].shape[0]) if "pool/seed" in self.file else 0

    def mark_complete(self, attrs: dict | None = None) -> None:
        """Mark the file as a finished part of a sweep (root attribute ``complete`` = True, with ``attrs``) and
        commit: :func:`part_status` then calls it complete, and a sweep never runs its shard again."""
        with self._edit(force=True) as f:
            put_attrs(f, {**(attrs or {}), "complete": True})

    def close(self):
        """Commit what has come since the last commit (unless a change was cut off by an exception) and end; a file
        being replaced that got no content yet stands as it was."""
        self._snap.close(commit=not self._busy and not self._hold)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _create_replica_groups(f, max_angles: int) -> None:
    """The empty ``replicas`` and ``arch_series`` groups of a new results file (``max_angles`` columns of angles)."""
    g = f.create_group("replicas")
    for name, dt in RESULTS_FIELDS.items():
        g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,), **CHECKSUM)
    put_attrs(g["unclog_time"], {"units": "vibration periods (NaN: censored at t_max)"})
    g.create_dataset("arch_angles", shape=(0, max_angles), maxshape=(None, max_angles), dtype="f8",
                     chunks=(1024, max_angles), fillvalue=np.nan, **CHECKSUM)
    put_attrs(g["arch_angles"], {"units": "degrees, measured on the outlet side, NaN-padded"})
    s = f.create_group("arch_series")
    s.create_dataset("angles", shape=(0, max_angles), maxshape=(None, max_angles), dtype="f8",
                     chunks=(4096, max_angles), fillvalue=np.nan, **CHECKSUM)
    for name in ("replica", "start", "length"):
        s.create_dataset(name, shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,), **CHECKSUM)


def read_results(path) -> dict:
    """A results file as numpy arrays: ``replicas`` (dict of columns), ``arch_angles`` (n, max_angles),
    ``series`` (dict replica row -> (frames, N_phi) angle array), ``attrs``. A file that is missing, not HDF5,
    damaged, or not of the layout of docs/results.md (a missing column, columns of unequal length, a series
    outside its table) is a :class:`~warpgran.errors.ResultsFileError` naming the file and the fault."""
    with _reading(path), open_results(path) as f:
        out = _replicas_table(path, f)
        reps, starts, lengths = out.pop("index")
        angles = f["arch_series/angles"][()]
        for r, start, length in zip(reps, starts, lengths):
            block = angles[start:start + length]
            keep = ~np.all(np.isnan(block), axis=0)
            out["series"][int(r)] = block[:, keep]
    return out


def _replicas_table(path, f) -> dict:
    """The ``replicas`` table of an open results file, checked as :func:`read_results` documents: ``replicas``,
    ``arch_angles``, ``attrs``, ``series`` (empty) and ``index``, the ``arch_series`` (replica, start, length)
    columns, each entry checked to lie inside its tables (the frames themselves are not read)."""
    if "replicas" not in f:
        what = " (a warpgran settle file)" if "settle" in f else ""
        raise ResultsFileError(f"{path}: not a warpgran results file{what}: no replicas group")
    g = f["replicas"]
    missing = [k for k in list(RESULTS_FIELDS) + ["arch_angles"] if k not in g and k not in ADDED_FIELDS]
    if missing:
        raise ResultsFileError(f"{path}: replicas lacks the column(s) {', '.join(missing)}")
    out = {"replicas": {k: g[k][()] for k in RESULTS_FIELDS if k in g}, "arch_angles": g["arch_angles"][()],
           "attrs": read_attrs(f), "series": {}}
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
    frames = len(s["angles"])
    reps, starts, lengths = s["replica"][()], s["start"][()], s["length"][()]
    if not (len(reps) == len(starts) == len(lengths)):
        raise ResultsFileError(f"{path}: arch_series/replica, start and length differ in length")
    for r, start, length in zip(reps, starts, lengths):
        if not (0 <= r < n and 0 <= start and 0 <= length and start + length <= frames):
            raise ResultsFileError(f"{path}: arch_series entry (replica {r}, start {start}, length {length}) "
                                   f"lies outside its tables ({n} replicas, {frames} frames)")
    out["index"] = (reps, starts, lengths)
    return out


def _checkpoint_series(g) -> list:
    """The angle series of each replica of a ``checkpoint`` group: (frames, N_phi) arrays, NaN padding cut."""
    off, block = g["series_offset"][()], g["series"][()]
    out = []
    for k in range(len(off) - 1):
        frames = block[off[k]:off[k + 1]]
        out.append(frames[:, ~np.all(np.isnan(frames), axis=0)] if len(frames) else frames[:, :0])
    return out


@contextlib.contextmanager
def _opened(path_or_file):
    """(name, file): a path opened read-only (:func:`open_results`) and closed after, or an open h5py file (a
    writer's work copy) left open; whatever reading it raises is one ResultsFileError line (:func:`_reading`)."""
    import h5py

    if isinstance(path_or_file, h5py.File):
        with _reading(path_or_file.filename):
            yield path_or_file.filename, path_or_file
    else:
        with _reading(path_or_file), open_results(path_or_file) as f:
            yield path_or_file, f


# -- the clogged-state pool: groups pool and checkpoint ---------------------------------------------------------
POOL_GRAIN_FIELDS = ("x", "v", "omega", "f", "torque", "radius", "mass", "material", "plane_touch")
"""Per-grain datasets of a pool group, each the :class:`~warpgran.pool.ClogState` field of its name (as is
``plane_history``, (G, P, 2))."""

_POOL_STATE_ROWS = ("seed", "outlet_width", "time", "half_list", "grain_offset", "contact_offset", "arch_offset",
                    "angle_offset", "arch_grains", "arch_angles")
"""The datasets of a pool group with a row per state (or per arch grain, per arch angle), none per grain or contact:
what :func:`read_pool_rows` reads and a light copy keeps whatever its size (:func:`write_light_copy`)."""
_POOL_ROWS = _POOL_STATE_ROWS + ("plane_history",)
_POOL_CONTACTS = ("contact_grain", "contact_partner", "contact_history")
_CHECKPOINT_ROWS = ("pool_state", "gamma", "elapsed_steps", "series", "series_offset", "waveform", "wall_cost")
"""What a checkpoint group adds to the pool layout: a row per running replica (its angle series, a row per frame)."""


def write_pool(file, states, *, dtype: str = "f8", group: str = "pool") -> None:
    """Append ``states`` to the ``pool`` group of an open h5py ``file`` (created if absent; ragged per-state
    data concatenated with offsets, schema in docs/results.md) and flush. ``dtype`` of the real-valued
    per-grain and per-contact data, fixed when the group is created: "f4" is exact for the states of a
    float32 run and halves the file; the data are gzip-compressed (a paper-size pool is about 1e3 states of
    1600 grains)."""
    if not states and group not in file:
        return
    g = file.require_group(group)
    if "grain_offset" not in g:
        for name in ("grain_offset", "contact_offset", "arch_offset", "angle_offset"):
            g.create_dataset(name, data=np.zeros(1, dtype=np.int64), maxshape=(None,), chunks=(1024,), **CHECKSUM)
        for name, dt in (("seed", "i8"), ("outlet_width", "f8"), ("time", "f8"), ("half_list", "?")):
            g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,), **CHECKSUM)
        P = states[0].plane_history.shape[1] if states else 0
        shapes = {"x": (2,), "v": (2,), "omega": (), "f": (2,), "torque": (), "radius": (), "mass": (),
                  "material": (), "plane_touch": (), "plane_history": (P, 2)}
        packed = dict(compression="gzip", compression_opts=4, shuffle=True, **CHECKSUM)
        for name, shp in shapes.items():
            dt = "i4" if name in ("material", "plane_touch") else dtype
            g.create_dataset(name, shape=(0, *shp), maxshape=(None, *shp), dtype=dt, chunks=(4096, *shp), **packed)
        g.create_dataset("contact_grain", shape=(0,), maxshape=(None,), dtype="i4", chunks=(8192,), **packed)
        g.create_dataset("contact_partner", shape=(0,), maxshape=(None,), dtype="i4", chunks=(8192,), **packed)
        g.create_dataset("contact_history", shape=(0, 2), maxshape=(None, 2), dtype=dtype, chunks=(8192, 2),
                         **packed)
        g.create_dataset("arch_grains", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,), **CHECKSUM)
        g.create_dataset("arch_angles", shape=(0,), maxshape=(None,), dtype="f8", chunks=(1024,), **CHECKSUM)
        put_attrs(g, {"units": "lengths d1, times sqrt(d1/g), masses m1; v, omega at t - dt/2, f, torque at t - dt"})

    def append(name, values):
        ds = g[name]
        values = np.asarray(values)
        k = ds.shape[0]
        ds.resize((k + values.shape[0],) + ds.shape[1:])
        ds[k:] = values

    for s in states:
        for name in POOL_GRAIN_FIELDS + ("plane_history",):
            append(name, getattr(s, name))
        append("contact_grain", s.contact_grain)
        append("contact_partner", s.contact_partner)
        append("contact_history", s.contact_history.reshape(-1, 2))
        append("arch_grains", s.arch_grains)
        append("arch_angles", s.arch_angles)
        append("grain_offset", [g["grain_offset"][-1] + s.grain_count])
        append("contact_offset", [g["contact_offset"][-1] + s.contact_grain.size])
        append("arch_offset", [g["arch_offset"][-1] + s.arch_grains.size])
        append("angle_offset", [g["angle_offset"][-1] + s.arch_angles.size])
        append("seed", [s.seed])
        append("outlet_width", [s.outlet_width])
        append("time", [s.time])
        append("half_list", [s.pair_list == "half"])
    file.flush()


def read_pool(path_or_file, outlet_width: float | None = None, *, with_rows: bool = False, group: str = "pool") -> list:
    """Every clogged state of a file's ``pool`` group (optionally only those of outlet width L), as float64
    arrays; with ``with_rows``, (pool row, state) pairs. A file that is not a results file with such a group,
    or whose offsets do not fit its datasets, is a :class:`~warpgran.errors.ResultsFileError`."""
    with _opened(path_or_file) as (name, f):
        if group not in f:
            raise ResultsFileError(f"{name}: no {group} group (clogged states) in this file")
        g = f[group]
        missing = sorted(set(POOL_GRAIN_FIELDS + _POOL_ROWS + _POOL_CONTACTS) - set(g))
        if missing:
            raise ResultsFileError(f"{name}: {group} lacks {', '.join(missing)}")
        data = {k: g[k][()] for k in g}
        for k in ("x", "v", "omega", "f", "torque", "radius", "mass", "plane_history", "contact_history"):
            data[k] = data[k].astype(np.float64)
        _check_pool_layout(name, group, data)
        return _pool_states(data, outlet_width, with_rows)


POOL_STATE_KEYS = ("hopper", "grains.diameters", "readings", "numerics.dt", "numerics.contact_scheme")
"""The scene values a clogged state depends on: the walls' geometry and the outlet's reading (a contact partner
beyond the grains is a wall particle of that geometry), the grain sizes, and the time step and contact scheme
(velocities and forces are staggered by them). A state vibrated under a scene that differs in one of them (``--pool``)
would run other physics than it was made in; the vibration, protocol and materials may differ."""


def check_pool_scene(path, scene) -> None:
    """Refuse (one-line ConfigError) to vibrate the clogged states of the results file ``path`` under ``scene``
    unless the scene stored in the file agrees with it on :data:`POOL_STATE_KEYS` (hopper.outlet aside: the
    states are chosen by L)."""
    from .errors import ConfigError
    from .scene import scene_from_text

    with _reading(path):
        with _opened(path) as (name, f):
            stored = read_attrs(f).get("scene")
    if stored is None:
        raise ConfigError(f"--pool {path}: no scene attribute: which scene made its clogged states cannot be told")
    made = scene_from_text(str(stored), path=f"{path}:/scene").model_dump(exclude={"text", "path"})
    now = scene.model_dump(exclude={"text", "path"})
    for values in (made, now):
        values["hopper"].pop("outlet")

    def pick(values, key):
        for part in key.split("."):
            values = values[part]
        return values

    diff = [d for key in POOL_STATE_KEYS
            for d in _differences(pick(made, key), pick(now, key), key)]
    if diff:
        raise ConfigError(f"--pool {path}: its clogged states were made under another {', '.join(diff[:4])}"
                          f"{', ...' if len(diff) > 4 else ''} than {scene.path or scene.name}'s; they can only be "
                          "vibrated under the scene values they were made in (hopper, grain diameters, readings, "
                          "dt, contact scheme)")


def read_pool_rows(path_or_file, group: str = "pool") -> dict:
    """The per-state rows of a file's ``pool`` (or ``checkpoint``) group, without reading its grain and contact
    arrays (so a light copy, :func:`write_light_copy`, reads too): ``seed``, ``outlet_width``, ``time``,
    ``half_list``, and ``grain_count``, ``contact_count``, ``arch_size`` (S,); ``arch_grains`` and
    ``arch_angles``, lists of S arrays. Offsets are checked as :func:`read_pool` checks them."""
    with _opened(path_or_file) as (name, f):
        return _pool_rows(name, f, group)


def _pool_rows(name, f, group) -> dict:
    if group not in f:
        raise ResultsFileError(f"{name}: no {group} group (clogged states) in this file")
    g = f[group]
    missing = sorted(set(_POOL_STATE_ROWS) - set(g))
    if missing:
        raise ResultsFileError(f"{name}: {group} lacks {', '.join(missing)}")
    data = {k: g[k][()] for k in _POOL_STATE_ROWS}
    _check_pool_layout(name, group, data)
    go, co, ao, po = (data[k] for k in ("grain_offset", "contact_offset", "arch_offset", "angle_offset"))
    S = len(data["seed"])
    return {"seed": data["seed"], "outlet_width": data["outlet_width"], "time": data["time"],
            "half_list": data["half_list"], "grain_count": np.diff(go), "contact_count": np.diff(co),
            "arch_size": np.diff(ao), "arch_grains": [data["arch_grains"][ao[k]:ao[k + 1]] for k in range(S)],
            "arch_angles": [data["arch_angles"][po[k]:po[k + 1]] for k in range(S)]}


def _check_pool_layout(name, group, data) -> None:
    """Offsets that start at 0, never decrease and end at their datasets' lengths; rows of equal count; arch grains
    and contacts inside their state. Of the datasets ``data`` holds: the rows alone (:func:`_pool_rows`) or all."""
    S = len(data["seed"])
    for key in ("outlet_width", "time", "half_list"):
        if len(data[key]) != S:
            raise ResultsFileError(f"{name}: {group}/{key} has {len(data[key])} rows, {group}/seed {S}")
    for off, targets in (("grain_offset", POOL_GRAIN_FIELDS + ("plane_history",)),
                         ("contact_offset", _POOL_CONTACTS), ("arch_offset", ("arch_grains",)),
                         ("angle_offset", ("arch_angles",))):
        o = np.asarray(data[off])
        if o.ndim != 1 or len(o) != S + 1 or o[0] != 0 or (np.diff(o) < 0).any():
            raise ResultsFileError(f"{name}: {group}/{off} is not an offset table of {S} states")
        for t in targets:
            if t in data and len(data[t]) != o[-1]:
                raise ResultsFileError(f"{name}: {group}/{t} has {len(data[t])} rows, {group}/{off} ends at {o[-1]}")
    n = np.diff(data["grain_offset"])
    ag, ao = data["arch_grains"], data["arch_offset"]
    contacts = "contact_grain" in data
    for k in range(S):
        a = ag[ao[k]:ao[k + 1]]
        if a.size and (a.min() < 0 or a.max() >= n[k]):
            raise ResultsFileError(f"{name}: {group}/arch_grains of state {k} index outside its {n[k]} grains")
        if not contacts:
            continue
        # a contact's grain is one of the state's; its partner a grain (< n) or a wall particle (>= n), never
        # negative (load_state would read another world's grain)
        co = data["contact_offset"]
        g, p = data["contact_grain"][co[k]:co[k + 1]], data["contact_partner"][co[k]:co[k + 1]]
        if g.size and (g.min() < 0 or g.max() >= n[k] or p.min() < 0):
            raise ResultsFileError(f"{name}: {group}/contact_grain or contact_partner of state {k} index outside "
                                   f"its {n[k]} grains")


def _pool_states(data, outlet_width, with_rows) -> list:
    go, co, ao, po = data["grain_offset"], data["contact_offset"], data["arch_offset"], data["angle_offset"]
    out = []
    for k in range(len(data["seed"])):
        a, b = go[k], go[k + 1]
        c, d = co[k], co[k + 1]
        e, h = ao[k], ao[k + 1]
        s = ClogState(
            seed=int(data["seed"][k]), outlet_width=float(data["outlet_width"][k]),
            **{name: data[name][a:b] for name in POOL_GRAIN_FIELDS}, plane_history=data["plane_history"][a:b],
            contact_grain=data["contact_grain"][c:d], contact_partner=data["contact_partner"][c:d],
            contact_history=data["contact_history"][c:d], pair_list="half" if data["half_list"][k] else "full",
            arch_grains=data["arch_grains"][e:h],
            arch_angles=data["arch_angles"][po[k]:po[k + 1]],
            time=float(data["time"][k]))
        if outlet_width is None or np.isclose(s.outlet_width, outlet_width):
            out.append((k, s) if with_rows else s)
    return out


def _checkpoint_rows(name, f) -> dict:
    """The rows of a file's ``checkpoint`` group, one per replica still running when its run stopped:
    ``pool_state`` (the ``pool`` row it started from), ``gamma``, ``elapsed_steps``, ``grain_count`` (of its
    state now) and ``series`` (its angle frames so far, a list of (frames, N_phi)); checked to be of one length
    and to name rows of ``pool``. Its grain and contact arrays are not read (a light copy lacks them)."""
    held = _pool_rows(name, f, "checkpoint")
    g = f["checkpoint"]
    m = len(held["seed"])
    rows = {k: g[k][()] for k in ("pool_state", "gamma", "elapsed_steps")}
    # the lab's columns came later: a checkpoint without them held scene-sine replicas only
    rows["waveform"] = g["waveform"][()] if "waveform" in g else np.full(m, -1, dtype=np.int32)
    for k, v in rows.items():
        if v.shape != (m,):
            raise ResultsFileError(f"{name}: checkpoint/{k} is {v.shape}, expected ({m},), a row per held state")
    rows["wall_cost"] = g["wall_cost"][()] if "wall_cost" in g else np.full((m, 4), np.nan)
    if rows["wall_cost"].shape != (m, 4):
        raise ResultsFileError(f"{name}: checkpoint/wall_cost is {rows['wall_cost'].shape}, expected ({m}, 4)")
    off = g["series_offset"][()]
    if off.ndim != 1 or len(off) != m + 1 or off[0] != 0 or (np.diff(off) < 0).any() or off[-1] != len(g["series"]):
        raise ResultsFileError(f"{name}: checkpoint/series_offset is not an offset table of {m} series")
    if "pool/seed" not in f:
        raise ResultsFileError(f"{name}: a checkpoint group but no pool group (the states its replicas started from)")
    S = f["pool/seed"].shape[0]
    ps = rows["pool_state"]
    if m and (ps.min() < 0 or ps.max() >= S):
        raise ResultsFileError(f"{name}: checkpoint/pool_state names rows outside the pool's {S} states")
    return {**rows, "grain_count": held["grain_count"], "series": _checkpoint_series(g)}


# -- the other groups: pool_rejected, failures ------------------------------------------------------------------
_REJECTED_FIELDS = (("seed", "i8"), ("grains_left", "i4"), ("outlet_width", "f8"))
"""The columns of ``pool_rejected`` (docs/results.md) and their dtypes."""


def read_rejected(path_or_file) -> dict:
    """The clogs rejected while making the pool (``pool_rejected``): ``seed``, ``grains_left`` and
    ``outlet_width`` (r,) columns; empty in a file without the group (no pool batch made yet)."""
    with _opened(path_or_file) as (name, f):
        if "pool_rejected/seed" not in f:
            return {k: np.zeros(0, dtype=dt) for k, dt in _REJECTED_FIELDS}
        g = f["pool_rejected"]
        out = {k: g[k][()] for k, _ in _REJECTED_FIELDS}
    r = len(out["seed"])
    for k, v in out.items():
        if v.shape != (r,):
            raise ResultsFileError(f"{name}: pool_rejected/{k} is {v.shape}, expected ({r},)")
    return out


def read_failures(path_or_file) -> dict:
    """The worlds the numerical watch stopped (``failures``, docs/results.md): a (f,) column per name of
    :data:`FAILURE_FIELDS`, ``stage``, ``quantity`` and ``cause`` as str; a column the file predates reads as
    its "not recorded" value, as the writer fills it; empty columns in a file without failures."""
    with _opened(path_or_file) as (name, f):
        g = f["failures"] if "failures/replica" in f else None
        n = g["replica"].shape[0] if g is not None else 0
        out = {}
        for col, dt, _, missing in FAILURE_FIELDS:
            v = g[col][()] if g is not None and col in g else np.full(n, missing, dtype=dt)
            if v.shape != (n,):
                raise ResultsFileError(f"{name}: failures/{col} is {v.shape}, expected ({n},)")
            out[col] = np.char.decode(v, "utf-8", errors="replace") if col in ("stage", "quantity", "cause") else v
    return out


# -- what the command line asks of a results file ---------------------------------------------------------------
def replica_summary(replicas: dict) -> list[dict]:
    """One row per (L, Gamma), in increasing order, of the replica columns ``replicas`` (as :func:`read_results`
    gives them): ``outlet_width``, ``gamma``, the counts ``replicas``, ``censored``, ``failed`` and ``unclogged``
    (neither), ``median_unclog_time``, periods, the Kaplan-Meier median of the group's observations
    (:func:`observations`: censored and failed replicas at the time they were followed; NaN where S stays above
    1/2, and ``followed`` then the longest time observed, which the median exceeds), and ``mean_unclog_time``,
    the plain mean over the unclogged (NaN where none is; biased low under censoring). With a ``waveform``
    column (a lab) one row per (L, waveform), ``waveform`` in the row (-1: the scene's sine at gamma)."""
    from .stats import kaplan_meier

    obs = observations(replicas)
    L, gam = np.asarray(replicas["outlet_width"]), np.asarray(replicas["gamma"])
    t, cens, failed = (np.asarray(replicas[k]) for k in ("unclog_time", "censored", "failed"))
    wave = np.asarray(replicas.get("waveform", np.full(len(L), -1)))
    gam_key = np.where(wave >= 0, -1.0, gam)  # a lab row is named by its waveform (its gamma may be NaN)
    rows = []
    for key in sorted(set(zip(L.tolist(), wave.tolist(), gam_key.tolist()))):
        sel = (L == key[0]) & (wave == key[1]) & (gam_key == key[2])
        ok = sel & ~cens & ~failed
        g0 = float(gam[np.flatnonzero(sel)[0]])
        use = sel & obs["usable"]
        median = followed = math.nan
        if use.any():
            km = kaplan_meier(obs["time"][use], ~obs["event"][use])
            median, followed = float(km.median()), float(km.last_time)
        rows.append({"outlet_width": key[0], "gamma": g0, "waveform": int(key[1]), "replicas": int(sel.sum()),
                     "censored": int(cens[sel].sum()), "failed": int(failed[sel].sum()), "unclogged": int(ok.sum()),
                     "median_unclog_time": median, "followed": followed,
                     "mean_unclog_time": float(np.mean(t[ok])) if ok.any() else math.nan})
    return rows


def part_status(path) -> dict:
    """A sweep part's counts: ``complete`` (marked complete by its shard, its replicas readable with their
    checksums, no checkpoint left), ``replicas``, ``censored``, ``failed``, and ``replace_token`` (the token of the
    ``--overwrite`` sweep that wrote it, or None). A part that cannot be read is a ResultsFileError (a sweep then
    refuses to go on rather than run its shard over a damaged file, unless told to replace it)."""
    res = read_results(path)
    rep = res["replicas"]
    with _opened(path) as (_, f):
        running = "checkpoint/pool_state" in f
    return {"complete": bool(res["attrs"].get("complete", False)) and not running,
            "replicas": int(len(rep["gamma"])), "censored": int(np.sum(rep["censored"])),
            "failed": int(np.sum(rep["failed"])), "replace_token": res["attrs"].get("replace_token")}


def check_resumable(path, *, scene_text: str, precision: str, scene_name: str, lab_text: str | None = None) -> None:
    """Refuse to continue ``path`` (``warpgran run --resume``, checked before anything is written) unless it is a
    results file written for the very scene text ``scene_text`` (called ``scene_name`` in the message) in
    ``precision``: a one-line ConfigError, or a ResultsFileError where the file cannot be read. A file without a
    ``precision`` attribute predates it and was written in its scene's precision."""
    from .errors import ConfigError

    with _opened(path) as (_, f):  # the ConfigErrors are raised outside: _reading would rename them
        results = "replicas/arch_angles" in f
        a = read_attrs(f) if results else {}
        scene, prec, lab = a.get("scene"), a.get("precision"), a.get("lab")
    if not results:
        raise ConfigError(f"--resume: {path} is not a warpgran results file (no replicas group)")
    if scene != scene_text:
        raise ConfigError(f"--resume: {path} was written for another scene text than {scene_name}")
    if prec is None:  # a file from before the attribute ran in its scene's precision (the text is the same)
        from .scene import scene_from_text

        prec = scene_from_text(str(scene), path=f"{path}:/scene").numerics.precision
    if (None if lab is None else str(lab)) != lab_text:
        raise ConfigError(f"--resume: {path} was written " + ("by warpgran lab with another lab file" if lab is not None
                          and lab_text is not None else "by warpgran lab" if lab is not None else
                          "by warpgran run, not by warpgran lab"))
    if prec != precision:
        raise ConfigError(f"--resume: {path} was written in precision {prec}, not {precision} (pass --precision "
                          f"{prec})")


# -- several files as one ensemble ------------------------------------------------------------------------------
def _steps_per_period(name, attrs) -> int:
    """Steps of one vibration period of the run that wrote a results file: its root attribute ``steps_per_period``
    (:attr:`warpgran.scene.Scene.steps_per_period`, stored when the file is created)."""
    if "steps_per_period" in attrs:
        n = attrs["steps_per_period"]
    elif "scene" in attrs:
        # files written before the attribute existed: their run counted its steps with the scene it stored whole,
        # so that scene gives the same number. The one place io parses a scene, and only for such files.
        from .scene import scene_from_text

        n = scene_from_text(str(attrs["scene"])).steps_per_period
    else:
        raise ResultsFileError(f"{name}: neither a steps_per_period nor a scene attribute: the periods its "
                               "checkpointed replicas ran cannot be counted")
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ResultsFileError(f"{name}: steps_per_period = {n}: not a whole number >= 1")
    return int(n)


def read_ensemble(paths, *, running_as_censored: bool = True) -> dict:
    """Several results files (disjoint fill seeds: one ensemble made in parts, docs/results.md) as one
    :func:`read_results` dict, rows in file order. With ``running_as_censored``, each replica a run left in
    its ``checkpoint`` (still running when it stopped at ``--time-limit``) is a row too, right-censored at
    the periods it had run (``t_max`` = elapsed steps / steps per period, ``unclog_time`` NaN), marked in the
    extra column ``running``; its angle series so far is kept. ``pool_state`` counts the pools of the files in
    order (file i's rows after those of files 0 .. i-1, as in :func:`merge_results`), so that a state is one
    number across the ensemble (a lab's pairs). ``attrs`` are the first file's, with
    ``sources`` listing every file. Only the pool's and the checkpoint's rows are read, so a light copy
    (:func:`write_light_copy`) reads the same."""
    cols = {k: [] for k in RESULTS_FIELDS}
    cols["running"] = []
    angles, series, row = [], {}, 0
    base = 0  # pool rows of the earlier files: pool_state is numbered across the ensemble, as merge_results does
    attrs = None
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    origin = []  # the file of each row
    for i, path in enumerate(paths):
        res = read_results(path)
        attrs = dict(res["attrs"]) if attrs is None else attrs
        if res["attrs"].get("lab") != attrs.get("lab"):  # the waveform ids of two labs mean other waveforms
            raise ResultsFileError(f"{path} and {paths[0]}: not of one lab (other lab files, or a lab and a run): "
                                   "their replicas are of other wall motions and cannot be pooled")
        rep = res["replicas"]
        n = len(rep["gamma"])
        with _opened(path) as (_, f):
            pool_size = int(f["pool/seed"].shape[0]) if "pool/seed" in f else 0
        for k in RESULTS_FIELDS:
            cols[k].append(rep[k] + base if k == "pool_state" else rep[k])
        cols["running"].append(np.zeros(n, dtype=bool))
        origin.append(np.full(n, i))
        angles.append(res["arch_angles"])
        series.update({row + r: s for r, s in res["series"].items()})
        row += n
        base += pool_size
        if not running_as_censored:
            continue
        with _opened(path) as (name, f):
            if "checkpoint/pool_state" not in f:
                continue
            ck = _checkpoint_rows(name, f)
            pool = _pool_rows(name, f, "pool")
            per_period = _steps_per_period(name, read_attrs(f))
            # a checkpointed replica that finished later (a resumed run killed before it saved a new checkpoint)
            # counts once, finished
            finished = {replica_key(p, g, w) for p, g, w in zip(rep["pool_state"].tolist(), rep["gamma"].tolist(),
                                                                rep["waveform"].tolist())}
            keep = np.array([replica_key(p, g, w) not in finished
                             for p, g, w in zip(ck["pool_state"], ck["gamma"], ck["waveform"])], dtype=bool)
            ck = {k: [v[j] for j in np.flatnonzero(keep)] if k == "series" else v[keep] for k, v in ck.items()}
            ps = ck["pool_state"]
            m = len(ps)
            init = np.full((m, res["arch_angles"].shape[1]), np.nan)
            for k, p in enumerate(ps):
                a = pool["arch_angles"][p]
                init[k, : len(a)] = a
            values = {"gamma": ck["gamma"], "outlet_width": pool["outlet_width"][ps], "unclog_time": np.full(m, np.nan),
                      "censored": np.ones(m, bool), "grains_left": ck["grain_count"].astype(np.int32),
                      "arch_size": pool["arch_size"][ps].astype(np.int32), "t_max": ck["elapsed_steps"] / per_period,
                      "seed": pool["seed"][ps], "pool_state": ps + base - pool_size, "failed": np.zeros(m, bool),
                      "unclog_gap": np.full(m, np.nan), "waveform": ck["waveform"]}
            values.update(wall_cost_fields(ck["wall_cost"], ck["elapsed_steps"]), healthy_until=np.full(m, np.nan))
            for k in RESULTS_FIELDS:
                cols[k].append(np.asarray(values[k]).astype(RESULTS_FIELDS[k]))
            cols["running"].append(np.ones(m, dtype=bool))
            origin.append(np.full(m, i))
            angles.append(init)
            series.update({row + k: s for k, s in enumerate(ck["series"]) if len(s)})
            row += m
    width = max(a.shape[1] for a in angles)
    angles = [np.pad(a, ((0, 0), (0, width - a.shape[1])), constant_values=np.nan) for a in angles]
    attrs["sources"] = [str(p) for p in paths]
    replicas = {k: np.concatenate(v) for k, v in cols.items()}
    _refuse_counted_twice(paths, np.concatenate(origin), replicas)
    return {"replicas": replicas, "arch_angles": np.concatenate(angles), "attrs": attrs, "series": series}


def run_attrs(scene, *, device: str, first_seed: int, command: str, lab=None, lab_path: str = "",
              pool_source: str = "", **part) -> dict:
    """The root attributes a run stores in its results file (docs/results.md), the one list of them: the scene
    text and path, device, dt, ``steps_per_period``, ``precision``, ``first_seed`` and the command; for a lab
    (:class:`~warpgran.waveforms.Lab`) its text, where it and the pool came from and its waveforms as strict
    JSON (``null`` where a waveform has no such level; :func:`lab_waveforms` reads them); ``part`` adds a sweep
    part's own (``shard``, ``host``, ``device_name``, ``cuda_visible_devices``, ``replace_token``: those of
    :data:`_PART_ONLY_ATTRS`, which a merge does not copy)."""
    import json

    unknown = sorted(set(part) - set(_PART_ONLY_ATTRS))
    if unknown:
        raise ValueError(f"run_attrs: {', '.join(unknown)} are not part attributes ({', '.join(_PART_ONLY_ATTRS)})")
    attrs = {"scene": scene.text, "scene_path": scene.path, "device": device, "dt": scene.numerics.dt,
             "steps_per_period": scene.steps_per_period, "precision": scene.numerics.precision,
             "first_seed": first_seed, "command": command, **part}
    if lab is not None:
        def strict(v):  # JSON has no NaN: a level a waveform lacks is null
            if isinstance(v, dict):
                return {k: strict(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [strict(x) for x in v]
            return None if isinstance(v, float) and not math.isfinite(v) else v

        attrs.update(lab=lab.text, lab_path=str(lab_path), pool_source=str(pool_source),
                     waveforms=json.dumps([strict(w.describe()) for w in lab.waveforms], allow_nan=False))
    return attrs


def lab_waveforms(attrs: dict) -> list | None:
    """A lab's waveforms (a list of dicts, as :meth:`warpgran.waveforms.Waveform.describe` gives them) from a results
    file's root ``attrs``, or None for a file that is no lab's: the one test of "is this a lab" (the ``lab``
    attribute). Files written before the waveforms were strict JSON hold NaN tokens, which read as NaN."""
    import json

    if not attrs.get("lab"):
        return None
    if "waveforms" not in attrs:
        raise ResultsFileError("a lab's results file without its waveforms attribute: its waveform ids cannot be named")
    return json.loads(str(attrs["waveforms"]))


def replica_scene(attrs: dict, replicas: dict, k: int, *, name: str = "results file"):
    """What replica ``k`` of a results file (its root ``attrs`` and ``replicas`` table, :func:`read_results`) ran:
    (:class:`~warpgran.scene.Scene`, waveforms or None). The scene is the stored scene text at the row's outlet
    width L, in the file's ``precision`` (a run's ``--precision`` is stored there, not in the text; a file
    without the attribute ran in its scene's); in a lab (``lab`` attribute) the waveforms are the stored lab
    file's, the row's ``waveform`` the one its walls followed. The one reading of a file's run settings that a
    replay (``warpgran render``) needs; a ConfigError in one line where the file lacks them."""
    from .errors import ConfigError
    from .scene import scene_from_text, with_outlet

    if "scene" not in attrs:
        raise ConfigError(f"{name}: no scene attribute: the run of its replicas cannot be told")
    scene = with_outlet(scene_from_text(str(attrs["scene"]), path=f"{name}:/scene"),
                        float(replicas["outlet_width"][k]))
    if "precision" in attrs:
        scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(
            update={"precision": str(attrs["precision"])})})
    waveforms = None
    if attrs.get("lab"):
        from .waveforms import lab_from_text

        waveforms = list(lab_from_text(str(attrs["lab"]), path=f"{name}:/lab").waveforms)
        w = int(replicas["waveform"][k])
        if not 0 <= w < len(waveforms):
            raise ConfigError(f"{name}: replica {k} names waveform {w}, but its lab has {len(waveforms)}")
    return scene, waveforms


def observations(replicas: dict) -> dict:
    """The rows of a replicas table (:func:`read_results`, :func:`read_ensemble`) as survival observations, the one
    reading of the flags that every estimate uses: ``time`` (periods) and ``event`` (it unclogged there) of each row,
    arrays of shape (n,):

    * unclogged (no flag): an event at ``unclog_time``;
    * ``censored`` (ran to its t_max, or left running: :func:`read_ensemble` sets its t_max to the periods it had
      run) and ``running``: right-censored at ``t_max``;
    * ``failed`` (stopped by the numerical watch): right-censored at ``healthy_until``, the last look at which it was
      sound and still clogged (censoring assumes that going numerically bad says nothing of when the arch would
      have broken). A failed row without it (a file written before the column) has no follow-up that can be told,
      and is marked in ``failed_left_out``: no estimate may use it.

    Also ``failed_left_out`` (n,) bool and ``usable`` (n,) bool: a finite time >= 0 and not ``failed_left_out``."""
    n = len(replicas["gamma"])
    flag = {k: np.asarray(replicas[k], dtype=bool) if k in replicas else np.zeros(n, dtype=bool)
            for k in ("censored", "failed", "running")}
    healthy = np.asarray(replicas.get("healthy_until", np.full(n, np.nan)), dtype=np.float64)
    event = ~(flag["censored"] | flag["failed"] | flag["running"])
    time = np.where(event, np.asarray(replicas["unclog_time"], dtype=np.float64),
                    np.where(flag["failed"], healthy, np.asarray(replicas["t_max"], dtype=np.float64)))
    left_out = flag["failed"] & ~np.isfinite(healthy)
    return {"time": time, "event": event, "failed_left_out": left_out,
            "usable": np.isfinite(time) & (time >= 0) & ~left_out}


def _refuse_counted_twice(paths, origin, replicas) -> None:
    """One replica (outlet width, fill seed, Gamma) in the ensemble twice -- a part read twice, or parts with
    overlapping fill seeds -- would be counted twice by every estimator: a one-line ResultsFileError naming the
    file(s). (The same states at other Gammas, ``--pool``, are other replicas and fine.) ``origin``: the index in
    ``paths`` of each row."""
    wave = replicas["waveform"].astype(np.float64)
    gam = np.where(wave >= 0, -1.0, replicas["gamma"])  # a lab's replica is named by its waveform
    key = np.stack([replicas["outlet_width"], replicas["seed"].astype(np.float64), gam, wave], axis=1)
    uniq, counts = np.unique(key, axis=0, return_counts=True)
    if not (counts > 1).any():
        return
    dup = uniq[np.flatnonzero(counts > 1)[0]]
    files = sorted({str(paths[k]) for k in origin[(key == dup).all(axis=1)]})
    what = f"waveform {int(dup[3])}" if dup[3] >= 0 else f"Gamma {dup[2]:g}"
    raise ResultsFileError(f"{' and '.join(files)}: the replica of L = {dup[0]:g}, fill seed {int(dup[1])}, {what} "
                           f"is there twice (a file read twice, or parts with overlapping fill seeds), "
                           "so it would be counted twice")


# -- one ensemble in parts: folders of parts, and the parts merged into one file ----------------------------------
def result_paths(items) -> list:
    """The results files that ``items`` (paths of files and folders, or one of them) name, as :class:`Path`\\ s in
    the order given: a file stands for itself (one that does not exist too: its reader says so), a folder for
    every ``*.h5`` file in it in sorted name order (not recursive; hidden names, such as the ``.NAME.warpgran-work``
    copies of a run, are left out). A folder without such a file, or a file named twice (a folder and a file in
    it: its replicas would count twice), is a one-line :class:`~warpgran.errors.ConfigError`. What ``warpgran
    analyze`` and ``warpgran merge`` read."""
    from .errors import ConfigError

    items = [items] if isinstance(items, (str, os.PathLike)) else list(items)
    out, seen = [], {}
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted((c for c in p.iterdir() if c.suffix == ".h5" and not c.name.startswith(".") and c.is_file()),
                           key=lambda c: c.name)
            if not found:
                raise ConfigError(f"{p}: a folder without results files (no *.h5 in it)")
        else:
            found = [p]
        for c in found:
            key = os.path.realpath(c)
            if key in seen:
                raise ConfigError(f"{c}: given twice (also as {seen[key]}): its replicas would count twice")
            seen[key] = c
            out.append(c)
    return out


def _being_written(path) -> bool:
    """Whether a warpgran process holds the writer's lock of ``path`` (``.NAME.warpgran-lock``, :class:`SnapshotFile`):
    a run still writing it. Tested with a shared lock taken and dropped at once, the lock file left as it is."""
    import fcntl

    lock = Path(path).parent / f".{Path(path).name}.warpgran-lock"
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # closing drops a lock taken
    return False


_MERGED_POOL = POOL_GRAIN_FIELDS + _POOL_ROWS + _POOL_CONTACTS
"""The datasets of a ``pool`` group that a merge copies (every one of the schema)."""
_OFFSETS = ("grain_offset", "contact_offset", "arch_offset", "angle_offset")


def _part_info(path, f) -> dict:
    """What :func:`merge_results` checks of one part, read from the open file ``f`` (the replicas table and the rows
    of its pool, not its grain arrays); a ResultsFileError where its layout is not a results file's."""
    info = _replicas_table(path, f)
    info["path"] = path
    info["frames"] = f["arch_series/angles"].shape
    a = info["attrs"]
    info["scene"] = a.get("scene")
    info["precision"], info["dt"] = a.get("precision"), a.get("dt")
    info["lab"] = str(a["lab"]) if "lab" in a else None
    info["steps_per_period"] = _steps_per_period(path, a) if ("steps_per_period" in a or "scene" in a) else None
    info["checkpoint"] = int(f["checkpoint/pool_state"].shape[0]) if "checkpoint/pool_state" in f else 0
    info["writing"] = _being_written(path)
    info["unfinished"] = "shard" in a and not bool(a.get("complete", False))  # a sweep's shard not marked complete
    info["rejected"] = read_rejected(f)
    info["pool"] = None
    if "pool" in f:
        g = f["pool"]
        left = sorted(k[len("left_out:"):] for k in g.attrs if str(k).startswith("left_out:"))
        if left:
            raise ResultsFileError(f"{path}: a light copy (its pool lacks {', '.join(left)}): "
                                   "merge the whole files, or "
                                   "analyse the light copies together (warpgran analyze A.h5 B.h5 ...)")
        missing = sorted(set(_MERGED_POOL) - set(g))
        if missing:
            raise ResultsFileError(f"{path}: pool lacks {', '.join(missing)}")
        data = {k: g[k][()] for k in _POOL_STATE_ROWS + ("contact_grain", "contact_partner")}
        data.update({k: g[k] for k in _MERGED_POOL if k not in data})  # the large ones: checked by length, not read
        _check_pool_layout(path, "pool", data)
        info["pool"] = {"seed": data["seed"], "outlet_width": data["outlet_width"],
                        "layout": {k: (g[k].shape[1:], g[k].dtype) for k in _MERGED_POOL}}
    S = len(info["pool"]["seed"]) if info["pool"] else 0
    ps = info["replicas"]["pool_state"]
    if len(ps) and (ps.min() < 0 or ps.max() >= S):
        raise ResultsFileError(f"{path}: replicas/pool_state names rows outside the pool's {S} states")
    g = f["failures"] if "failures/replica" in f else None
    n = g["replica"].shape[0] if g is not None else 0
    info["failures"] = {}
    for col, dt, _, missing_value in FAILURE_FIELDS:
        v = g[col][()] if g is not None and col in g else np.full(n, missing_value, dtype=dt)
        if v.shape != (n,):
            raise ResultsFileError(f"{path}: failures/{col} is {v.shape}, expected ({n},)")
        info["failures"][col] = v
    r = info["failures"]["replica"]
    if n and (r.min() < -1 or r.max() >= len(ps)):
        raise ResultsFileError(f"{path}: failures/replica names rows outside the {len(ps)} replicas")
    return info


def _ensemble_scene(info):
    """The scene values a part was run with, hopper.outlet aside (a dict; text and path left out): what the parts of
    one ensemble share (:func:`merge_results`)."""
    from .errors import ConfigError
    from .scene import scene_from_text

    if info["scene"] is None:
        raise ConfigError(f"{info['path']}: no scene attribute: cannot tell which ensemble it belongs to")
    values = scene_from_text(str(info["scene"]), path=f"{info['path']}:/scene").model_dump(exclude={"text", "path"})
    values["hopper"].pop("outlet")
    return values


def _differences(a, b, prefix="") -> list:
    """Dotted keys whose values differ between the nested dicts ``a`` and ``b``."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str)
                for d in _differences(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else str(k))]
    return [] if a == b else [prefix]


def _check_one_ensemble(info, first, first_scene, owner) -> None:
    """Refuse (one-line ConfigError) a part that cannot be of one ensemble with the first (``first``, its scene values
    ``first_scene``) and the earlier parts (``owner``: (outlet_width, seed) -> the part that holds the fill)."""
    from .errors import ConfigError

    path, ref = info["path"], first["path"]
    if info is not first:
        diff = _differences(_ensemble_scene(info), first_scene)
        if diff:
            raise ConfigError(f"{path}: another scene than {ref} ({', '.join(diff[:4])}"
                              f"{', ...' if len(diff) > 4 else ''} differ): the parts of one ensemble share every "
                              "scene value but hopper.outlet")
        precision = info["precision"] or _part_precision(info)
        ref_precision = first["precision"] or _part_precision(first)
        if precision != ref_precision:
            raise ConfigError(f"{path}: run in precision {precision}, {ref} in {ref_precision}: the parts of one "
                              "ensemble run in one precision")
        for key in ("dt", "steps_per_period"):
            if info[key] is not None and first[key] is not None and info[key] != first[key]:
                raise ConfigError(f"{path}: {key} = {info[key]:g}, {ref} has {key} = {first[key]:g}: the parts of one "
                                  "ensemble share it")
        if info["lab"] != first["lab"]:
            what = "a lab of other waveforms" if info["lab"] and first["lab"] else "a lab" if info["lab"] else "no lab"
            raise ConfigError(f"{path}: {what} than {ref}: the parts of one ensemble ran the same waveforms (the "
                              "same lab file, or none)")
        if info["pool"] and first["pool"] and info["pool"]["layout"] != first["pool"]["layout"]:
            raise ConfigError(f"{path}: its pool's datasets are of other shapes or types than those of {ref}'s")
    if (info["checkpoint"] or info["writing"] or info["unfinished"]) and not info["allow_running"]:
        why = ("a warpgran process is still writing it" if info["writing"] else
               f"its checkpoint holds {info['checkpoint']} replicas still running" if info["checkpoint"] else
               "a sweep's shard not marked complete (its run was stopped or killed)")
        raise ConfigError(f"{path}: {why}: finish it (warpgran run ... --resume) first, or pass --allow-running to "
                          "merge its finished replicas only (warpgran analyze reads the running ones as censored)")
    keys = []
    if info["pool"]:
        keys += zip(info["pool"]["outlet_width"].tolist(), info["pool"]["seed"].tolist())
    keys += zip(info["rejected"]["outlet_width"].tolist(), info["rejected"]["seed"].tolist())
    twice = sorted({k for k in keys if k in owner})
    if twice:
        other = owner[twice[0]]
        seeds = ", ".join(str(s) for _, s in twice[:5]) + (", ..." if len(twice) > 5 else "")
        raise ConfigError(f"{path}: fill seed(s) {seeds} of L = {twice[0][0]:g} also in {other}: a fill seed twice "
                          "is a clogged state counted twice; the parts of one ensemble have disjoint fill seeds")
    owner.update({k: path for k in keys})


def _part_precision(info):
    """A part's precision: its ``precision`` attribute, or (a file written before it) its scene's."""
    from .scene import scene_from_text

    return scene_from_text(str(info["scene"]), path=f"{info['path']}:/scene").numerics.precision


_PART_ONLY_ATTRS = ("shard", "complete", "host", "resumed", "device_name", "cuda_visible_devices", "first_seed",
                    "replace_token")
"""Root attributes of a part that describe the part alone (a sweep's shard, its being complete, where it ran and on
which GPU, its first fill seed, its last resume, the --overwrite sweep that wrote it), not copied into a merged
file (which names the parts in ``sources``)."""

_SLAB_BYTES = 64 << 20
"""A merge copies the large datasets in slabs of at most about this many bytes."""


def _append_rows(dst, src, *, name=None, shift=None, width=None) -> int:
    """Append the rows of dataset (or array) ``src`` to the resizable dataset ``dst``, in slabs read under
    :func:`_reading` of the part ``name`` (``shift`` added to each; ``width`` columns, the rest NaN, for an angle table
    of fewer); returns the row ``dst`` had before."""
    start = dst.shape[0]
    n = src.shape[0]
    dst.resize((start + n,) + dst.shape[1:])
    row_bytes = max(1, int(np.prod(src.shape[1:], dtype=np.int64)) * src.dtype.itemsize)
    step = max(1, _SLAB_BYTES // row_bytes)
    for a in range(0, n, step):
        with _reading(name) if name is not None else contextlib.nullcontext():
            block = np.asarray(src[a:a + step])
        if shift is not None:
            block = block + shift
        if width is not None and block.shape[1] < width:
            block = np.pad(block, ((0, 0), (0, width - block.shape[1])), constant_values=np.nan)
        dst[start + a:start + a + len(block)] = block
    return start


def _merge_part(out, f, info, *, width: int) -> None:
    """Append one part (open file ``f``, checked as ``info``) to the merged work file ``out``: its pool (offsets
    shifted), rejected clogs, replicas (``pool_state`` shifted to the merged pool's rows), their angle series (replica
    rows and first frames shifted) and its failures (replica rows shifted; -1 stays)."""
    name = info["path"]
    pool0 = out["pool/seed"].shape[0] if "pool/seed" in out else 0
    if info["pool"] is not None:
        g, h = f["pool"], out["pool"]
        for k in _MERGED_POOL:
            if k in _OFFSETS:
                with _reading(name):
                    offsets = g[k][1:]
                _append_rows(h[k], offsets, shift=h[k][-1])
            else:
                _append_rows(h[k], g[k], name=name)
    rej = info["rejected"]
    if len(rej["seed"]):
        for k, _ in _REJECTED_FIELDS:
            _append_rows(out["pool_rejected"][k], rej[k])
    rep = info["replicas"]
    g = out["replicas"]
    r0 = g["gamma"].shape[0]
    for k, dt in RESULTS_FIELDS.items():
        _append_rows(g[k], (rep[k] + pool0 if k == "pool_state" else rep[k]).astype(dt))
    _append_rows(g["arch_angles"], info["arch_angles"], width=width)
    reps, starts, lengths = info["index"]
    if len(reps):
        s = out["arch_series"]
        src = f["arch_series/angles"]
        # the series' frames packed one after the other, in the order of their entries
        new_start = s["angles"].shape[0] + np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        for a, n in zip(starts, lengths):
            _append_rows(s["angles"], src[a:a + n] if n else src[0:0], name=name, width=width)
        _append_rows(s["replica"], (reps + r0).astype(np.int64))
        _append_rows(s["start"], new_start)
        _append_rows(s["length"], lengths.astype(np.int64))
    fail = info["failures"]
    if len(fail["replica"]):
        fg = out.require_group("failures")
        for col, dt, chunk, _ in FAILURE_FIELDS:
            if col not in fg:
                fg.create_dataset(col, shape=(0,), maxshape=(None,), dtype=dt, chunks=(chunk,), **CHECKSUM)
        for col, dt, _, _ in FAILURE_FIELDS:
            v = fail[col]
            if col == "replica":  # -1: a fill world of the pool, of no replica
                v = np.where(v < 0, -1, v + r0)
            _append_rows(fg[col], np.asarray(v).astype(dt))


def merge_results(paths, out, *, overwrite: bool = False, allow_running: bool = False, log=None) -> dict:
    """Write the results files ``paths`` (the parts of one ensemble, :func:`result_paths`: a sweep's shards, runs of
    disjoint fill seeds) into ONE results file ``out``: every part's pool (states appended in part order), its
    rejected clogs, its replicas (every column, the arch angles and angle series; ``pool_state`` names rows of the
    merged pool) and its failures (``replica`` remapped to the merged rows, -1 kept); root attributes the first
    part's (less those of the part alone, :data:`_PART_ONLY_ATTRS`), plus ``sources`` (the parts' paths) and
    ``merged`` (ISO time). Returns counts: ``parts``, ``states``,
    ``replicas``, ``rejected``, ``failures`` and ``left_running`` (replicas of checkpoints not merged). ``log``: a
    callable given one line as each part is copied (a paper-scale part is hundreds of MB), or None.

    Refused, before anything is written, with a one-line ConfigError (a ResultsFileError for a part that cannot be
    read) naming the part: parts that cannot be one ensemble: another scene (compared as validated values, every
    key but ``hopper.outlet``: parts of different L are a sweep over L, and comments or formatting do not count),
    another precision, dt or steps_per_period; a fill seed of one L in two parts (a state counted twice), in their
    pools or rejected clogs; a light copy (no grain arrays). A part with a ``checkpoint`` (stopped early), one that a
    run still writes (its writer's lock held) or a sweep's shard not marked ``complete`` (its worker was killed) is
    refused unless ``allow_running``, which merges its finished
    replicas only (and every clogged state of its pool; its checkpoint is left out, to be finished by ``--resume``
    and merged again): :func:`read_ensemble` is the way to analyse running replicas, as censored. ``out`` may not be
    one of the parts; an existing ``out`` is replaced only with ``overwrite``.

    The parts are opened once each (a part replaced by its writer meanwhile is read as it was when opened) and
    copied one after the other, the large datasets in slabs, into a :class:`SnapshotFile`'s work copy that becomes
    ``out`` by one rename at the end: a merge killed at any moment leaves no ``out`` (or the old one, with
    ``overwrite``), never a part of the merged file."""
    from .errors import ConfigError

    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
    out = Path(out)
    if not paths:
        raise ConfigError("merge: no parts to merge")
    for p in paths:
        if os.path.realpath(p) == os.path.realpath(out):
            raise ConfigError(f"--out {out}: is one of the parts; name another file")
    _refuse_existing(out, overwrite)
    with contextlib.ExitStack() as stack:
        files, infos, owner = [], [], {}
        for p in paths:
            f = stack.enter_context(open_results(p))
            with _reading(p):
                info = _part_info(p, f)
            info["allow_running"] = allow_running
            if not infos:
                first_scene = _ensemble_scene(info)
            _check_one_ensemble(info, infos[0] if infos else info, first_scene, owner)
            files.append(f)
            infos.append(info)
        width = max([i["arch_angles"].shape[1] for i in infos]
                    + [i["frames"][1] for i in infos if len(i["frames"]) == 2])
        template = next((f for f, i in zip(files, infos) if i["pool"] is not None), None)
        snap = SnapshotFile(out, mode="new", interval=0.0)
        counts = dict(parts=len(paths), states=0, replicas=0, rejected=0, failures=0, left_running=0)
        try:
            o = snap.file
            put_attrs(o, {k: v for k, v in infos[0]["attrs"].items() if k not in _PART_ONLY_ATTRS})
            put_attrs(o, {"sources": [str(p) for p in paths], "format_version": FORMAT_VERSION,
                          "merged": datetime.datetime.now().isoformat(timespec="seconds")})
            _create_replica_groups(o, width)
            if template is not None:
                g, h = template["pool"], o.create_group("pool")
                put_attrs(h, read_attrs(g))
                for k in _MERGED_POOL:
                    ds = g[k]
                    opts = {"compression": ds.compression, "compression_opts": ds.compression_opts,
                            "shuffle": ds.shuffle} if ds.compression else {}
                    h.create_dataset(k, shape=(1 if k in _OFFSETS else 0,) + ds.shape[1:],
                                     maxshape=(None,) + ds.shape[1:],
                                     dtype=ds.dtype, chunks=ds.chunks, **opts, **CHECKSUM)
            if any(len(i["rejected"]["seed"]) for i in infos) or template is not None:
                rg = o.create_group("pool_rejected")
                for name, dt in _REJECTED_FIELDS:
                    rg.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,), **CHECKSUM)
            for k, (f, info) in enumerate(zip(files, infos)):
                n = len(info["replicas"]["gamma"])
                if log is not None:
                    log(f"part {k + 1}/{len(paths)} {paths[k]}: {n} replicas, "
                        f"{len(info['pool']['seed']) if info['pool'] else 0} clogged states")
                _merge_part(o, f, info, width=width)
                counts["states"] += len(info["pool"]["seed"]) if info["pool"] else 0
                counts["replicas"] += n
                counts["rejected"] += len(info["rejected"]["seed"])
                counts["failures"] += len(info["failures"]["replica"])
                counts["left_running"] += info["checkpoint"]
            # said in the file: those still running are the longest so far, and an analysis of the merge alone is
            # biased toward short times (warpgran analyze notes it; the parts read as censored rows)
            put_attrs(o, {"left_running": counts["left_running"]})
            snap.changed()
        except BaseException:
            snap.close(commit=False)
            raise
        snap.close(commit=True)
    return counts


# -- a light copy: a results file without its large arrays ------------------------------------------------------
def write_light_copy(src, dst) -> None:
    """The results file ``src`` copied to ``dst`` without its large arrays, to bring a run's results back from a
    machine (``tools/paper_run.py wait``): every attribute, every dataset outside ``pool`` and ``checkpoint``
    whatever its size (the replicas, their angle series, the failures and rejected clogs: what every analysis
    reads), and of ``pool`` and ``checkpoint`` only the rows per state (``_POOL_STATE_ROWS`` and the checkpoint's
    ``_CHECKPOINT_ROWS``), not the grain and contact arrays (about 330 kB per paper-scene state); a dataset left
    out is named in its group's attribute ``left_out:NAME`` (its shape and dtype). The copy is written as the
    results writer writes (chunks with Fletcher-32 checksums, so a copy damaged in transfer fails to read instead
    of giving wrong numbers) under a temporary name beside ``dst``, synced and renamed over it: a kill at any
    moment leaves the old ``dst`` or the whole copy. It reads with :func:`read_results`, :func:`read_ensemble`
    (the running replicas included) and :func:`read_pool_rows`; :func:`read_pool` refuses it (the states are not
    whole)."""
    import h5py

    from .errors import ConfigError

    dst = Path(dst)
    if dst.exists() and os.path.samefile(src, dst):
        raise ConfigError(f"{dst}: is the results file itself; write the light copy to another file")
    rows = set(_POOL_STATE_ROWS) | set(_CHECKPOINT_ROWS)
    tmp = dst.with_name(f".{dst.name}.warpgran-tmp")
    try:
        with open_results(src) as fi, h5py.File(tmp, "w", libver=("v110", "latest")) as fo:
            put_attrs(fo, read_attrs(fi))

            def visit(name, obj):
                top, _, leaf = name.partition("/")
                if isinstance(obj, h5py.Group):
                    put_attrs(fo.require_group(name), read_attrs(obj))
                elif top not in ("pool", "checkpoint") or leaf in rows:
                    data = obj[()]
                    chunked = np.ndim(data) > 0 and np.size(data) > 0
                    fo.create_dataset(name, data=data, **({"chunks": True, **CHECKSUM} if chunked else {}))
                    put_attrs(fo[name], read_attrs(obj))
                else:
                    put_attrs(fo.require_group(os.path.dirname(name) or "/"),
                              {f"left_out:{os.path.basename(name)}": f"{obj.shape} {obj.dtype}"})

            fi.visititems(visit)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    _fsync_dir(dst.parent)
