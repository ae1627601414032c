"""Contact parameters per pair of material ids, and time-step estimates.

The contact law is LAMMPS ``pair_style gran/hertz/history`` (see :mod:`warpgran.contact`). Its parameters
per material pair are

* ``kn`` -- normal elastic constant, force / length^(3/2) (after multiplication by sqrt(R_eff)),
* ``kt`` -- tangential elastic constant (LAMMPS default 2/7 kn),
* ``gamma_n`` -- normal viscous damping, 1 / (time * length^(1/2)) in the Hertz form,
* ``gamma_t`` -- tangential viscous damping (0 in the paper scene),
* ``mu`` -- Coulomb friction coefficient.

Units are those of the scene: small-grain diameter d1 = 1, small-grain mass M = 1, gravity g = 1.
Paper values (SPEC §1): kn = 2e5, kt = 2/7 kn, gamma_n = 500, gamma_t = 0, mu = 0.8 grain-grain and
mu = 0.5 grain-wall.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import _check
from .errors import ConfigError

__all__ = [
    "ContactParameters",
    "MaterialTable",
    "paper_grain_contact",
    "paper_wall_contact",
    "CONTACT_SCHEMES",
    "DEFAULT_CONTACT_SCHEME",
    "WALL_MASSES",
    "DEFAULT_WALL_MASS",
]

CONTACT_SCHEMES = ("lammps", "second_order")
"""How the contact law's velocity terms are placed in time (:class:`warpgran.model.ContactScheme` has exactly
these values): ``lammps``, as LAMMPS (first order in dt); ``second_order``, the dashpots at full-step velocity
estimates and the shear-history increment at midpoint velocities over the time in contact (docs/accuracy.md).
Here, not in :mod:`warpgran.model`, so that the scene loader needs no Warp."""

DEFAULT_CONTACT_SCHEME = "lammps"
"""The scheme of a scene without ``numerics.contact_scheme`` and of a builder call without ``contact_scheme=``:
LAMMPS's, so that runs agree with LAMMPS to the last bits."""

WALL_MASSES = ("frozen", "particle")
"""Which mass the contact law's dashpots see in a grain-wall-particle contact (:class:`warpgran.model.WallMass` has
exactly these values): ``frozen``, m_eff = m_grain (LAMMPS ``fix freeze`` on the wall particles); ``particle``,
m_eff = m_grain m_w / (m_grain + m_w) with m_w the wall particle's own mass (LAMMPS ``fix move`` without ``fix
freeze``). A flat plane has m_eff = m_grain in both (LAMMPS ``fix wall/gran``). Here, not in
:mod:`warpgran.model`, so that the scene loader needs no Warp."""

DEFAULT_WALL_MASS = "frozen"
"""The reading of a scene without ``readings.wall_mass`` and of a builder call without ``wall_mass=``: frozen wall
particles, warpgran's behaviour before the option existed (bitwise unchanged)."""


@dataclasses.dataclass(frozen=True)
class ContactParameters:
    """Hertz-with-history parameters of one material pair (see module docstring for units). Each a real number
    (not a bool or a string; numpy's reals are taken and stored as float): kn, kt finite and > 0; gamma_n,
    gamma_t, mu finite and >= 0."""

    kn: float
    kt: float
    gamma_n: float
    gamma_t: float
    mu: float

    def __post_init__(self):
        for name in ("kn", "kt", "gamma_n", "gamma_t", "mu"):
            value = _check.real(f"contact parameter {name}", getattr(self, name),
                                "finite and > 0" if name in ("kn", "kt") else "finite and >= 0")
            object.__setattr__(self, name, value)
        for name in ("kn", "kt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"contact parameter {name} = {value!r}: must be finite and > 0")
        for name in ("gamma_n", "gamma_t", "mu"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"contact parameter {name} = {value!r}: must be finite and >= 0")

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.kn, self.kt, self.gamma_n, self.gamma_t, self.mu)


def paper_grain_contact() -> ContactParameters:
    """Grain-grain contact of the paper (SPEC §1): kn = 2e5, kt = 2/7 kn, gamma_n = 500, gamma_t = 0, mu = 0.8."""
    return ContactParameters(kn=2.0e5, kt=2.0e5 * 2.0 / 7.0, gamma_n=500.0, gamma_t=0.0, mu=0.8)


def paper_wall_contact() -> ContactParameters:
    """Grain-wall contact of the paper (wall particles and side planes): as grain-grain but mu = 0.5."""
    return dataclasses.replace(paper_grain_contact(), mu=0.5)


class MaterialTable:
    """Symmetric table of :class:`ContactParameters` for every pair of material ids ``0 .. count-1``.

    Build it with :meth:`set` for each pair (``set(a, b, p)`` also sets ``(b, a)``); :meth:`as_array` checks
    that every pair is defined and returns a ``(count * count, 5)`` float64 array in the order
    (kn, kt, gamma_n, gamma_t, mu), row ``a * count + b``.
    """

    def __init__(self, count: int):
        self.count = _check.integer("material count", count, 1)
        self._pairs: dict[tuple[int, int], ContactParameters] = {}

    def check_id(self, material: int, what: str = "material id") -> int:
        if isinstance(material, (bool, np.bool_)) or not (isinstance(material, (int, np.integer))
                                                          and 0 <= material < self.count):
            raise ConfigError(f"{what} = {material!r}: unknown; allowed ids are 0..{self.count - 1}")
        return int(material)

    def set(self, a: int, b: int, params: ContactParameters) -> None:
        a = self.check_id(a)
        b = self.check_id(b)
        if not isinstance(params, ContactParameters):
            raise ConfigError(f"contact parameters for material pair ({a}, {b}) = {_check.shown(params)}: must be "
                              f"a ContactParameters (kn, kt, gamma_n, gamma_t, mu), not {type(params).__name__}")
        self._pairs[(a, b)] = params
        self._pairs[(b, a)] = params

    def get(self, a: int, b: int) -> ContactParameters:
        try:
            return self._pairs[(a, b)]
        except KeyError:
            raise ConfigError(f"contact parameters for material pair ({a}, {b}) were never set") from None

    def pairs(self) -> list[ContactParameters]:
        return [self.get(a, b) for a in range(self.count) for b in range(self.count)]

    def as_array(self) -> np.ndarray:
        return np.array([p.as_tuple() for p in self.pairs()], dtype=np.float64)
