"""The critical time step of a scene's contacts: how large dt may be before the integration goes unstable.

**The integrator's exact linear limit** (:func:`linear_step_limit`). warpgran's step (LAMMPS ``fix
nve/sphere``, :mod:`warpgran.integrate`) evaluates the force at x(n) with the half-step velocity v(n - 1/2)
and then kicks and drifts, v(n + 1/2) = v(n - 1/2) + dt F/m, x(n + 1) = x(n) + dt v(n + 1/2). On a damped
linear oscillator x'' = -omega^2 x - c x' its amplification matrix is [[1 - w^2 h^2, h (1 - c h)],
[-w^2 h, 1 - c h]] (h = dt, state (x, v)) with trace 2 - w^2 h^2 - c h and determinant 1 - c h; its
eigenvalues lie inside the unit circle exactly when c h < 2 and w^2 h^2 + 2 c h < 4, that is

    dt < 2 / (c/2 + sqrt(c^2/4 + omega^2)),

the undamped leapfrog limit 2/omega at c = 0 and the explicit dashpot's 2/c at omega = 0
(``tests/test_timestep.py`` checks it against the spectral radius and against warpgran's own step on a
Hertz contact linearised about its static overlap).

**A Hertz contact** (LAMMPS ``pair gran/hertz/history``, SPEC §2) has the normal force F = sqrt(R* delta)
(kn delta - m* gamma_n v_n), so at overlap delta its tangent stiffness is k = 1.5 kn sqrt(R* delta) and its
damping coefficient b = m* gamma_n sqrt(R* delta) (:func:`hertz_tangent`). The overlap is the deepest the
contact reaches: for an impact at speed v, delta = (5 m* v^2 / (4 kn sqrt(R*)))^(2/5) (elastic Hertz,
Johnson, *Contact Mechanics*, 1985, §11.1; :func:`impact_overlap_of`); under a static load F,
delta = (F / (kn sqrt(R*)))^(2/3) (:func:`load_overlap`).

**Many contacts** (:func:`network_step`). A grain with several contacts, or a grain pressed between a
load and a floor, is stiffer than any one of its contacts. The largest eigenvalue of M^-1 K (K the contact
network's stiffness matrix, M the masses) is bounded by Gershgorin's theorem applied blockwise to
M^-1/2 K M^-1/2 (2x2 blocks k n n^T per contact, of norm k): omega_max^2 <= max over grains i of
sum over its contacts k (1/m_i + 1/sqrt(m_i m_j)), with 1/m_j = 0 for a wall particle or a plane; the
damping rate the same way with b. For one contact between equal masses it is the pair's exact omega^2 =
k / m*. The limit above taken with both bounds is the estimate (exact for one contact; for many contacts
proportional damping is assumed, which the stability map tests).

**The scene's estimate** (:func:`critical_time_step`): the worst grain of the scene holds one contact at the
deepest impact it can make (free fall from the top of the fill plus the walls' speed, against each kind of
partner; against the closely spaced wall particles, every particle of the line it reaches at that depth)
and all its other contacts (the most a disk of its size can have) at the deepest overlap of a static load,
the weight of a column of grains as tall as the fill (every load in the scene is smaller: force chains and
arches share it). How the estimate compares with the measured boundary of every case of the stability map
(``tools/stability_map.py``, docs/accuracy.md): :data:`LOOSE_FACTOR`, :data:`STRICT_FACTOR`. With
``numerics.contact_scheme = "second_order"`` the limit is that scheme's (:func:`linear_step_limit`: the damping
counts twice); the map was measured with the default scheme.
"""

import dataclasses
import math

from .errors import ConfigError

__all__ = ["critical_time_step", "impact_overlap", "overlap_limit", "contact_duration", "contact_step",
           "check_time_step", "CriticalStep", "linear_step_limit", "hertz_tangent", "impact_overlap_of",
           "load_overlap", "Contact", "network_step", "disk_contacts", "wall_line_contacts", "LOOSE_FACTOR",
           "STRICT_FACTOR"]

# Measured on the stability map (tools/stability_map.py, docs/benchmarks/stability_map.json, 2026-12-17: 366
# cases, 352 of them valid, x 40 steps of s = dt / estimate from 0.05 to 2, 16 variants each): the smallest
# boundary of any valid case (tools/stability_map.py's smallest_boundaries; tests/test_timestep.py compares),
# by the loose criterion (finite, no pass-through, energy growth below half the energy put in; set by a column
# of two equal grains suddenly loaded on a floor, undamped) and by the strict one (energy never 1 % above the
# energy put in, frictionless cases; set by undamped head-on collisions and grains landing on a wall line,
# where the leapfrog's bounded energy error during the contact reaches 1 % at s = 0.2). Every valid case passes
# at and below these. tests/test_timestep.py reruns cases of the record.
LOOSE_FACTOR = 0.7
STRICT_FACTOR = 0.15


def linear_step_limit(omega2: float, c: float, scheme: str = "lammps") -> float:
    """The exact stability limit of warpgran's integrator on x'' = -omega2 x - c x' (module docstring):
    dt < 2 / (c/2 + sqrt(c^2/4 + omega2)); ``omega2`` (1/time^2) and ``c`` (1/time) >= 0. With ``scheme``
    "second_order" (``numerics.contact_scheme``: the dashpot sees v(n - 1/2) + dt/2 a(n - 1)) the
    characteristic polynomial z^3 + (W + 3C/2 - 2) z^2 + (1 - 2C) z + C/2 (W = omega2 dt^2, C = c dt) is Schur
    stable exactly for W + 4C < 4: the same limit with c doubled, 2 / (c + sqrt(c^2 + omega2))."""
    if scheme == "second_order":
        c = 2.0 * c
    elif scheme != "lammps":
        raise ConfigError(f"scheme = {scheme!r}: allowed values are 'lammps' and 'second_order'")
    return 2.0 / (0.5 * c + math.sqrt(0.25 * c * c + omega2))


def impact_overlap_of(kn: float, m_eff: float, r_eff: float, v: float) -> float:
    """Deepest overlap of an elastic Hertz impact at normal speed v: (5 m* v^2 / (4 kn sqrt(R*)))^(2/5)."""
    v = max(float(v), 1e-12)
    return (5.0 * m_eff * v * v / (4.0 * kn * math.sqrt(r_eff))) ** 0.4


def load_overlap(kn: float, r_eff: float, force: float) -> float:
    """Static overlap of a Hertz contact carrying the normal force F: (F / (kn sqrt(R*)))^(2/3)."""
    return (max(float(force), 0.0) / (kn * math.sqrt(r_eff))) ** (2.0 / 3.0)


def hertz_tangent(kn: float, gamma_n: float, m_eff: float, r_eff: float, delta: float) -> tuple[float, float]:
    """(k, b) of a Hertz contact at overlap delta: tangent stiffness 1.5 kn sqrt(R* delta) (force/length) and
    damping coefficient m* gamma_n sqrt(R* delta) (force/velocity)."""
    root = math.sqrt(r_eff * max(delta, 0.0))
    return 1.5 * kn * root, m_eff * gamma_n * root


@dataclasses.dataclass(frozen=True)
class Contact:
    """One contact of a grain for :func:`network_step`: ``kn``, ``gamma_n``, ``m_eff`` (m* of the damping
    term), ``r_eff``, ``delta`` its overlap, ``partner_mass`` (``math.inf`` for a wall particle or a plane),
    ``count`` how many such contacts the grain has."""

    kn: float
    gamma_n: float
    m_eff: float
    r_eff: float
    delta: float
    partner_mass: float = math.inf
    count: float = 1.0

    def row(self, mass: float) -> tuple[float, float]:
        """This contact's (stiffness, damping) terms in grain ``mass``'s Gershgorin row."""
        k, b = hertz_tangent(self.kn, self.gamma_n, self.m_eff, self.r_eff, self.delta)
        w = self.count * (1.0 / mass
                          + (0.0 if math.isinf(self.partner_mass) else 1.0 / math.sqrt(mass * self.partner_mass)))
        return k * w, b * w


def network_step(rows, scheme: str = "lammps") -> tuple[float, float, float]:
    """(dt bound, omega_max^2 bound, damping-rate bound) of a contact network given as ``rows``, an iterable of
    (grain mass, [Contact, ...]) (module docstring: Gershgorin on M^-1/2 K M^-1/2, then
    :func:`linear_step_limit` of ``scheme``)."""
    lam = c = 0.0
    for mass, contacts in rows:
        terms = [ct.row(mass) for ct in contacts]
        lam = max(lam, sum(t[0] for t in terms))
        c = max(c, sum(t[1] for t in terms))
    return linear_step_limit(lam, c, scheme), lam, c


def disk_contacts(radius: float, smallest: float) -> int:
    """The most disks of radius ``smallest`` that can touch a disk of ``radius`` without overlapping each
    other: floor(pi / asin(smallest / (radius + smallest))) (6 for equal disks)."""
    return int(math.floor(math.pi / math.asin(smallest / (radius + smallest)) + 1e-9))


def wall_line_contacts(radius: float, wall_radius: float, spacing: float, delta: float) -> int:
    """The most particles of a straight line of wall particles (radius ``wall_radius``, centres ``spacing``
    apart) that a grain of ``radius`` pressed into the line to depth ``delta`` (its deepest contact) can touch:
    every contact lies within the chord c = sqrt((R + r_w)^2 - (R + r_w - delta)^2) of the grain's foot on
    either side, so at most floor(2 c / spacing) + 1 centres, plus one where the foot falls between two
    (2 even at delta -> 0: a grain resting between two particles)."""
    s = radius + wall_radius
    chord = math.sqrt(max(s * s - (s - delta) ** 2, 0.0))
    return int(math.floor(2.0 * chord / spacing)) + 2


@dataclasses.dataclass(frozen=True)
class CriticalStep:
    """The estimated critical step of a scene (module docstring). ``dt_crit`` (sqrt(d1/g)): the estimate;
    ``v_max`` the impact speed assumed; ``pair`` the worst grain's impact partner and radii; ``omega``,
    ``damping`` the bounds on omega_max and on the damping rate; ``delta_max`` the impact overlap;
    ``impact_dt`` the limit of that impact contact alone (the estimate before loads and many contacts were
    counted); ``load`` the static load assumed (M g); ``contacts`` the worst grain's contact count."""

    dt_crit: float
    v_max: float
    omega: float
    damping: float
    delta_max: float
    pair: str
    impact_dt: float = math.nan
    load: float = 0.0
    contacts: int = 1


def contact_step(kn: float, gamma_n: float, m_eff: float, r_eff: float, v: float) -> tuple[float, float, float, float]:
    """(dt_crit, omega, c, delta_max) of one Hertz contact hit at speed v: the exact linear limit
    (:func:`linear_step_limit`) of the contact linearised at its deepest overlap, omega^2 = k / m*,
    c = b / m* (module docstring)."""
    delta = impact_overlap_of(kn, m_eff, r_eff, v)
    k, b = hertz_tangent(kn, gamma_n, m_eff, r_eff, delta)
    omega2, c = k / m_eff, b / m_eff
    return linear_step_limit(omega2, c), math.sqrt(omega2), c, delta


def contact_duration(kn: float, m_eff: float, r_eff: float, v: float) -> float:
    """Duration of an elastic Hertz impact at speed v, F = k delta^(3/2) with k = kn sqrt(R*):
    t_c = 2.9432 delta_max / v with delta_max = (5 m* v^2 / (4 k))^(2/5) (Johnson 1985, §11.1); the damped
    contact is a little shorter."""
    k = kn * math.sqrt(r_eff)
    v = max(float(v), 1e-12)
    return 2.9432 * (5.0 * m_eff * v * v / (4.0 * k)) ** 0.4 / v


def _pair_cases(scene):
    """(name, material, m*, R*, smaller radius, grain radius, partner mass, partner, damping m*) of every kind of
    contact the scene can make: each grain size against each, against a wall particle and against a flat plane
    (R* = R). m* is the inertia of the contact's relative motion, m_i m_j / (m_i + m_j), and m (partner mass
    infinite) against a wall particle or a plane, which follow their prescribed motion whatever the force; the
    damping m* is the contact law's, the same except against a wall particle with ``readings.wall_mass =
    "particle"``: m m_w / (m + m_w), m_w = d_w^3 (LAMMPS ``fix move`` without ``fix freeze``,
    :class:`warpgran.model.WallMass`)."""
    radii = [0.5 * d for d in scene.grains.diameters]
    wall_r = 0.5 * scene.hopper.wall_diameter
    particle = scene.readings.wall_mass == "particle"
    wall_m = scene.hopper.wall_diameter ** 3
    for ri in radii:
        mi = (2.0 * ri) ** 3
        for rj in radii:
            mj = (2.0 * rj) ** 3
            m_eff = mi * mj / (mi + mj)
            yield (f"grain-grain R = {ri:g}, {rj:g}", scene.materials.grain_grain, m_eff,
                   ri * rj / (ri + rj), min(ri, rj), ri, mj, "grain", m_eff)
        yield (f"grain-wall particle R = {ri:g}", scene.materials.grain_wall, mi, ri * wall_r / (ri + wall_r),
               min(ri, wall_r), ri, math.inf, "wall", mi * wall_m / (mi + wall_m) if particle else mi)
        yield f"grain-plane R = {ri:g}", scene.materials.grain_wall, mi, ri, ri, ri, math.inf, "plane", mi


def scene_speed(scene) -> float:
    """The largest impact speed of a scene: free fall from the top of the fill plus the walls' peak speed,
    sqrt(2 g h_top) + 2 pi f A_max."""
    a = max(scene.vibration.amplitude(g) for g in scene.vibration.gamma)
    return math.sqrt(2.0 * scene.grains.fill_height[1]) + 2.0 * math.pi * scene.vibration.frequency * a


def scene_load(scene) -> float:
    """The static load assumed on any contact of a scene (M g): the weight of a column of the heaviest grains
    as tall as the top of the fill, h_top / d_max grains of mass d_max^3."""
    d = max(scene.grains.diameters)
    return scene.grains.fill_height[1] / d * d**3


def critical_time_step(scene, v_max: float | None = None) -> CriticalStep:
    """The estimated critical time step of a scene (module docstring): for each grain size, one contact at
    the deepest impact at ``v_max`` (default :func:`scene_speed`) against its worst partner (against the wall
    line: every wall particle within reach at that depth) and :func:`disk_contacts` - 1 more contacts at the
    overlap of the static load :func:`scene_load` against their worst partner; the smallest
    :func:`network_step` over the grain sizes, for the scene's ``numerics.contact_scheme``. A scene whose values
    are so extreme that the estimate overflows, vanishes or is not finite is a one-line ConfigError naming them."""
    try:
        crit = _critical_time_step(scene, v_max)
    except (ArithmeticError, ValueError) as e:
        crit, why = None, f"{type(e).__name__}: {e}"
    else:
        why = None if (math.isfinite(crit.dt_crit) and crit.dt_crit > 0.0) else f"dt_crit = {crit.dt_crit!r}"
    if why is not None:
        g, h, m = scene.grains, scene.hopper, scene.materials
        raise ConfigError(f"the scene's values give no critical time step ({why}): grains.diameters = "
                          f"{list(g.diameters)}, grains.fill_height = {list(g.fill_height)}, hopper.wall_diameter = "
                          f"{h.wall_diameter!r}, hopper.wall_spacing = {h.wall_spacing!r}, kn = {m.grain_grain.kn!r} / "
                          f"{m.grain_wall.kn!r}, gamma_n = {m.grain_grain.gamma_n!r} / {m.grain_wall.gamma_n!r}: "
                          "give physical values (lengths in d1, the small grain's diameter)")
    return crit


def _critical_time_step(scene, v_max):
    scheme = scene.numerics.contact_scheme
    if v_max is None:
        v_max = scene_speed(scene)
    load = scene_load(scene)
    wall_r, spacing = 0.5 * scene.hopper.wall_diameter, scene.hopper.wall_spacing
    smallest = min([0.5 * d for d in scene.grains.diameters] + [wall_r])
    best = None
    for ri in sorted({0.5 * d for d in scene.grains.diameters}):
        mi = (2.0 * ri) ** 3
        impact, loaded = [], []
        for name, mat, m_eff, r_eff, _, r_grain, m_j, kind, m_damp in _pair_cases(scene):
            if r_grain != ri:
                continue
            d_imp = impact_overlap_of(mat.kn, m_eff, r_eff, v_max)
            d_load = load_overlap(mat.kn, r_eff, load)
            n_imp = wall_line_contacts(ri, wall_r, spacing, d_imp) if kind == "wall" else 1
            n_load = wall_line_contacts(ri, wall_r, spacing, d_load) if kind == "wall" else 1
            impact.append((Contact(mat.kn, mat.gamma_n, m_damp, r_eff, d_imp, m_j, n_imp), name, d_imp))
            loaded.append(Contact(mat.kn, mat.gamma_n, m_damp, r_eff, d_load, m_j, n_load))
        z = disk_contacts(ri, smallest)
        worst_load = max(loaded, key=lambda ct: ct.row(mi)[0] / ct.count)
        worst_load = dataclasses.replace(worst_load, count=worst_load.count * (z - 1))
        for ct, name, d_imp in impact:
            dt, lam, c = network_step([(mi, [ct, worst_load])], scheme)
            if best is None or dt < best.dt_crit:
                alone = network_step([(mi, [ct])], scheme)[0]
                best = CriticalStep(dt, float(v_max), math.sqrt(lam), c, d_imp, name, alone, load, z)
    return best


def impact_overlap(scene, v_max: float | None = None) -> tuple[float, str]:
    """The deepest overlap an elastic Hertz impact at ``v_max`` (default as :func:`critical_time_step`:
    free fall from the top of the fill plus the wall speed) makes among the scene's pairs, as a fraction of
    the smaller radius (the watch's measure), delta_max = (5 m* v^2 / (4 kn sqrt(R*)))^(2/5); returns
    (fraction, pair). For the paper scene a large grain landing on a wall particle after a fall from
    height 400 overlaps it by 0.39 of the wall particle's radius."""
    if v_max is None:
        v_max = scene_speed(scene)
    return max((contact_step(mat.kn, mat.gamma_n, m_eff, r_eff, v_max)[3] / r_min, name)
               for name, mat, m_eff, r_eff, r_min, *_ in _pair_cases(scene))


def overlap_limit(scene, v_max: float | None = None, *, margin: float = 1.5, floor: float = 0.2) -> float:
    """The watch's overlap limit for a stage of a scene whose largest speed is ``v_max`` (default: the fill's
    free fall): ``margin`` times the deepest physical impact overlap (:func:`impact_overlap`), and at least
    ``floor``. An overlap beyond it is no impact the scene can make: grains passed through each other or a
    step was too large. (A fixed limit of 0.2 stopped every paper fill at t = 19, when the first grains
    dropped from heights up to 400 land at speed ~27, as physics says they overlap by up to 0.39.)"""
    return max(float(floor), float(margin) * impact_overlap(scene, v_max)[0])


def check_time_step(scene, *, safe_fraction: float | None = None):
    """Warn (``UserWarning``) when the scene's dt is above ``safe_fraction`` (default :data:`STRICT_FACTOR`) of
    the estimated critical step; returns the :class:`CriticalStep`."""
    import warnings

    crit = critical_time_step(scene)
    safe = STRICT_FACTOR if safe_fraction is None else float(safe_fraction)
    if scene.numerics.dt > safe * crit.dt_crit:
        warnings.warn(f"numerics.dt = {scene.numerics.dt:g} is unsafe: above {safe:g} of the estimated critical "
                      f"time step {crit.dt_crit:.3g} ({crit.pair} at impact speed {crit.v_max:.3g}), where the "
                      f"stability map keeps every case's energy within 1 %; use dt <= {safe * crit.dt_crit:.3g}",
                      stacklevel=2)
    return crit
