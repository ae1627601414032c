"""The settled-packing files of tools/data (numpy .npz), owned here: every tool and test reads and writes them
through these functions, so that a packing is rebuilt in the geometry it settled in.

Two kinds:

* a **hopper packing** (tools/make_packing.py; :data:`HOPPER`, tools/data/hopper_settled_1600.npz): grains settled
  in a hopper with the lid closed. Fields: ``x`` (n, 2) float64 grain centres and ``radius`` (n,) float64 radii
  (lengths in d1); every field of :class:`warpgran.hopper.HopperGeometry` (``width``, ``outlet``, ``angle``,
  ``wall_diameter``, ``wall_spacing`` as 0-d float64, ``outlet_reading`` as a 0-d string); ``time`` (sqrt(d1/g))
  settled and ``ke_per_grain`` (M g d1) left at the end. :func:`load_packing` builds the geometry from the stored
  fields alone, never from today's defaults, so a changed default cannot put the walls through the grains.
* a **pile** (tools/bench_cpu_lammps.py ``--make-pile``; :data:`PILE`, tools/data/pile_settled_2000.npz): grains
  settled on the floor y = 0 between side planes x = 0 and x = ``width``. Fields: ``x``, ``radius``, ``width``,
  ``time``, ``ke_per_grain``.

A file that lacks a field, or whose stored value differs from what the caller asks for, is refused in one line
(SystemExit). A field added to ``HopperGeometry`` is a field every hopper packing must store: an older file is
refused until the value it was made with is added to it.

The stored hopper packing's ``outlet_reading``: hopper_settled_1600.npz was written at commit c5adbdd
(2026-12-12), before ``outlet_reading`` existed (f33fa5c, 2026-12-17, which made ``DEFAULT_OUTLET_READING =
"surface"`` the geometry from before the option). warpgran/hopper.py at c5adbdd put the two lowest wall-particle
centres at x = W/2 -+ (L/2 + r_w): L read between surfaces, today's ``"surface"``. That value was added to the file
by np.load and np.savez of the same arrays plus ``outlet_reading = "surface"``; every other array is bit-identical
(tests/test_packing.py checks the values against the ones the cpu_check fixture was made from).
"""

import dataclasses
from pathlib import Path

import numpy as np

from warpgran import hopper as hp
from warpgran.errors import ConfigError

__all__ = ["HOPPER", "PILE", "GEOMETRY_FIELDS", "HOPPER_FIELDS", "PILE_FIELDS", "Packing", "Pile", "load_packing",
           "save_packing", "load_pile", "save_pile"]

DATA = Path(__file__).resolve().parent / "data"
HOPPER = DATA / "hopper_settled_1600.npz"
"""The settled paper hopper (1600 grains, W = 20, L = 4.2, lid closed): the engine benchmark's packing."""
PILE = DATA / "pile_settled_2000.npz"
"""The dense 2000-grain pile on a flat floor (W = 40) of the CPU-beside-LAMMPS benchmark."""

GEOMETRY_FIELDS = tuple(f.name for f in dataclasses.fields(hp.HopperGeometry))
"""The hopper geometry's fields, each stored in a hopper packing."""
HOPPER_FIELDS = ("x", "radius", *GEOMETRY_FIELDS, "time", "ke_per_grain")
PILE_FIELDS = ("x", "radius", "width", "time", "ke_per_grain")


@dataclasses.dataclass(frozen=True)
class Packing:
    """A settled hopper packing: grain centres ``x`` (n, 2) float64 and radii ``radius`` (n,) float64 (d1), the
    ``geometry`` it settled in, the settling ``time`` (sqrt(d1/g)) and the kinetic energy per grain left at the end,
    ``ke_per_grain`` (M g d1)."""

    x: np.ndarray
    radius: np.ndarray
    geometry: hp.HopperGeometry
    time: float
    ke_per_grain: float


@dataclasses.dataclass(frozen=True)
class Pile:
    """A settled pile between side planes x = 0 and x = ``width`` on the floor y = 0: ``x`` (n, 2) and ``radius``
    (n,) float64 (d1), ``time`` (sqrt(d1/g)), ``ke_per_grain`` (M g d1)."""

    x: np.ndarray
    radius: np.ndarray
    width: float
    time: float
    ke_per_grain: float


def _read(path, fields, expected: dict) -> dict:
    """Every field of ``fields`` from the .npz file ``path`` (0-d arrays as Python scalars); refused in one line if
    one is missing, if x and radius do not match in shape, or if a field differs from ``expected``."""
    path = Path(path)
    scalars = [k for k in fields if k not in ("x", "radius")]
    unknown = sorted(set(expected) - set(scalars))
    if unknown:
        raise TypeError(f"no packing field {unknown[0]!r} to expect; the scalar fields are {', '.join(scalars)}")
    try:
        with np.load(path) as f:
            missing = [k for k in fields if k not in f.files]
            if missing:
                raise SystemExit(f"{path}: not a packing file of this kind: no {', '.join(missing)} "
                                 f"(it holds {', '.join(f.files)})")
            out = {k: np.asarray(f[k]) for k in fields}
    except (OSError, ValueError) as err:
        raise SystemExit(f"{path}: not a readable .npz packing ({err})") from None
    x, radius = out["x"], out["radius"]
    if x.ndim != 2 or x.shape[1] != 2 or radius.shape != (len(x),):
        raise SystemExit(f"{path}: x has shape {x.shape} and radius {radius.shape}; expected (n, 2) and (n,)")
    for k in fields:
        if out[k].ndim == 0:
            out[k] = out[k].item()
    for k, want in expected.items():
        if out[k] != want:
            raise SystemExit(f"{path}: stored {k} = {out[k]!r}, but {want!r} was asked for")
    return out


def load_packing(path=HOPPER, **expected) -> Packing:
    """The hopper packing in ``path``, its geometry made from the stored fields only. ``expected`` names geometry
    fields the caller relies on (``load_packing(width=20.0)``): a stored value that differs is refused."""
    got = _read(path, HOPPER_FIELDS, expected)
    try:
        geometry = hp.HopperGeometry(**{k: got[k] for k in GEOMETRY_FIELDS})
    except ConfigError as err:  # a stored value out of range
        raise SystemExit(f"{Path(path)}: stored geometry refused: {err}") from None
    return Packing(x=got["x"], radius=got["radius"], geometry=geometry, time=float(got["time"]),
                   ke_per_grain=float(got["ke_per_grain"]))


def save_packing(path, *, x, radius, geometry: hp.HopperGeometry, time: float, ke_per_grain: float) -> None:
    """Write a hopper packing with every geometry field (what :func:`load_packing` reads back)."""
    geo = {k: (np.str_(v) if isinstance(v, str) else float(v)) for k, v in dataclasses.asdict(geometry).items()}
    np.savez(path, x=np.asarray(x, dtype=np.float64), radius=np.asarray(radius, dtype=np.float64), **geo,
             time=float(time), ke_per_grain=float(ke_per_grain))


def load_pile(path=PILE, **expected) -> Pile:
    """The pile in ``path``; ``expected`` (``width=40.0``) as for :func:`load_packing`."""
    got = _read(path, PILE_FIELDS, expected)
    return Pile(x=got["x"], radius=got["radius"], width=float(got["width"]), time=float(got["time"]),
                ke_per_grain=float(got["ke_per_grain"]))


def save_pile(path, *, x, radius, width: float, time: float, ke_per_grain: float) -> None:
    """Write a pile (what :func:`load_pile` reads back)."""
    np.savez(path, x=np.asarray(x, dtype=np.float64), radius=np.asarray(radius, dtype=np.float64),
             width=float(width), time=float(time), ke_per_grain=float(ke_per_grain))
