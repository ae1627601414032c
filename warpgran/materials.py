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

from .errors import ConfigError

__all__ = [
    "ContactParameters",
    "MaterialTable",
    "paper_grain_contact",
    "paper_wall_contact",
    "hertz_contact_duration",
    "contact_time_step",
]


@dataclasses.dataclass(frozen=True)
class ContactParameters:
    """Hertz-with-history parameters of one material pair (see module docstring for units)."""

    kn: float
    kt: float
    gamma_n: float
    gamma_t: float
    mu: float

    def __post_init__(self):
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
        if not (isinstance(count, (int, np.integer)) and count >= 1):
            raise ConfigError(f"material count = {count!r}: must be an integer >= 1")
        self.count = int(count)
        self._pairs: dict[tuple[int, int], ContactParameters] = {}

    def check_id(self, material: int, what: str = "material id") -> int:
        if not (isinstance(material, (int, np.integer)) and 0 <= material < self.count):
            raise ConfigError(f"{what} = {material!r}: unknown; allowed ids are 0..{self.count - 1}")
        return int(material)

    def set(self, a: int, b: int, params: ContactParameters) -> None:
        a = self.check_id(a)
        b = self.check_id(b)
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


def hertz_contact_duration(m_eff: float, r_eff: float, kn: float, speed: float) -> float:
    """Duration of an undamped Hertz impact, F = kn sqrt(R_eff) delta^(3/2), at normal impact speed ``speed``.

    t_c = 3.2145 (m_eff^2 / (K^2 v))^(1/5) with K = kn sqrt(R_eff) (exact Hertz result, e.g. Johnson,
    *Contact Mechanics*, 1985, §11.4: t_c = 2.9432 (delta_max / v) with delta_max = (15 m v^2 / (16 K))^(2/5)).
    Damping lengthens the contact by a few per cent at gamma_n = 500 (SPEC §2 tabulates the damped values).
    """
    if min(m_eff, r_eff, kn, speed) <= 0.0:
        raise ConfigError("hertz_contact_duration needs m_eff, r_eff, kn and speed > 0")
    k = kn * math.sqrt(r_eff)
    delta_max = (15.0 * m_eff * speed * speed / (16.0 * k)) ** 0.4
    return 2.9432 * delta_max / speed


def contact_time_step(m_eff: float, r_eff: float, kn: float, speed: float, steps_per_contact: float = 50.0) -> float:
    """Time step that resolves the fastest expected impact with ``steps_per_contact`` steps (rule dt <= t_c / 50).

    SPEC §2: for kn = 2e5 and a d1-d1 impact at speed 10 this gives about 3.2e-4.
    """
    return hertz_contact_duration(m_eff, r_eff, kn, speed) / steps_per_contact
