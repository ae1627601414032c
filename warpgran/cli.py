"""Command line: ``warpgran run`` (the clog-unclog protocol of a scene; the README's main job), ``warpgran
sweep`` (the same over Gamma x L; with ``--workers`` or ``--scheduler`` in shards on Dask workers,
:mod:`warpgran.sweep`), ``warpgran analyze`` (the paper's figures and numbers from results files or folders of
parts), ``warpgran merge`` (parts into one file), ``warpgran check`` (a scene's critical time step), ``warpgran
render`` and ``warpgran settle`` (a batched fill and settle of small hoppers), ``warpgran lab`` (every state of a
pool under every waveform of a lab file, docs/lab.md; ``warpgran analyze`` ranks them).

Run ``warpgran --help`` or ``warpgran run --help``.

**Errors.** Every error a user can cause (a bad argument, scene, device or file) is one line on stderr naming
the argument or key, the value and what is allowed, with exit status 2; a run that cannot go on for a reason
of its input (:class:`~warpgran.errors.RunError`) is one line with status 1. Tracebacks are shown only with
``--debug`` (or ``WARPGRAN_DEBUG=1``), except for an internal error, which is a bug: its traceback is shown,
followed by a line that says so (status 1).

**Output is never destroyed.** Every check that can fail runs before any output is touched; an existing
output is replaced only with ``--overwrite`` (``run`` and ``sweep`` also continue one with ``--resume``);
results files are written as whole snapshots (:class:`warpgran.io.SnapshotFile`), so a kill at any moment
leaves no file or a readable one. SIGINT (Ctrl-C) and SIGTERM stop ``run`` and ``sweep`` at the next check,
save the running replicas as a checkpoint, print one line and exit with 130 and 143; a second signal stops
at once (the last snapshot stands). Exit statuses: 0 done, 1 a run error or a bug, 2 a usage error, 130 / 143
interrupted.
"""

import argparse
import dataclasses
import math
import os
import signal
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from . import _check
from .errors import ConfigError, RunError
from .precision import DEFAULT_PRECISION, PRECISIONS
from .runtime import cuda_driver_loads, init_warp

__all__ = ["main"]


def _number(text, kind, test, allowed):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a number; must be {allowed}") from None
    if not test(value):
        raise argparse.ArgumentTypeError(f"{text}: must be {allowed}")
    return value


def _positive_int(text):
    return _number(text, int, lambda v: v >= 1, "an integer >= 1")


def _batches(text):
    return _number(text, int, lambda v: v >= 2, "an integer >= 2 (a standard error needs a spread over two)")


SEED_MAX = 2**62
"""Largest first seed: the files store seeds as int64, and a run counts seeds up from the first (fill seeds,
world k's seed + k), so seeds at 2^63 would all be stored as 2^63 - 1 and be mixed up."""


def _seed(text):
    return _number(text, int, lambda v: 0 <= v <= SEED_MAX, f"an integer 0 .. 2^62 = {SEED_MAX} (a seed of numpy's "
                   "generator; files store seeds as int64)")


def _row(text):
    return _number(text, int, lambda v: v >= 0, "an integer >= 0 (a row of the file's replicas)")


def _positive_float(text):
    return _number(text, float, lambda v: math.isfinite(v) and v > 0.0, "a finite number > 0")


def _whole_periods(text):
    return _number(text, float, lambda v: math.isfinite(v) and v > 0.0 and v.is_integer(),
                   "a whole number of periods > 0 (the unclogging is looked at once per period)")


def _nonnegative_float(text):
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0.0, "a finite number >= 0")


class _Parser(argparse.ArgumentParser):
    """argparse whose errors are a :class:`ConfigError` (one line, exit 2 from :func:`main`) instead of a usage
    block and SystemExit."""

    def error(self, message):
        raise ConfigError(f"{message} (see {self.prog} --help)")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    from . import __version__

    try:
        warp = version("warp-lang")
    except PackageNotFoundError:
        warp = "not installed"
    return f"warpgran {__version__} (warp-lang {warp})"


def _parser():
    ap = _Parser(prog="warpgran", description="Batched quasi-2D granular dynamics on NVIDIA Warp.")
    ap.add_argument("--version", action="version", version=_version())
    debug = argparse.ArgumentParser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of every error (also WARPGRAN_DEBUG=1)")
    ap.add_argument("--debug", action="store_true", help="show the traceback of every error (also WARPGRAN_DEBUG=1)")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    overwrite = argparse.ArgumentParser(add_help=False)
    overwrite.add_argument("--overwrite", action="store_true",
                           help="replace an existing output (without it, an existing output is refused)")
    s = sub.add_parser(
        "settle", parents=[debug, overwrite],
        help="fill hoppers with random grains and let them settle (outlet closed)",
        description="Fill WORLDS hoppers (one seed each) with bidisperse grains on a loose lattice, let them "
                    "settle under gravity with the outlet closed until the kinetic energy per grain is below "
                    "--ke-per-grain (or --max-time), and write the result to an HDF5 file.")
    s.add_argument("--worlds", type=_positive_int, default=4, help="number of hopper replicas (default 4)")
    s.add_argument("--grains", type=_positive_int, default=200, help="grains per hopper (default 200)")
    s.add_argument("--width", type=_positive_float, default=12.0,
                   help=f"hopper width W in d1, at most {SETTLE_WIDTH_MAX:g} (default 12)")
    s.add_argument("--outlet", type=_positive_float, default=4.2,
                   help="outlet width L in d1, with L + 2 wall diameters (of 1) < W (default 4.2)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of world 0; world k uses seed + k (default 0)")
    s.add_argument("--device", default="cpu", help="Warp device: cpu or cuda[:N] (default cpu)")
    s.add_argument("--precision", choices=PRECISIONS, default=DEFAULT_PRECISION,
                   help=f"real type: float32, float64, or mixed (float64 positions, float32 the rest; default "
                        f"{DEFAULT_PRECISION})")
    s.add_argument("--dt", type=_positive_float, default=1e-4, help="time step in sqrt(d1/g) (default 1e-4)")
    s.add_argument("--ke-per-grain", type=_positive_float, default=1e-4,
                   help="stop when every world's kinetic energy per grain is below this (default 1e-4)")
    s.add_argument("--max-time", type=_positive_float, default=40.0,
                   help="time limit in sqrt(d1/g) (default 40); the energy is looked at every 0.5, or every "
                        "--max-time if that is shorter, and the run ends at the first look at or past it")
    s.add_argument("--out", default="settle.h5", help="HDF5 output file (default settle.h5)")
    for name in ("run", "sweep", "lab"):
        sweep, lab = name == "sweep", name == "lab"
        r = sub.add_parser(
            name, parents=[debug, overwrite],
            help=("the protocol over Gamma x outlet width L, one clogged-state pool per L" if sweep else
                  "every clogged state of a pool under every waveform of a lab file (docs/lab.md)" if lab else
                  "the clog-unclog protocol for a batch of replicas of a scene"),
            description=(
                "Vibrate every clogged state of --pool (or its first --replicas) under every waveform of "
                "--waveforms (a lab file: sine, trapezoid, pulse, ramp, two_frequency, noise; docs/lab.md) until "
                "it unclogs or the lab's (else the scene's) t_max_periods passes, --slots worlds at a time with "
                "recycling; each replica's row has the walls' cost (work on the grains, RMS and peak "
                "acceleration, peak velocity) up to its end. Appended to --out as they come, checkpoints and "
                "--resume as for run; warpgran analyze LAB.h5 ranks the waveforms." if lab else

                "Make a pool of REPLICAS clogged states of SCENE (fill seeds --seed, --seed + 1, ...; rejected "
                "clogs are skipped and listed), then vibrate every state at every --gamma until it unclogs or "
                "the scene's t_max_periods passes (censored), --slots worlds at a time: a finished slot takes "
                "the next replica, so the batch stays full. The pool, every finished replica and, with "
                "--record-angles, the arch angles once per period are appended to --out as they come "
                "(schema: docs/results.md), so a killed run keeps what finished. Progress (replicas done, "
                "censored, rate, ETA) on stderr."
                + (" sweep repeats this for each --outlet L (a pool per L, reused for every Gamma)." if sweep else
                   " With --pool, the clogged states come from an earlier results file instead.")))
        r.add_argument("scene", help="scene file (scenes/*.toml)")
        r.add_argument("--device", default="cpu", help="Warp device: cpu or cuda[:N] (default cpu)")
        if lab:
            r.add_argument("--pool", required=True, help="the clogged states: this results file's pool group")
            r.add_argument("--waveforms", required=True, metavar="LAB.toml", help="the lab file (docs/lab.md)")
            r.add_argument("--replicas", type=_positive_int, default=None,
                           help="the first this many states of --pool (default all of the scene's L)")
        else:
            size = r.add_mutually_exclusive_group()
            size.add_argument("--replicas", type=_positive_int, default=None,
                              help="accepted clogged states in the pool, each vibrated at every Gamma (default 4)")
            size.add_argument("--fill-seeds", type=_positive_int, default=None,
                              help="instead of --replicas: fill exactly this many hoppers (seeds --seed ...) and keep "
                                   "every accepted clog (the paper's way; with --fill-seeds <= --slots the pool is "
                                   "one batch)")
            r.add_argument("--gamma", type=_positive_float, nargs="+",
                           help="vibration strengths (default: the scene's)")
        if sweep:
            r.add_argument("--outlet", type=_positive_float, nargs="+",
                           help="outlet widths L in d1 (default: the scene's)")
        elif not lab:
            r.add_argument("--pool", help="take the clogged states from this results file (its pool group)")
        if not lab:
            r.add_argument("--seed", type=_seed, default=1, help="fill seed of the first pool state (default 1)")
        r.add_argument("--slots", type=_positive_int, default=64,
                       help="worlds per batch (default 64)" if lab else
                            "worlds per batch, for the pool and for the vibration (default 64)")
        r.add_argument("--record-angles", action="store_true",
                       help="record the arch's opening angles once per vibration period (for TAMSD)")
        if not lab:
            r.add_argument("--check-steps", type=_positive_int, default=1000,
                           help="steps between the host's looks at the worlds while making the pool (default 1000); "
                                "the vibration is looked at once per period")
        r.add_argument("--t-max", type=_whole_periods,
                       help="censoring time in periods (default: " + ("the lab file's, else " if lab else "")
                            + "the scene's)")
        r.add_argument("--precision", choices=PRECISIONS,
                       help="real type of the run (default: the scene's numerics.precision; the one used is stored "
                            "in the results file's precision attribute)")
        r.add_argument("--out", default="results.h5", help="HDF5 results file (default results.h5)")
        r.add_argument("--time-limit", type=_nonnegative_float, default=None,
                       help="stop cleanly after this many seconds (between pool batches, or at a vibration check, "
                            "saving the running replicas); --resume continues")
        r.add_argument("--commit-every", type=_nonnegative_float, default=5.0, metavar="SECONDS",
                       help="write the finished replicas into --out at most this often (default 5; 0: after each): "
                            "a kill loses at most the replicas finished since (--resume redoes them, bitwise); "
                            "clogged states and checkpoints are written at once")
        r.add_argument("--resume", action="store_true",
                       help=("continue --out if it exists (same scene, precision and lab file; a lab killed at any "
                             "moment, even by SIGKILL, is continued so): keep its finished replicas, continue the "
                             "checkpointed ones bitwise and run the missing ones") if lab else
                            ("continue --out if it exists (same scene and precision; a run killed at any moment, "
                             "even by SIGKILL, is continued so): keep its pool and finished replicas, make "
                             "the missing states and run the missing replicas"))
        if sweep:
            r.add_argument("--workers", type=_positive_int, nargs="?", const=0, default=None, metavar="N",
                           help="run the sweep in shards on a local Dask cluster of N single-threaded worker "
                                "processes (N omitted: one per CPU core, or with --device cuda one per visible GPU; "
                                "more workers than GPUs share them); --out is then a folder of parts, one per "
                                "shard (docs/scaling.md)")
            r.add_argument("--scheduler", metavar="ADDRESS",
                           help="run the shards on the workers of the Dask scheduler at ADDRESS (tcp://host:port, "
                                "or a scheduler file), e.g. started by dask-jobqueue's SLURMCluster")
            r.add_argument("--shard-seeds", type=_positive_int, default=None, metavar="K",
                           help="fill seeds per shard (default: --slots on CUDA, so a shard's batch is full; 4 on "
                                "the CPU, small shards to balance the workers)")
    c = sub.add_parser(
        "check", parents=[debug], help="validate a scene and estimate its critical time step",
        description="Load and validate SCENE, estimate the critical time step of its contacts (warpgran.timestep: "
                    "the worst grain's deepest impact at the largest speed the scene can produce, with its other "
                    "contacts under the heaviest static load), and print it beside the scene's dt with what the "
                    "stability map measured (docs/accuracy.md). Exit status 0 when dt is safe (at most "
                    "--safe-fraction of the estimate: every case of the map keeps its energy within 1 % there), "
                    "1 when it is not, 2 for an invalid scene.")
    c.add_argument("scene", help="scene file (scenes/*.toml)")
    c.add_argument("--safe-fraction", type=_positive_float, default=None,
                   help="the largest dt / estimate called safe (default: the stability map's strict boundary, "
                        "warpgran.timestep.STRICT_FACTOR)")
    v = sub.add_parser(
        "render", parents=[debug, overwrite],
        help="offscreen snapshots, a time-lapse GIF and ParaView files of a replica",
        description="Draw replica --replica of RESULTS.h5 (its row in the replicas group): its clogged state at "
                    "the start of vibration, or at the --frame times (periods; several frames go side by side), "
                    "into --out (PNG), and with --gif a time-lapse of --frames frames from the start of "
                    "vibration to its collapse (or censoring). Frames after the start are recomputed from the "
                    "replica's clogged state in the file's pool (bitwise the original run on the same kind of "
                    "device and precision). --vtp DIR also writes the frames as .vtp files and a .pvd index for "
                    "ParaView. Rendering is offscreen (EGL, else OSMesa): no display needed.")
    v.add_argument("results", help="HDF5 results file with a pool (warpgran run / sweep)")
    v.add_argument("--replica", type=_row, default=0, help="row of the replica in replicas/ (default 0)")
    v.add_argument("--frame", type=_nonnegative_float, nargs="+", default=[0.0],
                   help="times in periods since the start of vibration (default 0: the clogged state)")
    v.add_argument("--out", default="snapshot.png",
                   help="image file, by its suffix PNG, JPEG, BMP or TIFF (default snapshot.png)")
    v.add_argument("--gif", help="also write a time-lapse GIF here (.gif, or .mp4 with the imageio-ffmpeg package)")
    v.add_argument("--frames", type=_positive_int, default=20, help="frames of the GIF (default 20)")
    v.add_argument("--vtp", help="also export the frames (or the GIF's frames) as VTK PolyData into this folder")
    v.add_argument("--color-by", choices=["species", "speed", "force"], default="species",
                   help="grain colours: species, speed or contact-force magnitude (default species)")
    v.add_argument("--size", default="1920x1080", help="PNG size WIDTHxHEIGHT in pixels (default 1920x1080)")
    v.add_argument("--gif-size", default="640x480", help="GIF size (default 640x480)")
    v.add_argument("--force-chains", action="store_true", help="draw force chains")
    v.add_argument("--angles", action="store_true", help="label the arch's opening angles")
    v.add_argument("--device", default="cpu", help="Warp device for recomputed frames (default cpu)")
    a = sub.add_parser(
        "analyze", parents=[debug, overwrite], help="the paper's figures and numbers from a results file",
        description="Read RESULTS.h5 (schema: docs/results.md) and write into --out the unclogging-time CCDF "
                    "and PDF per (Gamma, L), and for arches with angle series the TAMSD, <delta^2> against T, "
                    "phi(xi) and EB against Delta/T beside a CTRW of the same alpha and T, and the ensemble MSD "
                    "(PNG), plus summary.json and summary.txt. Several files (one ensemble made in parts with "
                    "disjoint fill seeds) are analysed as one; replicas a run left running at its --time-limit "
                    "count as right-censored at the periods they had run.")
    a.add_argument("results", nargs="+", help="HDF5 results file(s)")
    a.add_argument("--out", default="analysis", help="output folder (default ./analysis)")
    a.add_argument("--margin", type=_positive_int, default=100,
                   help="periods between the end of a TAMSD window and the arch's unclogging (default 100)")
    a.add_argument("--lags", type=_positive_int, nargs="+", default=(),
                   help="lags Delta (periods) at which <delta^2>(T) is reported in summary.json (tamsd_at_lags)")
    a.add_argument("--msd-range", type=_positive_int, nargs=2, default=(1500, 50000), metavar=("FIRST", "LAST"),
                   help="periods of the fit of the MSD exponent (default the paper's 1500 50000)")
    a.add_argument("--waiting-times", action="store_true",
                   help="also measure the waits between each arch's reconfigurations directly (change points of "
                        "its angle series; their Kaplan-Meier survival, the Pareto tail alpha beside alpha_TAMSD "
                        "and alpha_MSD, the EB of the event counts; docs/statistics.md; needs ruptures)")
    a.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                   help="processes for --waiting-times' change points (default one per CPU core; the same "
                        "result with any number)")
    a.add_argument("--reference-batches", type=_batches, default=8,
                   help="twins of every arch simulated for the CTRW reference EB beside the data, built like the "
                        "data (default 8, at least 2: its standard error is the spread over them)")
    m = sub.add_parser(
        "merge", parents=[debug, overwrite], help="write the parts of one ensemble (results files) into one file",
        description="Write the results files PART.h5 ... (the parts of one ensemble: a sweep's shards, runs of "
                    "disjoint fill seeds; a folder stands for every *.h5 in it, in name order) into one results "
                    "file --out: every part's pool, rejected clogs, replicas, angle series and failures, the rows "
                    "that name a pool state or a replica remapped (docs/results.md, 'An ensemble in parts'). Parts "
                    "of another scene (hopper.outlet aside: a sweep over L is one ensemble), precision, dt or steps "
                    "per period, and a fill seed in two parts, are refused before anything is written; --out "
                    "appears whole at the end, or not at all. warpgran analyze reads the parts as they are.")
    m.add_argument("parts", nargs="+", metavar="PART", help="results files or folders of them")
    m.add_argument("--out", required=True, help="the merged HDF5 results file")
    m.add_argument("--allow-running", action="store_true",
                   help="merge parts whose run has not finished (a checkpoint of running replicas, a run still "
                        "writing, a sweep's shard not marked complete): their finished replicas only (warpgran "
                        "analyze counts the running ones as censored)")
    return ap


# -- checks made before any output is touched ------------------------------------------------------------------
def _check_device(device: str) -> str:
    """``device`` if Warp can run on it here (cpu, cuda, cuda:N), else a ConfigError saying what is."""
    name = str(device).strip()
    if name == "cpu":
        return name
    if name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit()):
        if not cuda_driver_loads():
            raise ConfigError(f"--device {device}: no CUDA driver on this machine (use --device cpu)")
        wp = init_warp()
        if not wp.is_cuda_available():
            raise ConfigError(f"--device {device}: no CUDA device on this machine (use --device cpu)")
        n = wp.get_cuda_device_count()
        if name != "cuda" and int(name[5:]) >= n:
            raise ConfigError(f"--device {device}: this machine has CUDA devices cuda:0 .. cuda:{n - 1}")
        return name
    raise ConfigError(f"--device {device!r}: must be cpu, cuda or cuda:N")


def _check_output(path, *, overwrite: bool, resume: bool | None = None, what: str = "--out") -> Path:
    """A file ``path`` that may be written: its folder exists and is writable, it is not a folder, and an existing
    file is only replaced with ``overwrite`` (or continued with ``resume``; None where the command cannot)."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise ConfigError(f"{what} {path}: is a folder; name a file")
    if not folder.is_dir():
        raise ConfigError(f"{what} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {path}: the folder {folder} is not writable")
    if p.exists() and not (overwrite or resume):
        raise ConfigError(f"{what} {path}: the file exists; pass --overwrite to replace it"
                          + (" or --resume to continue it" if resume is not None else ""))
    return p


def _check_folder(path, *, overwrite: bool, what: str = "--out") -> Path:
    """An output folder: created if absent; an existing one that holds files is only written into with
    ``overwrite``."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {path}: is a file; name a folder")
    if p.is_dir() and any(p.iterdir()) and not overwrite:
        raise ConfigError(f"{what} {path}: the folder holds files; pass --overwrite to write over them")
    if not p.exists() and not (p.parent if str(p.parent) else Path(".")).is_dir():
        raise ConfigError(f"{what} {path}: the folder {p.parent} does not exist")
    return p


def _check_dt(scene) -> None:
    """Refuse a time step above the scene's critical step estimate (beyond the linear limit of its worst contact:
    most cases of the stability map blow up there); one above the safe fraction of it runs with a warning
    (:func:`warpgran.timestep.check_time_step`)."""
    from .timestep import STRICT_FACTOR, critical_time_step

    crit = critical_time_step(scene)
    dt = scene.numerics.dt
    if dt > crit.dt_crit:
        raise ConfigError(f"numerics.dt = {dt:g}: above the critical time step {crit.dt_crit:.3g} of the scene "
                          f"({crit.pair} hit at {crit.v_max:.3g}), so the run would be unstable; use numerics.dt "
                          f"<= {STRICT_FACTOR * crit.dt_crit:.3g} (warpgran check {scene.path})")


# -- signals ---------------------------------------------------------------------------------------------------
class _Interrupted(BaseException):
    """A signal that stops the command at once (exit status 128 + signum)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_interrupted(signum, frame):
    raise _Interrupted(signum)


def _stop_if_swallowed(name, old_hook):
    """A ``sys.unraisablehook`` for :func:`main`: a signal's exception (:class:`_Interrupted`, KeyboardInterrupt)
    raised inside a finalizer or a weakref callback, where Python prints it as "Exception ignored" and goes on (a lab
    went on past its second signal, a traceback on stderr), stops the command at once instead, with its one line
    (``name()``: the command's name) and exit status 128 + signum; the results file is left as a kill leaves it (the
    last snapshot stands). Any other unraisable exception goes to ``old_hook``."""
    def hook(unraisable):
        e = unraisable.exc_value
        if isinstance(e, (_Interrupted, KeyboardInterrupt)):
            signum = e.signum if isinstance(e, _Interrupted) else signal.SIGINT
            os.write(2, f"{name()}: interrupted ({signal.Signals(signum).name})\n".encode())
            os._exit(128 + signum)
        old_hook(unraisable)

    return hook


class _GracefulStop:
    """SIGINT and SIGTERM, while active, ask the run to stop at its next check (``signum`` set); a second signal
    stops it at once (:class:`_Interrupted`). Outside the main thread signals cannot be caught: nothing changes."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum = None
        self._old = {}

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise _Interrupted(signum)
        self.signum = signum

    def __enter__(self):
        try:
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        except ValueError:  # not the main thread
            self._old = {}
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


# -- commands --------------------------------------------------------------------------------------------------
SETTLE_WIDTH_MAX = 1000.0
"""Widest ``warpgran settle`` hopper (d1): the box is about as tall as wide (walls at 45 degrees), so its wall
particles and neighbour cells grow as W^2; the paper's is 20 wide."""


def settle(args) -> int:
    """``warpgran settle``."""
    if not args.width <= SETTLE_WIDTH_MAX:
        raise ConfigError(f"--width {args.width:g}: allowed range is (0, {SETTLE_WIDTH_MAX:g}] d1 (a settle box is "
                          "about as tall as wide)")
    _check_device(args.device)
    _check_output(args.out, overwrite=args.overwrite)
    init_warp()
    from . import hopper as hp
    from .io import SettleWriter
    from .model import ModelBuilder
    from .runloop import KineticEnergy, Progress, RunLoop
    from .simulate import Simulator

    try:
        geom = hp.HopperGeometry(width=args.width, outlet=args.outlet)
    except ValueError as e:
        raise ConfigError(f"--width {args.width:g} --outlet {args.outlet:g}: {e}") from None
    b = ModelBuilder(materials=hp.paper_materials(), world_count=args.worlds)
    top = 0.0
    for w in range(args.worlds):
        pos, rad = hp.lattice_fill(geom, args.grains, np.random.default_rng(args.seed + w))
        b.add_grains(world=w, positions=pos, radii=rad, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=True, moving=False)
        top = max(top, float(pos[:, 1].max()))
    # the stiffest contact of a settle: a small grain landing on the floor after falling from the top of the fill
    from .materials import paper_wall_contact
    from .timestep import STRICT_FACTOR, contact_step

    wall = paper_wall_contact()
    dt_crit = contact_step(wall.kn, wall.gamma_n, 1.0, 0.5, math.sqrt(2.0 * max(top, 1.0)))[0]
    if args.dt > dt_crit:
        raise ConfigError(f"--dt {args.dt:g}: above the critical time step {dt_crit:.3g} of a grain landing from the "
                          f"top of the fill (height {top:.3g}); use --dt <= {STRICT_FACTOR * dt_crit:.3g}")
    hp.add_side_planes(b, geom)
    model = b.finalize(args.device, precision=args.precision, domain=(0.0, -2.0, geom.width, top + 2.0))
    sim = Simulator(model, dt=args.dt, skin=0.2, neighbor_capacity=40)
    world = model.grain_world_np
    # a look every 0.5 time units, or every --max-time if that is shorter (the run ends at the first look at or
    # past --max-time: with looks of 0.5, --max-time 0.01 ran to t = 0.5)
    look = max(2, int(round(min(0.5, args.max_time) / args.dt / 2)) * 2)
    # what it does and how far it is on stderr, as run, sweep and lab say theirs; the result table on stdout
    print(f"settling {args.worlds} hoppers x {args.grains} grains (W = {geom.width}, L = {geom.outlet}) on "
          f"{model.device} in {args.precision}, dt = {args.dt}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()

    def finished(t, ke):  # every world below the threshold, or out of time
        return float(ke.max()) / args.grains < args.ke_per_grain or t >= args.max_time

    def status(loop):
        worst = float(energy.energy.max()) / args.grains
        # a log line when the worst world's energy falls by a decade
        return ((math.floor(math.log10(worst)) if math.isfinite(worst) and worst > 0 else None,), None, None,
                f"t = {sim.time:6.1f}  max KE/grain = {worst:.2e}  "
                f"({model.grain_count * sim.steps / max(bar.elapsed(), 1e-9):.2e} grain-steps/s)")

    with SettleWriter(args.out, model=model, dt=args.dt, overwrite=args.overwrite) as out:
        # the loop of every run (warpgran.runloop): the kinetic energy (translation and rotation, as the protocol's
        # settle counts it) recorded at each look until the worlds have settled
        energy = KineticEnergy(sim, look, on_record=out.append, until=finished)
        bar = Progress("stderr", "settle", status, look, t0=t0)
        RunLoop(sim, [energy, bar]).run()
        ke = energy.energy
        x = sim.state.x.numpy().astype(np.float64)
        out.finish(x)
    y_top = np.array([x[world == w, 1].max() for w in range(args.worlds)])
    settled = ke / args.grains < args.ke_per_grain
    print("\n world  grains  KE/grain   top (d1)  settled")
    for w in range(args.worlds):
        print(f" {w:5d}  {args.grains:6d}  {ke[w] / args.grains:.2e}  {y_top[w]:8.2f}  {'yes' if settled[w] else 'no'}")
    print(f"\nwrote {args.out}: {sim.steps} steps, {time.perf_counter() - t0:.1f} s wall")
    return 0 if settled.all() else 1


def analyze(args) -> int:
    """``warpgran analyze``."""
    from .analyze import analyze as run
    from .errors import ResultsFileError
    from .io import lab_waveforms, read_ensemble, result_paths

    if args.msd_range[0] >= args.msd_range[1]:
        raise ConfigError(f"--msd-range {args.msd_range[0]} {args.msd_range[1]}: FIRST must be below LAST")
    if args.waiting_times:
        try:
            import ruptures  # noqa: F401  (the change points of warpgran.waiting_times)
        except ImportError:
            raise ConfigError('--waiting-times needs the ruptures library: pip install -e ".[analysis]"') from None
    paths = result_paths(args.results)  # a folder: every *.h5 in it, in name order
    out = _check_folder(args.out, overwrite=args.overwrite)
    results = read_ensemble(paths)  # every file readable and of the results layout, or one line
    if len(results["replicas"]["gamma"]) == 0:
        raise ResultsFileError(f"{', '.join(map(str, paths))}: no replicas yet (nothing to analyse)")
    waveforms = lab_waveforms(results["attrs"])
    if waveforms is not None:  # a lab's results (warpgran lab): the waveforms ranked
        return _analyze_lab(results, waveforms, out)
    res = run(paths, out, margin=args.margin, reference_batches=args.reference_batches, results=results,
              lags=args.lags, msd_range=tuple(args.msd_range), waiting_times=args.waiting_times,
              log=lambda line: print(f" analyze: {line}", file=sys.stderr, flush=True),
              workers=args.workers)  # None: one per core (this entry point guards its main)
    print(res["table"], end="")
    if args.waiting_times:
        for line in _waiting_time_lines(res["summary"]["groups"]):
            print(line)
    print(f"wrote {len(res['summary']['figures'])} figures, summary.json and summary.txt to {args.out}")
    return 0


def _waiting_time_lines(groups) -> list[str]:
    """One line per (Gamma, L, N_phi) of the directly measured waits (summary.json's ``waiting_times``)."""
    def num(v, spec=".3g"):
        return "-" if v is None else format(v, spec)

    lines = []
    for g in groups:
        for n_phi, a in g.get("arches", {}).items():
            w = a.get("waiting_times")
            if not w:
                continue
            lo, hi = w["alpha_wait_ci"]
            lines.append(f"Gamma = {g['gamma']:g}  L = {g['outlet_width']:g}  N_phi = {n_phi}: {w['waits']} waits "
                         f"({w['censored']} censored) in {w['series_used']} of {w['series']} arches; alpha_wait = "
                         f"{num(w['alpha_wait'])} [{num(lo)}, {num(hi)}] above {w['t_min']:g} periods (alpha_TAMSD "
                         f"{num(a.get('alpha_tamsd'))}, alpha_MSD {num(a.get('alpha_msd'))}); jitter / jump "
                         f"{num(w['jitter_over_jump'])}" + (f"; {w['note']}" if w.get("note") else ""))
    return lines


def _analyze_lab(results, waveforms, out) -> int:
    """``warpgran analyze`` of a lab's results (:func:`warpgran.lab_analysis.analyze_lab`): the waveforms ranked
    by median and restricted mean unclogging time and by the probability of unclogging within a budget of wall
    work, paired tests on the same states, the efficiency frontier and the median against the acceleration."""
    from .lab_analysis import analyze_lab

    # failed replicas are censored at their last sound look (replicas/healthy_until), or left out where an older
    # file lacks it (warpgran.lab_analysis; the failures group says when and why each stopped)
    res = analyze_lab(results["replicas"], waveforms, out_dir=out)
    print(res["text"], end="" if res["text"].endswith("\n") else "\n")
    for w in res["waveforms"]:
        if w["n_failed"] or w["n_failed_left_out"]:
            print(f"waveform {w['name']}: {w['n_failed']} replicas FAILED (numerically unstable, see the failures "
                  f"group), censored at their last sound look" + (f"; {w['n_failed_left_out']} more left out (no "
                  "follow-up recorded)" if w["n_failed_left_out"] else ""))
    print(f"wrote {len(res['figures'])} figures, lab.json and lab.txt to {out}")
    return 0


def merge(args) -> int:
    """``warpgran merge``."""
    from .io import merge_results, read_results, replica_summary, result_paths

    paths = result_paths(args.parts)
    out = _check_output(args.out, overwrite=args.overwrite)
    t0 = time.perf_counter()
    n = merge_results(paths, out, overwrite=args.overwrite, allow_running=args.allow_running,
                      log=lambda line: print(f" merge: {line}", file=sys.stderr, flush=True))
    for line in _file_summary(replica_summary(read_results(out)["replicas"])):
        print(line)
    left = f"; {n['left_running']} running replicas left in their parts' checkpoints" if n["left_running"] else ""
    print(f"wrote {out}: {n['replicas']} replicas, {n['states']} clogged states, {n['rejected']} rejected clogs and "
          f"{n['failures']} failures of {n['parts']} parts{left} ({time.perf_counter() - t0:.1f} s)")
    return 0


def _check_batch_size(scene, slots: int) -> None:
    """Refuse a batch whose arrays could not be indexed (or allocated): slots x grains.candidates grains, each with
    numerics.neighbor_capacity neighbour slots, before any output is touched."""
    grains = int(slots) * scene.grains.candidates
    entries = grains * scene.numerics.neighbor_capacity
    # Warp indexes arrays with 32-bit integers (_check.INT32_MAX)
    if grains > _check.INT32_MAX or entries > _check.INT32_MAX:
        raise ConfigError(f"--slots {slots} x grains.candidates = {scene.grains.candidates} x "
                          f"numerics.neighbor_capacity = {scene.numerics.neighbor_capacity} = {entries:.3g} neighbour "
                          f"slots in one batch: at most {_check.INT32_MAX} (2^31 - 1); use fewer --slots")


def _distinct(flag: str, values, *, close: bool = False) -> None:
    """Refuse a value given twice in one line (each replica would run twice and be counted twice; two outlet
    widths within rounding of each other are one L to the pool, which matches states by L)."""
    values = list(values or [])
    for i, a in enumerate(values):
        for b in values[:i]:
            if a == b or (close and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)):
                raise ConfigError(f"{flag} {' '.join(f'{v:g}' for v in values)}: {a:g} given twice"
                                  + (f" ({b!r} and {a!r} are one L)" if a != b else "") + "; each value once")


def _plan_run(args):
    """Every check of ``run`` / ``sweep`` that can fail, made before any output is touched: the scene and its
    overrides, the device, the time step, the arguments together, the output, the ``--pool`` file and, for
    ``--resume``, the existing file's layout, scene and precision. Returns (scene, scenes per L, pool states or
    None, resume)."""
    from .io import check_pool_scene, check_resumable, read_pool
    from .scene import load_scene, with_outlet

    if args.resume and args.overwrite:
        raise ConfigError("--resume continues --out and --overwrite replaces it: give one of them")
    if args.fill_seeds is not None and getattr(args, "pool", None):
        raise ConfigError("--fill-seeds makes a pool; it cannot be combined with --pool")
    _distinct("--gamma", getattr(args, "gamma", None))
    _distinct("--outlet", getattr(args, "outlet", None), close=True)
    scene = load_scene(args.scene)
    if args.t_max is not None:
        scene = scene.model_copy(update={"protocol": scene.protocol.model_copy(
            update={"t_max_periods": args.t_max})})
    if args.precision is not None:
        scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(
            update={"precision": args.precision})})
    outlets = getattr(args, "outlet", None) or [scene.hopper.outlet]
    scenes = [with_outlet(scene, L) for L in outlets]
    for sc in scenes:
        _check_dt(sc)
    _check_batch_size(scene, args.slots)
    _check_device(args.device)
    out = Path(args.out)
    resume = bool(args.resume) and out.exists()
    _check_output(out, overwrite=args.overwrite, resume=args.resume)
    pool_from = None
    if getattr(args, "pool", None):
        if out.exists() and Path(args.pool).exists() and os.path.samefile(args.pool, out):
            raise ConfigError(f"--pool {args.pool} and --out {args.out} are the same file: write the new replicas "
                              "to another file")
        check_pool_scene(args.pool, scene)  # states made in the same geometry, grains, dt and contact scheme
        pool_from = read_pool(args.pool, outlet_width=scene.hopper.outlet)
        if not pool_from:
            raise ConfigError(f"--pool {args.pool}: holds no clogged states of the scene's L = "
                              f"{scene.hopper.outlet:g}")
        if args.replicas is not None and len(pool_from) < args.replicas:
            raise ConfigError(f"--replicas {args.replicas}: {args.pool} holds only {len(pool_from)} clogged states "
                              f"of L = {scene.hopper.outlet:g}")
    lab = getattr(args, "lab", None)
    if lab is not None:  # every wall excursion inside the skin (the wall particles are binned at rest)
        from .protocol import check_excursions, lab_replicas
        from .waveforms import check_resolved

        check_resolved(lab.waveforms, scene.numerics.dt)
        states = pool_from[:args.replicas]
        check_excursions(scene, states, lab_replicas(len(states), lab.waveforms, 1.0), lab.waveforms)
    if resume:
        check_resumable(args.out, scene_text=scene.text, precision=scene.numerics.precision, scene_name=args.scene,
                        lab_text=lab.text if lab is not None else None)
    return scene, scenes, pool_from, resume


def _file_summary(rows, waveforms=None) -> list[str]:
    """One line per (L, Gamma) -- per (L, waveform) in a lab, ``waveforms`` its names -- of
    :func:`warpgran.io.replica_summary` rows (every replica in the results file: all invocations of a resumed
    run)."""
    lines = []
    for r in rows:
        mean = f"{r['mean_unclog_time']:.4g}" if r["unclogged"] else "-"
        median = (f"{r['median_unclog_time']:.4g} periods" if math.isfinite(r["median_unclog_time"]) else
                  f"> {r['followed']:.4g} periods (not reached)" if math.isfinite(r["followed"]) else "-")
        w = r.get("waveform", -1)
        what = (f"waveform {waveforms[w] if waveforms and w < len(waveforms) else w}" if w >= 0 else
                f"Gamma = {r['gamma']:g}")
        lines.append(f"L = {r['outlet_width']:g}  {what}: {r['replicas']} replicas, {r['censored']} "
                     "censored"
                     + (f", {r['failed']} FAILED (numerically unstable, see the failures group)" if r["failed"] else "")
                     + f"; median unclogging time (Kaplan-Meier, censoring counted) {median}; mean of the "
                     f"unclogged only {mean}")
    return lines


def run(args) -> int:
    """``warpgran run`` and ``warpgran sweep``."""
    if getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None:
        return _sweep_in_shards(args)
    lab = None
    if args.command == "lab":
        from .waveforms import load_lab

        lab = load_lab(args.waveforms)
        if args.t_max is not None:  # --t-max overrides the lab file's, which overrides the scene's
            lab = dataclasses.replace(lab, t_max_periods=args.t_max)
        args.lab, args.fill_seeds, args.seed, args.check_steps, args.gamma = lab, None, 1, 1000, None
    elif args.fill_seeds is None and args.replicas is None:
        args.replicas = 4
    scene, scenes, pool_from, resume = _plan_run(args)
    if lab is not None and args.replicas is None:
        args.replicas = len(pool_from)
    init_warp()
    from .io import ResultsWriter, run_attrs
    from .sweep import run_outlet

    gammas = args.gamma or scene.vibration.gamma
    t0 = time.perf_counter()
    attrs = run_attrs(scene, device=args.device, first_seed=args.seed, command=" ".join(sys.argv), lab=lab,
                      lab_path=str(getattr(args, "waveforms", "")), pool_source=str(getattr(args, "pool", "")))
    limit = args.time_limit
    pending = []
    with _GracefulStop() as sig:
        def stop():
            return sig.signum is not None or (limit is not None and time.perf_counter() - t0 > limit)

        writer = ResultsWriter(args.out, attrs=attrs, resume=resume, overwrite=args.overwrite,
                               interval=args.commit_every,
                               pool_dtype="f4" if scene.numerics.precision == "float32" else "f8")
        with writer:
            for sc in scenes:
                pending, abandoned = run_outlet(
                    writer, sc, gammas=gammas, replicas=args.replicas, fill_seeds=args.fill_seeds, seed=args.seed,
                    slots=args.slots, device=args.device, check_steps=args.check_steps,
                    record_angles=args.record_angles, pool_from=pool_from, pool_name=getattr(args, "pool", ""),
                    should_stop=stop, interrupted=lambda: sig.signum is not None, out_name=args.out, lab=lab)
                if abandoned or pending or sig.signum is not None:  # (run_outlet saved its checkpoint entries)
                    break
            summary = _file_summary(writer.summary(), [w.name for w in lab.waveforms] if lab else None)
    for line in summary:
        print(line)
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s)")
    if sig.signum is not None:
        what = (f"{len(pending)} running replicas saved in {args.out}" if pending else
                f"{args.out} holds what had finished")
        print(f"warpgran {args.command}: stopped by {signal.Signals(sig.signum).name}: {what}; continue with --resume",
              file=sys.stderr)
        return 128 + sig.signum
    if pending:
        print(f"stopped after --time-limit {args.time_limit:g} s: {len(pending)} running replicas saved in "
              f"{args.out}; continue with --resume", file=sys.stderr)
    return 0


def _sweep_in_shards(args) -> int:
    """``warpgran sweep`` with ``--workers`` or ``--scheduler``: the sweep cut into shards run by Dask workers
    (warpgran.sweep), one part per shard in the folder ``--out``. Every check runs before a worker starts."""
    import json

    from .io import write_whole
    from .scene import load_scene, with_outlet
    from .sweep import ShardJob, make_client, part_path, plan_shards, run_sweep, visible_gpus, gpu_workers

    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers starts a local cluster and --scheduler uses an existing one: give one of them")
    if args.fill_seeds is None:
        raise ConfigError("--workers / --scheduler: a sweep in shards takes --fill-seeds K (blocks of fill seeds; "
                          "--replicas N, the first N accepted clogs, cannot be cut into independent shards)")
    for flag, value in (("--time-limit", args.time_limit), ("--pool", getattr(args, "pool", None))):
        if value is not None:
            raise ConfigError(f"{flag}: not available for a sweep in shards (stop it with Ctrl-C; --resume continues)")
    if args.resume and args.overwrite:
        raise ConfigError("--resume continues --out and --overwrite replaces it: give one of them")
    _distinct("--gamma", args.gamma)
    _distinct("--outlet", args.outlet, close=True)
    scene = load_scene(args.scene)
    if args.t_max is not None:
        scene = scene.model_copy(update={"protocol": scene.protocol.model_copy(update={"t_max_periods": args.t_max})})
    if args.precision is not None:
        scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"precision": args.precision})})
    outlets = args.outlet or [scene.hopper.outlet]
    for L in outlets:
        _check_dt(with_outlet(scene, L))
    _check_batch_size(scene, args.slots)
    _check_device(args.device)
    cuda = args.device != "cpu"
    gammas = tuple(args.gamma or scene.vibration.gamma)
    shard_seeds = args.shard_seeds or (args.slots if cuda else 4)
    shards = plan_shards(outlets, fill_seeds=args.fill_seeds, seed=args.seed, shard_seeds=shard_seeds)
    out = Path("sweep" if args.out == "results.h5" else args.out)  # --out's default names a file; here a folder
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file; a sweep in shards writes a folder of parts (warpgran merge "
                          "makes one file of them)")
    plan = {"scene": scene.text, "t_max_periods": scene.protocol.t_max_periods, "precision": scene.numerics.precision,
            "outlets": [float(L) for L in outlets], "gammas": list(gammas), "fill_seeds": args.fill_seeds,
            "seed": args.seed, "shard_seeds": shard_seeds, "record_angles": bool(args.record_angles)}
    manifest = out / "sweep.json"
    if out.is_dir() and any(out.iterdir()):
        if not (args.resume or args.overwrite):
            raise ConfigError(f"--out {out}: the folder holds files; pass --resume to continue the sweep or "
                              "--overwrite to run it again over them")
        if args.resume:
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError):
                raise ConfigError(f"--resume: {out} holds no readable sweep.json (not a sweep folder)") from None
            changed = sorted(k for k in plan if old.get(k) != plan[k])
            if changed:
                raise ConfigError(f"--resume: {out} is a sweep with other {', '.join(changed)}; continue it with its "
                                  "own arguments, or write to another folder")
    init_warp()
    # --overwrite: each planned part is replaced at its new part's first commit (other files in the folder are left)
    job = ShardJob(scene=scene, gammas=gammas, slots=args.slots, device="cuda" if cuda else "cpu",
                   check_steps=args.check_steps, record_angles=bool(args.record_angles), out_dir=str(out.resolve()),
                   commit_every=args.commit_every, replace_token=uuid.uuid4().hex if args.overwrite else None)
    t0 = time.perf_counter()
    # the cluster before the folder: a scheduler that cannot be reached, or no GPU, touches no output
    if args.scheduler is not None:
        client, where = make_client(scheduler=args.scheduler), f"the scheduler at {args.scheduler}"
    elif cuda:
        gpus = gpu_workers(args.workers or None, visible_gpus())
        client, where = make_client(gpus=gpus), f"{len(gpus)} workers on GPUs {','.join(gpus)}"
    else:
        n = args.workers or os.cpu_count() or 1
        client, where = make_client(workers=n), f"{n} CPU workers"
    with client:
        out.mkdir(parents=True, exist_ok=True)
        write_whole(manifest, json.dumps(plan, indent=1))
        print(f"sweep of {scene.name}: {len(shards)} shards of up to {shard_seeds} fill seeds (L = "
              f"{', '.join(f'{L:g}' for L in outlets)}; Gamma = {', '.join(f'{g:g}' for g in gammas)}) on {where}; "
              f"parts in {out}", file=sys.stderr)
        counts = run_sweep(client, job, shards)
    from .io import read_ensemble, replica_summary

    parts = [part_path(out, sh) for sh in shards]
    rep = read_ensemble(parts, running_as_censored=False)["replicas"]
    for line in _file_summary(replica_summary(rep)):
        print(line)
    skipped = sum(c["skipped"] for c in counts)
    print(f"wrote {len(shards) - skipped} parts to {out} ({skipped} were complete already; "
          f"{time.perf_counter() - t0:.0f} s); read them with warpgran analyze {out}, or warpgran merge {out}")
    return 0


def check(args) -> int:
    """``warpgran check``."""
    from .scene import load_scene
    from .timestep import LOOSE_FACTOR, STRICT_FACTOR, contact_duration, critical_time_step

    scene = load_scene(args.scene)
    crit = critical_time_step(scene)
    dt = scene.numerics.dt
    safe = args.safe_fraction if args.safe_fraction is not None else STRICT_FACTOR
    gg = scene.materials.grain_grain
    r = 0.5 * min(scene.grains.diameters)
    m = (2 * r) ** 3
    t_c1 = contact_duration(gg.kn, m / 2, r / 2, 1.0)
    t_cmax = contact_duration(gg.kn, m / 2, r / 2, crit.v_max)
    s = dt / crit.dt_crit
    print(f"scene {scene.name} ({args.scene}): valid")
    print(f"  critical time step  {crit.dt_crit:.3g} sqrt(d1/g): {crit.pair} hit at {crit.v_max:.3g} sqrt(g d1) (the "
          f"scene's largest speed), its {crit.contacts - 1} other contacts under a load of {crit.load:.3g} M g "
          f"(that impact alone: {crit.impact_dt:.3g})")
    print(f"  dt                  {dt:.3g} = {s:.3g} of the estimate")
    print(f"  stability map       every case stable up to {LOOSE_FACTOR:g} x the estimate, its energy within 1 % "
          f"up to {STRICT_FACTOR:g} x (docs/accuracy.md)")
    print(f"  steps per contact   {t_c1 / dt:.0f} at impact speed 1, {t_cmax / dt:.0f} at {crit.v_max:.3g} "
          f"(small-grain pair, elastic Hertz duration)")
    if s > safe:
        what = "UNSAFE" if s > LOOSE_FACTOR else "NOT SAFE (stable on the map, but energy errors above 1 %)"
        print(f"  {what}: use numerics.dt <= {safe * crit.dt_crit:.3g}", file=sys.stderr)
        return 1
    print("  dt is safe")
    return 0


def _size(text: str, key: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"{key} = {text!r}: must be WIDTHxHEIGHT in pixels, e.g. 1920x1080") from None
    if not (16 <= w <= 16384 and 16 <= h <= 16384):
        raise ConfigError(f"{key} = {text!r}: each side must be 16 .. 16384 pixels")
    return w, h


SNAPSHOT_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""Image files ``warpgran render --out`` writes (VTK's screenshot writers, chosen by the suffix)."""

MAX_GIF_FRAMES = 2000
"""Most frames of one time lapse (each is a replay to its time and a render)."""


def _render_outputs(args) -> None:
    """Every check of ``render``'s outputs before anything is replayed or written: the usual existing-file rules,
    no output that is the results file or another output, and suffixes the writers know."""
    outputs = [("--out", _check_output(args.out, overwrite=args.overwrite))]
    if args.gif:
        outputs.append(("--gif", _check_output(args.gif, overwrite=args.overwrite, what="--gif")))
    if args.vtp:
        outputs.append(("--vtp", _check_folder(args.vtp, overwrite=args.overwrite, what="--vtp")))
    seen = {os.path.realpath(args.results): "the results file"}
    for flag, path in outputs:
        real = os.path.realpath(path)
        if real in seen:
            raise ConfigError(f"{flag} {path}: is {seen[real]}; name another {'folder' if flag == '--vtp' else 'file'}")
        seen[real] = flag
    if Path(args.out).suffix.lower() not in SNAPSHOT_SUFFIXES:
        raise ConfigError(f"--out {args.out}: an image file must end in {', '.join(SNAPSHOT_SUFFIXES)}")
    if args.gif:
        import importlib.util

        allowed = [".gif"] + ([".mp4"] if importlib.util.find_spec("imageio_ffmpeg") is not None else [])
        if Path(args.gif).suffix.lower() not in allowed:
            raise ConfigError(f"--gif {args.gif}: a time lapse must end in {' or '.join(allowed)}"
                              + ("" if ".mp4" in allowed else " (.mp4 needs the imageio-ffmpeg package)"))


def render(args) -> int:
    """``warpgran render``."""
    from .io import read_pool, read_results, replica_scene
    from .scene import geometry_of

    size, gif_size = _size(args.size, "--size"), _size(args.gif_size, "--gif-size")
    if args.gif and args.frames > MAX_GIF_FRAMES:
        raise ConfigError(f"--frames {args.frames}: at most {MAX_GIF_FRAMES} frames in one time lapse")
    _render_outputs(args)
    res = read_results(args.results)
    rep = res["replicas"]
    n = len(rep["gamma"])
    if not (0 <= args.replica < n):
        raise ConfigError(f"--replica {args.replica}: {args.results} has replicas 0 .. {n - 1}" if n else
                          f"--replica {args.replica}: {args.results} holds no replicas yet")
    k = args.replica
    end = (float(rep["t_max"][k]) if rep["censored"][k] else
           float(rep["healthy_until"][k]) if rep["failed"][k] else float(rep["unclog_time"][k]))
    if not np.isfinite(end):  # a failed replica of a file before healthy_until
        end = float(rep["t_max"][k])
    late = [t for t in args.frame if t > end + 1e-9]
    if late:
        raise ConfigError(f"--frame {late[0]:g}: replica {k} ran up to {end:g} periods; frames 0 .. {end:g}")
    pool = read_pool(args.results)
    if not (0 <= int(rep["pool_state"][k]) < len(pool)):
        raise ConfigError(f"{args.results}: replica {k} names pool state {int(rep['pool_state'][k])}, but the pool "
                          f"holds {len(pool)}")
    # the replica's own run: the stored scene at its L, in the file's precision, and in a lab its waveform
    scene, waveforms = replica_scene(res["attrs"], rep, k, name=str(args.results))
    waveform = int(rep["waveform"][k]) if waveforms is not None else -1
    _check_device(args.device)
    init_warp()
    from .protocol import replay
    from .render import Frame, export_vtp, snapshot, timelapse

    state = pool[int(rep["pool_state"][k])]
    gamma = float(rep["gamma"][k])
    what = f"waveform {waveforms[waveform].name}" if waveforms is not None else f"Gamma = {gamma:g}"
    geom = geometry_of(scene)
    kn = scene.materials.grain_grain.kn

    def frames_at(times):
        times = sorted(float(t) for t in times)
        out = []
        if times and times[0] == 0.0:
            out.append(Frame.from_state(state, geometry=geom, kn=kn))
            times = times[1:]
        for t, sim in replay(scene, state, gamma, times, device=args.device, waveforms=waveforms, waveform=waveform,
                             progress="stderr"):  # a line every 10 s of a long replay
            fr = Frame.from_sim(sim, 0, geometry=geom, arch=state.arch_grains, time=t)
            out.append(fr)
            print(f" frame at t = {t:g} periods", file=sys.stderr)
        return out

    opts = dict(color_by=args.color_by, force_chains=args.force_chains, angle_labels=args.angles)
    frames = frames_at(args.frame)
    t0 = time.perf_counter()
    snapshot(frames, args.out, size=size, **opts)
    ended = "censored at" if rep["censored"][k] else "FAILED after" if rep["failed"][k] else "unclogged at"
    print(f"wrote {args.out} ({len(frames)} frame(s) of replica {k}: {what}, L = "
          f"{rep['outlet_width'][k]:g}, {ended} {end:g} periods; "
          f"{time.perf_counter() - t0:.1f} s to render)")
    if args.gif:
        lapse = frames_at(np.linspace(0.0, end, args.frames))
        said = [time.perf_counter()]

        def drawn(done, total):  # a line every 10 s of drawing, and at the end
            if done == total or time.perf_counter() - said[0] >= 10.0:
                said[0] = time.perf_counter()
                print(f" drew {done}/{total} frames of {args.gif}", file=sys.stderr, flush=True)

        count = timelapse(lapse, args.gif, size=gif_size, progress=drawn, **opts)
        print(f"wrote {args.gif} ({count} frames from 0 to {end:g} periods)")
        frames = lapse
    if args.vtp:
        print(f"wrote {export_vtp(frames, args.vtp)}")
    return 0


_COMMANDS = {"settle": settle, "run": run, "sweep": run, "lab": run, "analyze": analyze, "merge": merge,
             "render": render, "check": check}


def _one_line(e: BaseException) -> str:
    return "; ".join(part.strip() for part in str(e).splitlines() if part.strip()) or type(e).__name__


def main(argv=None) -> int:
    """The ``warpgran`` command; returns its exit status (see the module docstring)."""
    import traceback
    import warnings

    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    debug = os.environ.get("WARPGRAN_DEBUG", "") not in ("", "0") or "--debug" in argv
    name = f"warpgran {argv[0]}" if argv and argv[0] in _COMMANDS else "warpgran"
    old_format = warnings.formatwarning
    warnings.formatwarning = lambda message, category, *a, **k: f"warpgran: warning: {message}\n"
    try:
        old_term = signal.signal(signal.SIGTERM, _raise_interrupted)
    except ValueError:  # not the main thread
        old_term = None
    old_unraisable = sys.unraisablehook
    sys.unraisablehook = _stop_if_swallowed(lambda: name, old_unraisable)
    try:
        args = _parser().parse_args(argv)
        name = f"warpgran {args.command}"
        return _COMMANDS[args.command](args)
    except ConfigError as e:
        if debug:
            traceback.print_exc()
        print(f"{name}: {_one_line(e)}", file=sys.stderr)
        return 2
    except (RunError, OSError) as e:
        if debug:
            traceback.print_exc()
        print(f"{name}: {_one_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{name}: interrupted (SIGINT)", file=sys.stderr)
        return 128 + signal.SIGINT
    except _Interrupted as e:
        print(f"{name}: interrupted ({signal.Signals(e.signum).name})", file=sys.stderr)
        return 128 + e.signum
    except Exception:
        traceback.print_exc()
        print(f"{name}: internal error: this is a bug in warpgran; please report it with the traceback above",
              file=sys.stderr)
        return 1
    finally:
        warnings.formatwarning = old_format
        sys.unraisablehook = old_unraisable
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


if __name__ == "__main__":
    sys.exit(main())
