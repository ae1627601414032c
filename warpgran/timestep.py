"""The critical time step of a scene's contacts: how large dt may be before the integration goes unstable.

**Critical time step** (:func:`critical_time_step`). A Hertz contact (LAMMPS ``pair gran/hertz/history``,
SPEC §2) has the normal force F = sqrt(R* delta) (kn delta - m* gamma_n v_n), so its stiffness and damping
grow with the overlap delta. At the deepest overlap of an impact at speed v, delta_max = (5 m* v^2 /
(4 kn sqrt(R*)))^(2/5) (elastic Hertz, Johnson, *Contact Mechanics*, 1985, §11.1), the linearised contact is
an oscillator with omega^2 = 1.5 kn sqrt(R* delta_max) / m* and damping rate c = gamma_n sqrt(R* delta_max).
Velocity Verlet (leapfrog) is stable for dt omega < 2 undamped and for dt c < 2 for an explicit dashpot
alone; warpgran uses ``dt_crit = 2 / (c/2 + sqrt(c^2/4 + omega^2))``, which is both limits and their
combination for a damped oscillator. The tangential spring (kt = 2/7 kn) is softer, so the normal contact sets
the limit. The estimate takes the worst pair of the scene (the lightest effective mass) at the largest
impact speed the scene can produce (free fall from the top of the fill, plus the walls' vibration speed).
How well it predicts the measured boundary: ``docs/accuracy.md`` (``tools/stability_map.py``).
"""

import dataclasses
import math

__all__ = ["critical_time_step", "impact_overlap", "overlap_limit", "contact_duration", "contact_step",
           "check_time_step", "CriticalStep"]


@dataclasses.dataclass(frozen=True)
class CriticalStep:
    """``dt_crit`` (sqrt(d1/g)) of the worst contact; ``v_max`` the impact speed assumed; ``pair`` the material
    pair and radii it came from; ``omega``, ``damping`` of the linearised contact; ``delta_max``."""

    dt_crit: float
    v_max: float
    omega: float
    damping: float
    delta_max: float
    pair: str


def contact_step(kn: float, gamma_n: float, m_eff: float, r_eff: float, v: float) -> tuple[float, float, float, float]:
    """(dt_crit, omega, c, delta_max) of one Hertz contact hit at speed v (module docstring)."""
    v = max(float(v), 1e-12)
    delta = (5.0 * m_eff * v * v / (4.0 * kn * math.sqrt(r_eff))) ** 0.4
    omega = math.sqrt(1.5 * kn * math.sqrt(r_eff * delta) / m_eff)
    c = gamma_n * math.sqrt(r_eff * delta)
    return 2.0 / (0.5 * c + math.sqrt(0.25 * c * c + omega * omega)), omega, c, delta


def contact_duration(kn: float, m_eff: float, r_eff: float, v: float) -> float:
    """Duration of an elastic Hertz impact at speed v, F = k delta^(3/2) with k = kn sqrt(R*):
    t_c = 2.9432 delta_max / v with delta_max = (5 m* v^2 / (4 k))^(2/5) (Johnson 1985, §11.1); the damped
    contact is a little shorter."""
    k = kn * math.sqrt(r_eff)
    v = max(float(v), 1e-12)
    return 2.9432 * (5.0 * m_eff * v * v / (4.0 * k)) ** 0.4 / v


def _pair_cases(scene):
    """(name, material, m*, R*, smaller radius) of every kind of contact the scene can make: each grain size
    against each, against a wall particle (frozen: m* = m) and against a flat plane (R* = R, m* = m)."""
    radii = [0.5 * d for d in scene.grains.diameters]
    wall_r = 0.5 * scene.hopper.wall_diameter
    for ri in radii:
        mi = (2.0 * ri) ** 3
        for rj in radii:
            mj = (2.0 * rj) ** 3
            yield (f"grain-grain R = {ri:g}, {rj:g}", scene.materials.grain_grain, mi * mj / (mi + mj),
                   ri * rj / (ri + rj), min(ri, rj))
        yield (f"grain-wall particle R = {ri:g}", scene.materials.grain_wall, mi, ri * wall_r / (ri + wall_r),
               min(ri, wall_r))
        yield f"grain-plane R = {ri:g}", scene.materials.grain_wall, mi, ri, ri


def critical_time_step(scene, v_max: float | None = None) -> CriticalStep:
    """The estimated critical time step of a scene's contacts (module docstring). ``v_max`` defaults to
    sqrt(2 g h_top) + 2 pi f A_max (h_top the top of the fill)."""
    if v_max is None:
        a = max(scene.vibration.amplitude(g) for g in scene.vibration.gamma)
        v_max = math.sqrt(2.0 * scene.grains.fill_height[1]) + 2.0 * math.pi * scene.vibration.frequency * a
    best = None
    for name, mat, m_eff, r_eff, _ in _pair_cases(scene):
        dt, om, c, d = contact_step(mat.kn, mat.gamma_n, m_eff, r_eff, v_max)
        if best is None or dt < best.dt_crit:
            best = CriticalStep(dt, float(v_max), om, c, d, name)
    return best


def impact_overlap(scene, v_max: float | None = None) -> tuple[float, str]:
    """The deepest overlap an elastic Hertz impact at ``v_max`` (default as :func:`critical_time_step`:
    free fall from the top of the fill plus the wall speed) makes among the scene's pairs, as a fraction of
    the smaller radius (the watch's measure), delta_max = (5 m* v^2 / (4 kn sqrt(R*)))^(2/5); returns
    (fraction, pair). For the paper scene a large grain landing on a wall particle after a fall from
    height 400 overlaps it by 0.39 of the wall particle's radius."""
    if v_max is None:
        v_max = critical_time_step(scene).v_max
    return max((contact_step(mat.kn, mat.gamma_n, m_eff, r_eff, v_max)[3] / r_min, name)
               for name, mat, m_eff, r_eff, r_min in _pair_cases(scene))


def overlap_limit(scene, v_max: float | None = None, *, margin: float = 1.5, floor: float = 0.2) -> float:
    """The watch's overlap limit for a stage of a scene whose largest speed is ``v_max`` (default: the fill's
    free fall): ``margin`` times the deepest physical impact overlap (:func:`impact_overlap`), and at least
    ``floor``. An overlap beyond it is no impact the scene can make: grains passed through each other or a
    step was too large. (A fixed limit of 0.2 stopped every paper fill at t = 19, when the first grains
    dropped from heights up to 400 land at speed ~27, as physics says they overlap by up to 0.39.)"""
    return max(float(floor), float(margin) * impact_overlap(scene, v_max)[0])


def check_time_step(scene, *, margin: float = 2.0):
    """Warn (``UserWarning``) when the scene's dt is within ``margin`` of the estimated critical step; returns
    the :class:`CriticalStep`."""
    import warnings

    crit = critical_time_step(scene)
    if scene.numerics.dt * margin > crit.dt_crit:
        warnings.warn(f"numerics.dt = {scene.numerics.dt:g} is unsafe: the estimated critical time step is "
                      f"{crit.dt_crit:.3g} ({crit.pair} at impact speed {crit.v_max:.3g}); use dt <= "
                      f"{crit.dt_crit / margin:.3g}", stacklevel=2)
    return crit
