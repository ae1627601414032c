"""The static description of a batch of worlds (:class:`Model`), its time-varying state (:class:`State`), the
inputs that drive it (:class:`Control`), and the only way to make them (:class:`ModelBuilder`).

Quasi-2D by construction. Every grain is a sphere whose centre moves in the x-y plane and whose spin is about
z: the state stores x, y, v_x, v_y and omega_z only. This is exactly LAMMPS ``fix enforce2d`` applied to the
3D law (v_z = f_z = omega_x = omega_y = tau_x = tau_y = 0 each step): with every position, velocity and spin
in that subspace, n x (R omega) and n x F_t stay in it too, so nothing is projected away and nothing needs to
be stored. The numpy twin in :mod:`warpgran._reference` runs the full 3D law with enforce2d and the tests
compare the two.

Batching is flat (Newton, MuJoCo Warp): the grains of all worlds live in one array with a world id per grain,
and so do the wall particles. Worlds never interact: the neighbour search keys cells by world. Geometry
parameters that are the same in every world (side planes, gravity, materials) are stored once; per-world
inputs (vibration amplitude and frequency) have a leading dimension of 1 or ``world_count`` and are read as
``p[w % p.shape[0]]``.

Units: small-grain diameter d1 = 1, small-grain mass M = 1, gravity g = 1 (SPEC §1).
"""


import dataclasses
import enum
import functools
import math

import numpy as np
import warp as wp

from . import _check
from .errors import ConfigError
from .materials import CONTACT_SCHEMES, DEFAULT_CONTACT_SCHEME, DEFAULT_WALL_MASS, WALL_MASSES, MaterialTable
from .precision import DEFAULT_PRECISION, PRECISIONS

__all__ = ["Precision", "ContactScheme", "WallMass", "Features", "Model", "State", "Control", "ModelBuilder",
           "SOLID_SPHERE_INERTIA", "model_arrays_type", "state_arrays_type", "control_arrays_type"]

SOLID_SPHERE_INERTIA = 0.4
"""Moment of inertia factor of a solid sphere, I = 0.4 m R^2 (LAMMPS ``fix nve/sphere``, also in 2D)."""


def _parse_option(cls, value, key: str, allowed):
    """``value`` as a member of enum ``cls`` (a member, or its string), else a one-line ConfigError naming
    ``key``, the value and the ``allowed`` strings."""
    if isinstance(value, cls):
        return value
    try:
        return cls(str(value))
    except ValueError:
        listed = ", ".join(map(repr, allowed[:-1])) + f" and {allowed[-1]!r}"
        raise ConfigError(f"{key} = {value!r}: allowed values are {listed}") from None


class Precision(enum.Enum):
    """Floating-point types of the device arrays and of the kernel arithmetic.

    ``float32`` and ``float64`` use one type for everything. ``mixed`` keeps positions in float64 (grain
    positions, the neighbour reference positions, wall-particle and plane positions and the wall-motion offsets,
    :attr:`position_scalar`) and everything else in float32 (velocities, spins, forces, torques, tangential
    histories, radii, masses, materials, :attr:`scalar`). Positions are the one quantity whose increments are
    far below their magnitude: at dt = 1e-4 a grain at x ~ 10^2 moving at 10^-2 advances 10^-6 per step, under a
    float32 ulp of x (7.6e-6), so float32 positions cannot resolve slow motion (docs/accuracy.md), while the
    differences x_i - x_j that enter the forces are of order one and lose nothing in float32 once formed in
    float64. Each kernel forms those differences in float64 and casts them; with one type the casts are
    copies and the arithmetic is the same as without them.
    """

    FLOAT32 = "float32"
    FLOAT64 = "float64"
    MIXED = "mixed"

    @property
    def scalar(self):
        """Warp type of velocities, forces, histories and every other real that is not a position."""
        return wp.float64 if self is Precision.FLOAT64 else wp.float32

    @property
    def vec2(self):
        return wp.types.vector(2, self.scalar)

    @property
    def numpy(self):
        return wp.dtype_to_numpy(self.scalar)

    @property
    def position_scalar(self):
        """Warp type of positions (float32 only in ``float32``)."""
        return wp.float32 if self is Precision.FLOAT32 else wp.float64

    @property
    def position_vec2(self):
        return wp.types.vector(2, self.position_scalar)

    @property
    def position_numpy(self):
        return wp.dtype_to_numpy(self.position_scalar)

    @classmethod
    def parse(cls, value) -> "Precision":
        return _parse_option(cls, value, "precision", PRECISIONS)


class ContactScheme(enum.Enum):
    """Where in time the contact law's velocity terms are evaluated in the force evaluation of step n.

    The step evaluates F(x(n), v(n - 1/2), omega(n - 1/2)) (:mod:`warpgran.integrate`): positions at the step,
    grain velocities half a step old. Two of the law's terms use velocities: the dashpots (gamma_n, gamma_t),
    which want the velocity at t_n, and the shear-history increment s += v_slip dt, a quadrature over the step
    [t_(n-1), t_n] that wants the velocity at its midpoint.

    * ``LAMMPS``: every term sees the velocities as LAMMPS hands them over: the grains' v(n - 1/2), omega(n -
      1/2), a moving wall particle's v(t_n) (``fix move``); the slip is taken against the normal at t_n, and a
      new contact's first increment covers the whole step. float64 runs agree with LAMMPS to the last bits.
      Four first-order errors: the dashpots lag by dt/2 a(n); the history of a contact with a vibrating wall
      integrates the wall's velocity half a step late (its acceleration reaches (2 pi f)^2 A = Gamma sqrt(2) g);
      a turning contact's slip is taken against the normal half a step late; a new contact's history starts
      with a whole step's slip, though the contact began at a fraction of the step (half a step on average).
    * ``SECOND_ORDER``: the dashpots see the full-step estimates v(n) ~ v(n - 1/2) + dt/2 f(n - 1)/m and
      omega(n) ~ omega(n - 1/2) + dt/2 tau(n - 1)/I of both grains (the half-step velocities extrapolated
      linearly, since v(n - 1/2) - v(n - 3/2) = dt f(n - 1)/m: off by dt/2 (a(n) - a(n - 1)) = O(dt^2)) and a
      wall particle's exact v(t_n); the history increment is the midpoint rule over the time dt_h it covers: the
      grains' v(n - 1/2) (already the midpoint), the wall's v(t_n - dt/2) = v(t_n) + dt/2 (2 pi f)^2 y(t_n) (to
      O(dt^2)), the slip taken against the normal of the midpoint separation d - v_rel dt_h/2, and dt_h = the
      step, or for a new contact the time it has been in contact, delta / (closing speed), where that is shorter.
      Still one explicit force evaluation per step and no new state; the linear stability limit becomes
      dt < 2 / (c + sqrt(c^2 + w^2)) against LAMMPS's 2 / (c/2 + sqrt(c^2/4 + w^2)) (docs/accuracy.md). What
      stays first order in both: the Coulomb cap where the normal force passes through zero (the attractive
      tail of the normal dashpot at the end of a contact), and with gamma_t > 0 the onset, where the tangential
      dashpot exceeds the cap for less than a step.
    """

    LAMMPS = "lammps"
    SECOND_ORDER = "second_order"

    @classmethod
    def parse(cls, value) -> "ContactScheme":
        return _parse_option(cls, value, "contact_scheme", CONTACT_SCHEMES)


class WallMass(enum.Enum):
    """The mass m_eff of a grain-wall-particle contact (the dashpots' m_eff gamma_n v_n and m_eff gamma_t v_slip;
    SPEC §1, §2). The paper writes m_eff = M_i M_j / (M_i + M_j) and vibrates its walls; in LAMMPS which mass a
    grain sees against a wall particle depends on how the wall particles are held (``pair_gran_hertz_history.cpp``:
    meff = m_i m_j / (m_i + m_j), then meff = m_j if i is in a ``fix freeze`` group, m_i if j is):

    * ``FROZEN``: m_eff = m_grain, as against a body of infinite mass (the wall group under ``fix freeze``, with or
      without ``fix move``). warpgran's behaviour before this option, and the default.
    * ``PARTICLE``: m_eff = m_grain m_w / (m_grain + m_w), with m_w the wall particle's own mass (LAMMPS ``fix
      move`` without ``fix freeze``: the wall particle keeps its per-atom mass; ``ModelBuilder.add_wall_particles``
      stores one per particle, by default d_w^3 like a grain's, so 1 for the paper's d_w = 1). Only the damping
      mass changes: the wall particle still follows its prescribed motion whatever the force, so the grain's
      inertia is its own mass in both readings. A d = 1 grain hitting a d = 1 wall particle head-on at speed 1
      rebounds at 0.754 (FROZEN) and 0.867 (PARTICLE) in LAMMPS (tests/fixtures/lammps/wallparticle_headon_*).

    Flat planes have m_eff = m_grain in both (LAMMPS ``fix wall/gran``).
    """

    FROZEN = "frozen"
    PARTICLE = "particle"

    @classmethod
    def parse(cls, value) -> "WallMass":
        return _parse_option(cls, value, "wall_mass", WALL_MASSES)


@dataclasses.dataclass(frozen=True)
class Features:
    """What a model needs compiled: kernels are specialised to these flags at build time.

    A scene that does not use a feature pays nothing for it: ``friction=False`` (every mu = 0) allocates no
    tangential history and compiles no tangential force; ``tangential_damping=False`` (every gamma_t = 0)
    compiles no tangential dashpot; ``moving_walls=False`` allocates no wall-motion control and evaluates no
    motion law; ``wall_particles`` and ``planes`` drop their loops when absent. ``slot_major`` is the layout of
    the per-slot neighbour arrays: slot k of grain i at ``k * N + i`` on CUDA (consecutive threads read
    consecutive words) and at ``i * K + k`` on the CPU (one grain's slots share cache lines). ``half_list``:
    each pair is listed once, by its lower grain index, evaluated once and its reaction scattered to the partner
    (LAMMPS ``newton_pair on``; the CPU default, half the pair work, and still deterministic since its kernels
    are one task that loops the grains in index order); otherwise every grain lists all its partners and gathers its own
    force without atomics (the CUDA path, bitwise reproducible in parallel). ``contact_scheme``: where the contact
    law's velocity terms sit in time (:class:`ContactScheme`); ``SECOND_ORDER`` only where the scene has a
    dashpot or friction (the default compiles none of it). ``wall_mass``: the m_eff of a grain-wall-particle
    contact (:class:`WallMass`); ``PARTICLE`` only where the model has wall particles (the default compiles the
    grain's mass, as before the option). ``waveforms``: the kinds of wall motion the model's worlds may follow
    (:mod:`warpgran.waveforms`, the protocol lab), sorted; empty (the default) is the scene's sine alone, through
    ``Control.set_vibration``, compiled as before waveforms existed. ``wall_costs``: accumulate the walls' work
    on the grains and their motion's acceleration and speed per world (:class:`warpgran.walls.WallCost`).
    """

    precision: Precision
    friction: bool
    tangential_damping: bool
    moving_walls: bool
    wall_particles: bool
    planes: bool
    slot_major: bool = True
    half_list: bool = False
    contact_scheme: ContactScheme = ContactScheme.LAMMPS
    wall_mass: WallMass = WallMass.FROZEN
    waveforms: tuple = ()
    wall_costs: bool = False


@functools.lru_cache(maxsize=None)
def model_arrays_type(features: "Features"):
    """The ``wp.struct`` that carries a model's device arrays into kernels (one argument instead of 17);
    field meanings as in :class:`Model`. Kernels take it first, as ``m``, and only ever read it."""
    s_t, vec2 = features.precision.scalar, features.precision.vec2
    pvec2 = features.precision.position_vec2
    vec5 = wp.types.vector(5, s_t)

    @wp.struct
    class ModelArrays:
        grain_radius: wp.array(dtype=s_t)
        grain_mass: wp.array(dtype=s_t)
        grain_material: wp.array(dtype=wp.int32)
        grain_world: wp.array(dtype=wp.int32)
        wall_position: wp.array(dtype=pvec2)
        wall_radius: wp.array(dtype=s_t)
        wall_material: wp.array(dtype=wp.int32)
        wall_world: wp.array(dtype=wp.int32)
        wall_moving: wp.array(dtype=wp.int32)
        wall_mass: wp.array(dtype=s_t)
        plane_point: wp.array(dtype=pvec2)
        plane_normal: wp.array(dtype=vec2)
        plane_material: wp.array(dtype=wp.int32)
        pair_params: wp.array(dtype=vec5)
        material_count: int
        world_count: int
        gravity: vec2

    return ModelArrays


def state_arrays_type(features: "Features"):
    """The ``wp.struct`` that carries a :class:`State`'s arrays (x, v, omega, f, torque) into kernels
    (``state.arrays``). It depends on the precision alone, so a state fits every kernel of its precision.

    Why a struct: a kernel then takes ``state_in`` and ``state_out`` instead of five arrays each, in an order
    that cannot be mixed up at the launch. The truth-telling rule that goes with it
    (tests/test_kernel_signatures.py): a struct passed as an input (``state_in``) is read only, every field of
    it; an array of it that a kernel must write (the half list's next force accumulators,
    :func:`warpgran.integrate.make_step_kernel`) is passed once more, alone, among the outputs under a name
    that says what it becomes."""
    return _state_arrays_type(features.precision)


@functools.lru_cache(maxsize=None)
def _state_arrays_type(precision: "Precision"):
    s_t, vec2, pvec2 = precision.scalar, precision.vec2, precision.position_vec2

    @wp.struct
    class StateArrays:
        x: wp.array(dtype=pvec2)
        v: wp.array(dtype=vec2)
        omega: wp.array(dtype=s_t)
        f: wp.array(dtype=vec2)
        torque: wp.array(dtype=s_t)

    return StateArrays


def control_arrays_type(features: "Features"):
    """The ``wp.struct`` that carries a :class:`Control`'s arrays (grain_active, wall_active and the vibration's
    amplitude, frequency and start step) into kernels (``control.arrays``); the same type for every model (its
    arrays are int32, float64 and int64 whatever the precision). Read only wherever it is passed: the kernels
    that change ``grain_active`` (:func:`warpgran.events.remove_below`'s and the watch's stop,
    :meth:`warpgran.guards.WorldWatch.stop`) take that array alone among their outputs, as ``grain_active_out``."""
    return _control_arrays_type()


@functools.lru_cache(maxsize=None)
def _control_arrays_type():
    @wp.struct
    class ControlArrays:
        grain_active: wp.array(dtype=wp.int32)
        wall_active: wp.array(dtype=wp.int32)
        vibration_amplitude: wp.array(dtype=wp.float64)
        vibration_frequency: wp.array(dtype=wp.float64)
        vibration_start_step: wp.array(dtype=wp.int64)
        waveform_kind: wp.array(dtype=wp.int32)
        waveform_params: wp.array(dtype=wp.float64)
        waveform_modes: wp.array(dtype=wp.vec3d)

    return ControlArrays


class _ArrayStruct:
    """A holder of device arrays (its ``ARRAYS``) that kernels take as one ``wp.struct`` (``arrays``, of the type
    :meth:`_struct_type` gives): made on first use, and made again after one of the attributes is replaced by
    another array (assigning into an array keeps it: the struct holds the same array)."""

    ARRAYS: tuple = ()

    def _struct_type(self):
        raise NotImplementedError

    def __setattr__(self, key, value):
        object.__setattr__(self, key, value)
        if key in self.ARRAYS:
            object.__setattr__(self, "_arrays", None)

    @property
    def arrays(self):
        if getattr(self, "_arrays", None) is None:
            arrays = self._struct_type()()
            for name in self.ARRAYS:
                setattr(arrays, name, getattr(self, name))
            object.__setattr__(self, "_arrays", arrays)
        return self._arrays


class Model:
    """Immutable description of a batch of worlds; made only by :meth:`ModelBuilder.finalize`. The one change
    it takes is :meth:`replace_grains` (a recycled slot's grains).

    Device arrays (N = ``grain_count`` grains over all worlds, B = ``wall_particle_count``, P = ``plane_count``,
    M = ``material_count``; real arrays in the model's precision, positions in its position precision):

    * ``grain_radius`` (N,) length; ``grain_mass`` (N,) mass (the inertia is 0.4 m R^2);
      ``grain_material`` (N,) int32; ``grain_world`` (N,) int32.
    * ``wall_position`` (B,) vec2, rest position of each frozen wall particle (its motion law adds to it);
      ``wall_radius`` (B,); ``wall_material`` (B,) int32; ``wall_world`` (B,) int32;
      ``wall_moving`` (B,) int32, 1 where the particle follows its world's vibration (only with moving walls);
      ``wall_mass`` (B,) mass of each wall particle, the m_w of m_eff = m m_w / (m + m_w) (only with
      :attr:`WallMass.PARTICLE`; ``wall_mass_np`` holds it in every model).
    * ``plane_point`` (P,) vec2, a point on each flat wall; ``plane_normal`` (P,) vec2, unit normal pointing
      into the grains' side; ``plane_material`` (P,) int32. Planes are shared by all worlds.
    * ``pair_params`` (M*M,) vec5 (kn, kt, gamma_n, gamma_t, mu) of material pair (a, b) at row a*M + b.

    ``arrays``: the same device arrays in one ``wp.struct`` (:func:`model_arrays_type`) for kernels.

    Host attributes: ``gravity`` (gx, gy) acceleration; ``domain`` (xmin, ymin, xmax, ymax) of the neighbour
    grid of every world; ``features``; ``device``; and numpy copies ``*_np`` of the geometry for analysis.
    """

    FIELDS = ("device", "features", "world_count", "grain_count", "wall_particle_count", "plane_count",
              "material_count", "gravity", "domain", "grain_radius", "grain_mass", "grain_material", "grain_world",
              "wall_position", "wall_radius", "wall_material", "wall_world", "wall_moving", "wall_mass", "plane_point",
              "plane_normal", "plane_material", "pair_params", "grain_radius_np", "grain_mass_np", "grain_world_np",
              "grain_material_np", "wall_position_np", "wall_radius_np", "wall_world_np", "wall_material_np",
              "wall_moving_np", "wall_mass_np", "plane_point_np", "plane_normal_np", "plane_material_np",
              "pair_params_np", "arrays", "_initial", "_vibration", "waveform_mode_capacity")
    """Every attribute a Model has (the docstring above says what each holds); the builder gives all of them."""

    def __init__(self, **fields):
        if set(fields) != set(self.FIELDS):
            missing, unknown = set(self.FIELDS) - set(fields), set(fields) - set(self.FIELDS)
            raise TypeError(f"Model fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    def __setattr__(self, key, value):
        raise AttributeError(f"Model is immutable (tried to set {key!r}); build a new one with ModelBuilder")

    def replace_grains(self, start: int, *, radius, mass, material) -> None:
        """The one change a model takes after it is built: new per-grain properties (radius, mass, material,
        each (n,)) for grains ``start .. start + n - 1``, when a recycled slot of a batch takes another clogged
        state (:func:`warpgran.pool.load_state`). The device arrays and their numpy copies change together;
        kernels (captured graphs included: they hold the arrays, not their values) read them at their next
        launch, so call it between steps only. Worlds, counts, walls and materials' parameters stay as built."""
        radius, mass = np.asarray(radius, dtype=np.float64), np.asarray(mass, dtype=np.float64)
        material = np.asarray(material, dtype=np.int32)
        n = radius.size
        if not (mass.size == n and material.size == n and 0 <= start and start + n <= self.grain_count):
            raise ConfigError(f"replace_grains: {n} radii, {mass.size} masses and {material.size} materials for "
                              f"grains {start} .. {start + n - 1} of {self.grain_count}")
        npf = self.precision.numpy
        self.grain_radius[start:start + n].assign(radius.astype(npf))
        self.grain_radius_np[start:start + n] = radius
        self.grain_mass[start:start + n].assign(mass.astype(npf))
        self.grain_mass_np[start:start + n] = mass
        self.grain_material[start:start + n].assign(material)
        self.grain_material_np[start:start + n] = material

    @property
    def precision(self) -> Precision:
        return self.features.precision

    def state(self) -> "State":
        """A new :class:`State` holding the builder's initial positions, velocities and spins."""
        return State(self, self._initial)

    def control(self) -> "Control":
        """A new :class:`Control`: every grain active, walls at the builder's vibration settings."""
        return Control(self)


class State(_ArrayStruct):
    """Time-varying grain data of all worlds (leapfrog storage, see :mod:`warpgran.integrate`).

    * ``x`` (N,) vec2 (position precision, :class:`Precision`), position at time t;
    * ``v`` (N,) vec2, velocity at t - dt/2; ``omega`` (N,) angular velocity about z at t - dt/2;
    * ``f`` (N,) vec2, total force at t - dt (contacts, walls and gravity); ``torque`` (N,) about z at t - dt.

    This is LAMMPS ``fix nve/sphere`` (velocity Verlet) stored at the half step: its full-step velocity at
    t - dt is ``v - dt/2 f / m`` (:func:`warpgran.integrate.full_step`).

    ``arrays``: the five arrays in one ``wp.struct`` (:func:`state_arrays_type`) for kernels, made on first use
    and made again after any of the five attributes is replaced by another array (assigning into an array, as
    :meth:`assign` does, keeps it).
    """

    ARRAYS = ("x", "v", "omega", "f", "torque")

    def __init__(self, model: Model, initial: dict | None = None):
        self.model = model
        p = model.precision
        n = model.grain_count
        dev = model.device
        if initial is None:
            self.x = wp.zeros(n, dtype=p.position_vec2, device=dev)
            self.v = wp.zeros(n, dtype=p.vec2, device=dev)
            self.omega = wp.zeros(n, dtype=p.scalar, device=dev)
        else:
            self.x = wp.array(initial["x"].astype(p.position_numpy), dtype=p.position_vec2, device=dev)
            self.v = wp.array(initial["v"].astype(p.numpy), dtype=p.vec2, device=dev)
            self.omega = wp.array(initial["omega"].astype(p.numpy), dtype=p.scalar, device=dev)
        self.f = wp.zeros(n, dtype=p.vec2, device=dev)
        self.torque = wp.zeros(n, dtype=p.scalar, device=dev)

    def _struct_type(self):
        return state_arrays_type(self.model.features)

    def assign(self, other: "State") -> None:
        """Copy every array of ``other`` into this state (same model)."""
        for name in self.ARRAYS:
            wp.copy(getattr(self, name), getattr(other, name))


class Control(_ArrayStruct):
    """Inputs that drive the worlds: which grains are active, and how the moving walls vibrate.

    * ``grain_active`` (N,) int32: 0 for a grain that has left (every kernel skips it, it is in no
      neighbour list and its state is frozen).
    * ``wall_active`` (B,) int32: 0 for a wall particle that was removed (an opened lid): it is in no
      neighbour list from the next rebuild of its world on.
    * With moving walls only: ``vibration_amplitude`` (R,) float64, A; ``vibration_frequency`` (R,) float64,
      f; ``vibration_start_step`` (R,) int64, n0, the step index at which the world's vibration has phase 0.
      Moving wall particles of world w sit at y = y0 + A sin(2 pi f (n - n0) dt) with v_y = 2 pi f A cos(2 pi f
      (n - n0) dt) at step n (LAMMPS ``fix move wiggle``; :mod:`warpgran.walls`). The start is a whole step
      index, not a time: the phase is a function of the whole steps since the start (so that a replica started
      at any step of any batch sees the same wall motion bit for bit), and a start held as a time would have to
      be rounded back to steps, with dt, in every tabulation. Arrays of length 1 apply to every world.

    ``arrays``: the same arrays in one ``wp.struct`` (:func:`control_arrays_type`) for kernels, made on first use
    and made again after an attribute is replaced by another array (:meth:`set_vibration` and
    :meth:`deactivate` assign into the arrays and keep it).
    """

    ARRAYS = ("grain_active", "wall_active", "vibration_amplitude", "vibration_frequency", "vibration_start_step",
              "waveform_kind", "waveform_params", "waveform_modes")

    def __init__(self, model: Model):
        self.model = model
        self.grain_active = wp.ones(model.grain_count, dtype=wp.int32, device=model.device)
        self.wall_active = wp.ones(max(1, model.wall_particle_count), dtype=wp.int32, device=model.device)
        if model.features.moving_walls:
            vib = model._vibration
            if model.features.waveforms:  # set_waveform sets each world's bound and start: one entry per world
                vib = {k: np.broadcast_to(v, (model.world_count,)).copy() for k, v in vib.items()}
            self.vibration_amplitude = wp.array(vib["amplitude"], dtype=wp.float64, device=model.device)
            self.vibration_frequency = wp.array(vib["frequency"], dtype=wp.float64, device=model.device)
            self.vibration_start_step = wp.array(vib["start_step"], dtype=wp.int64, device=model.device)
        else:
            self.vibration_amplitude = None
            self.vibration_frequency = None
            self.vibration_start_step = None
        # waveforms (the lab): every world at rest until set_waveform; one-entry dummies without waveforms
        from .waveforms import PARAM_COUNT

        lab = bool(model.features.waveforms)
        r = model.world_count if lab else 1
        self.waveform_kind = wp.zeros(r, dtype=wp.int32, device=model.device)
        self.waveform_params = wp.zeros(r * PARAM_COUNT, dtype=wp.float64, device=model.device)
        self.waveform_modes = wp.zeros(max(1, r * model.waveform_mode_capacity), dtype=wp.vec3d, device=model.device)

    def _struct_type(self):
        return control_arrays_type(self.model.features)

    def set_vibration(self, amplitude, frequency, start_step=0) -> None:
        """Set per-world vibration: ``amplitude`` A, ``frequency`` f and ``start_step`` n0, the step index at which
        the vibration has phase 0 (whole numbers, as integers or floats with no fraction); each a scalar or an
        array of length 1 or ``world_count``."""
        if not self.model.features.moving_walls:
            raise ConfigError("set_vibration: this model has no moving wall particles (add them with moving=True)")
        if self.model.features.waveforms:
            raise ConfigError("set_vibration: this model's walls follow waveforms: use set_waveform")
        vib = _vibration_arrays(self.model.world_count, amplitude, frequency, start_step)
        self.vibration_amplitude.assign(vib["amplitude"])
        self.vibration_frequency.assign(vib["frequency"])
        self.vibration_start_step.assign(vib["start_step"])

    def set_waveform(self, world: int, waveform, *, start_step: int, fill_seed: int = 0) -> None:
        """World ``world``'s walls follow ``waveform`` (:class:`~warpgran.waveforms.Waveform`, its kind compiled
        into the model: ``Features.waveforms``) from step ``start_step`` on (t = 0 there); ``fill_seed`` picks
        the noise realisation; ``waveform`` None stops the walls (amplitude 0). ``vibration_amplitude`` becomes
        the world's bound on |y| (:meth:`~warpgran.waveforms.Waveform.excursion`), which the neighbour check
        uses."""
        from .waveforms import PARAM_COUNT, WaveformKind

        kinds = self.model.features.waveforms
        if not kinds:
            raise ConfigError("set_waveform: this model was built without waveforms (finalize(waveforms=...))")
        w = int(world)
        if not 0 <= w < self.model.world_count:
            raise ConfigError(f"set_waveform: world = {w}: allowed range is 0 .. {self.model.world_count - 1}")
        if waveform is None:  # kind -1: no compiled branch matches, the walls rest at y = 0
            params, kind, excursion, modes = np.zeros(PARAM_COUNT), -1, 0.0, None
        else:
            if waveform.kind.value not in kinds:
                raise ConfigError(f"set_waveform: kind {waveform.kind.value!r} is not compiled into this model "
                                  f"(it has {', '.join(kinds)})")
            params, kind = waveform.device_params(), waveform.kind.code
            excursion = waveform.excursion(fill_seed)
            modes = waveform.noise_modes(fill_seed) if waveform.kind is WaveformKind.NOISE else None
        cap = self.model.waveform_mode_capacity
        if modes is not None:
            if len(modes) > cap:
                raise ConfigError(f"set_waveform: {len(modes)} noise modes; the model holds {cap} per world")
            self.waveform_modes[w * cap: w * cap + len(modes)].assign(
                np.ascontiguousarray(modes, dtype=np.float64).reshape(-1, 3))
        start = _vibration_arrays(1, 0.0, 0.0, start_step)["start_step"]
        self.waveform_params[w * len(params): (w + 1) * len(params)].assign(params)
        self.waveform_kind[w: w + 1].fill_(int(kind))
        self.vibration_amplitude[w: w + 1].fill_(float(excursion))
        self.vibration_start_step[w: w + 1].fill_(int(start[0]))

    def deactivate(self, grains) -> None:
        """Mark grains (indices) as gone before a run starts; during a run use
        :meth:`warpgran.simulate.Simulator.deactivate`, which also rebuilds their worlds' neighbour lists."""
        grains = _check.indices("deactivate grains", grains, self.model.grain_count, "grains")
        active = self.grain_active.numpy()
        active[grains] = 0
        self.grain_active.assign(active)


def _per_world(name: str, value, world_count: int, lo: float, hi: float) -> np.ndarray:
    arr = np.atleast_1d(_check.floats(name, value))
    if arr.ndim != 1:
        raise ConfigError(f"{name}: shape {arr.shape} given; allowed are a scalar or one value per world (length 1 "
                          f"or world_count = {world_count})")
    if arr.shape[0] not in (1, world_count):
        raise ConfigError(f"{name}: length {arr.shape[0]} given; allowed lengths are 1 and world_count = {world_count}")
    bad = ~np.isfinite(arr) | (arr < lo) | (arr > hi)
    if bad.any():
        raise ConfigError(f"{name} = {float(arr[bad][0])!r}: allowed range is [{lo}, {hi}]")
    return arr


def _vibration_arrays(world_count, amplitude, frequency, start_step):
    # |n0| < 2^53: the tabulation forms (n - n0) in float64 (warpgran.walls), exactly below that
    start = _per_world("vibration start_step", start_step, world_count, -2.0**53, 2.0**53)
    whole = np.round(start)
    if (whole != start).any():
        raise ConfigError(f"vibration start_step = {float(start[whole != start][0])!r}: must be a whole step index")
    return {
        "amplitude": _per_world("vibration amplitude", amplitude, world_count, 0.0, math.inf),
        "frequency": _per_world("vibration frequency", frequency, world_count, 0.0, math.inf),
        "start_step": whole.astype(np.int64),
    }


def _positions(name: str, value) -> np.ndarray:
    """Positions (n, 2) of finite numbers (an empty sequence: none), else one line naming ``name``."""
    pos = _check.floats(name, value)
    if pos.size == 0:
        return np.zeros((0, 2))
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ConfigError(f"{name}: shape {pos.shape} given; must be (n, 2), one (x, y) row per particle")
    _finite(name, pos)
    return pos


def _velocities(name: str, value, n: int) -> np.ndarray:
    """Velocities (n, 2), or one (2,) or (1, 2) for all n, of finite numbers."""
    vel = _check.floats(name, value)
    if not (vel.ndim in (1, 2) and vel.shape[-1] == 2 and (vel.ndim == 1 or vel.shape[0] in (1, n))):
        allowed = f"({n}, 2), (1, 2) and (2,)" if n != 1 else "(1, 2) and (2,)"
        raise ConfigError(f"{name}: shape {vel.shape} given for {n} grains; allowed are {allowed}")
    vel = np.broadcast_to(vel, (n, 2)).copy()
    _finite(name, vel)
    return vel


def _finite(name: str, values: np.ndarray) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        k = np.argwhere(bad)[0]
        where = f"[{k[0]}]" if len(k) == 1 else f"[{k[0]}, {k[1]}]" if len(k) == 2 else ""
        raise ConfigError(f"{name}{where} = {float(values[tuple(k)])!r}: must be finite")


def _positive(name: str, values: np.ndarray) -> None:
    bad = ~np.isfinite(values) | (values <= 0.0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ConfigError(f"{name}[{k}] = {float(values[k])!r}: must be finite and > 0")


def _device(device):
    """The Warp device ``device`` names ("cpu", "cuda", "cuda:N", a Device or None), else one line saying what is
    allowed here."""
    try:
        return wp.get_device(device)
    except (ValueError, RuntimeError, TypeError):
        pass
    n = wp.get_cuda_device_count() if wp.is_cuda_available() else 0
    here = f"this machine has cuda:0 .. cuda:{n - 1}" if n else "this machine has no CUDA device"
    raise ConfigError(f"device = {_check.shown(device)}: allowed are 'cpu' and 'cuda' or 'cuda:N' ({here})")


def _domain(domain) -> tuple:
    """``domain`` as (xmin, ymin, xmax, ymax), four finite numbers with finite extents xmax - xmin > 0 and
    ymax - ymin > 0, else one line."""
    d = _check.floats("domain", domain)
    shown = tuple(d.tolist()) if d.ndim == 1 else _check.shown(domain)
    if d.shape != (4,):
        raise ConfigError(f"domain = {shown}: must be four numbers (xmin, ymin, xmax, ymax)")
    with np.errstate(over="ignore"):  # an extent past the float range is refused below as not finite
        extent = d[2:] - d[:2]
    if not (np.isfinite(d).all() and np.isfinite(extent).all() and (extent > 0.0).all()):
        raise ConfigError(f"domain = {shown}: must be (xmin, ymin, xmax, ymax), finite, with xmax > xmin and "
                          "ymax > ymin")
    return tuple(float(v) for v in d)


def deep_grain_overlap(gx, gr, gworld):
    """The first pair of grains of one world each of which overlaps the other by more than the smaller radius,
    R_i + R_j - |x_i - x_j| > min(R_i, R_j) (that is |x_i - x_j| < max(R_i, R_j): the smaller one's centre lies
    inside the larger; two grains at one position are such a pair), first by world id, then the lower index i,
    then the higher j, as ``(i, j, overlap)`` with i < j; None if there is none. Grains ``gx`` (n, 2), ``gr``
    (n,), ``gworld`` (n,). Such a pair is no state a run can start from: the contact law's normal at d -> 0 is
    undefined (two coincident grains give NaN positions within steps) and the repulsion is far beyond any
    stable time step.

    The grains are binned per world in square cells a little wider than the largest radius (a pair closer than
    max(R_i, R_j) lies in neighbouring cells, with room for rounding), sorted by cell; each grain's candidates are
    the later grains of its own cell and the next cell up, and the three cells of the next column, two ranges of
    the sorted grains found by sorted searches (a half stencil: every pair of neighbouring cells once). The
    candidates are filtered by squared distance with the same margin, and the twin's arithmetic decides on the
    few left. O(n log n) instead of the n^2 / 2 distances of its brute-force twin
    (:func:`warpgran._reference.brute_force_deep_grain_overlap`, which the tests compare it against)."""
    gx = np.asarray(gx, dtype=np.float64)
    gr = np.asarray(gr, dtype=np.float64)
    gworld = np.asarray(gworld, dtype=np.int64)
    n = len(gx)
    if n < 2:
        return None
    cell = 1.01 * float(gr.max())
    x, y = gx[:, 0].copy(), gx[:, 1].copy()  # columns: reductions and gathers on (n, 2) rows are many times slower
    cx = np.floor((x - x.min()) / cell).astype(np.int64) + 1  # a margin of one cell below ...
    cy = np.floor((y - y.min()) / cell).astype(np.int64) + 1
    nx, ny = int(cx.max()) + 2, int(cy.max()) + 2  # ... and above (a column's keys never run into the next one's)
    w0, w1 = int(gworld.min()), int(gworld.max())
    if (w1 - w0 + 1) * nx * ny < 2**62:  # world ids as they are (their order is the key's)
        wid = gworld - w0
    else:  # ids too far apart for one int64 key: their ranks
        wid = np.unique(gworld, return_inverse=True)[1].reshape(-1)
    key = (wid * nx + cx) * ny + cy
    order = np.argsort(key, kind="stable")
    sk = key[order]
    xs, ys = x[order], y[order]
    own = np.arange(n)
    cells = int(sk[-1]) + ny + 3
    if cells <= 8 * n:  # start of every cell key (begin[k]: the grains with key < k), by counting
        begin = np.zeros(cells + 1, dtype=np.int64)
        np.cumsum(np.bincount(sk, minlength=cells), out=begin[1:])

        def start(k):
            return begin[k]
    else:  # sparse keys (far apart worlds or grains): binary searches
        def start(k):
            return np.searchsorted(sk, k, side="left")
    # range 1: the later grains of the own cell and all of the cell above (keys k and k + 1, consecutive);
    # range 2: the cells (ix + 1, iy - 1 .. iy + 1) of the next column (keys k + ny - 1 .. k + ny + 1)
    first = [own + 1, start(sk + (ny - 1))]
    end = [start(sk + 2), start(sk + (ny + 2))]
    a, b = [], []
    for f, e in zip(first, end):
        count = e - f
        rep = np.repeat(own, count)
        a.append(rep)
        b.append(np.repeat(f - np.cumsum(count) + count, count) + np.arange(len(rep)))
    a, b = np.concatenate(a), np.concatenate(b)
    dx, dy = xs[a] - xs[b], ys[a] - ys[b]
    near = np.flatnonzero(dx * dx + dy * dy < cell * cell)
    if near.size == 0:
        return None
    i, j = order[a[near]], order[b[near]]
    i, j = np.minimum(i, j), np.maximum(i, j)
    overlap = gr[i] + gr[j] - np.linalg.norm(gx[i] - gx[j], axis=-1)  # the twin's arithmetic
    bad = np.flatnonzero(overlap > np.minimum(gr[i], gr[j]))
    if bad.size == 0:
        return None
    first = bad[np.lexsort((j[bad], i[bad], gworld[i[bad]]))[0]]
    return int(i[first]), int(j[first]), float(overlap[first])


def deep_wall_overlap(gx, gr, gworld, wx, wr, wworld):
    """The first grain whose centre lies inside a wall particle of its world: the pair (i, j) with overlap
    R_i + R_j - |x_i - x_j| > R_i (that is |x_i - x_j| < R_j), first by world id, then grain index, then wall
    index, as ``(i, j, overlap)``; None if there is none. Grains ``gx`` (n, 2), ``gr`` (n,), ``gworld`` (n,);
    wall particles ``wx``, ``wr``, ``wworld`` alike.

    The wall particles are binned per world in square cells a little wider than the largest wall radius, so a
    grain's candidates are the wall particles of the 3 x 3 cells around its own, found by a sorted search:
    O((n + m) log m) instead of the n x m distances of its brute-force twin
    (:func:`warpgran._reference.brute_force_deep_wall_overlap`, which the tests compare it against). A batch of
    1000 settled paper hoppers (1.6e6 grains, 1.04e5 wall particles) is checked in about 0.5 s on one core,
    where the pairwise check took most of a 9.2 s build (docs/performance.md)."""
    gx, wx = np.asarray(gx, dtype=np.float64), np.asarray(wx, dtype=np.float64)
    gr, wr = np.asarray(gr, dtype=np.float64), np.asarray(wr, dtype=np.float64)
    gworld, wworld = np.asarray(gworld, dtype=np.int64), np.asarray(wworld, dtype=np.int64)
    if len(wx) == 0 or len(gx) == 0:
        return None
    cell = 1.01 * float(wr.max())  # any pair with |d| < R_j lies in neighbouring cells, with room for rounding
    # per column: a reduction over the rows of an (n, 2) array is many times slower (the same values)
    lo = np.array([min(gx[:, k].min(), wx[:, k].min()) for k in (0, 1)])
    hi = np.array([max(gx[:, k].max(), wx[:, k].max()) for k in (0, 1)])
    nx, ny = (np.floor((hi - lo) / cell).astype(np.int64) + 3)
    worlds = np.union1d(gworld, wworld)

    def key(world, ix, iy):  # cells of one world are contiguous; a margin of one cell on every side
        return (np.searchsorted(worlds, world) * nx + ix) * ny + iy

    wcell = np.floor((wx - lo) / cell).astype(np.int64) + 1
    wkey = key(wworld, wcell[:, 0], wcell[:, 1])
    order = np.argsort(wkey, kind="stable")
    sorted_key = wkey[order]
    gkey = key(gworld, *(np.floor((gx[:, k] - lo[k]) / cell).astype(np.int64) + 1 for k in (0, 1)))
    gorder = np.argsort(gkey, kind="stable")  # sorted queries: the searches below walk memory in order
    gkey = gkey[gorder]
    grains, walls = [], []
    for dx in (-1, 0, 1):
        # cells (ix + dx, iy - 1 .. iy + 1) have consecutive keys: one range of the sorted wall keys each, the same
        # shift for every grain, so the queries stay sorted
        k = gkey + dx * ny
        first = np.searchsorted(sorted_key, k - 1, side="left")
        count = np.searchsorted(sorted_key, k + 1, side="right") - first
        i = np.repeat(gorder, count)
        offset = np.arange(len(i)) - np.repeat(np.cumsum(count) - count, count)
        grains.append(i)
        walls.append(order[np.repeat(first, count) + offset])
    i, j = np.concatenate(grains), np.concatenate(walls)
    overlap = gr[i] + wr[j] - np.linalg.norm(gx[i] - wx[j], axis=-1)  # the twin's arithmetic
    bad = np.flatnonzero(overlap > gr[i])
    if bad.size == 0:
        return None
    first = bad[np.lexsort((j[bad], i[bad], gworld[i[bad]]))[0]]
    return int(i[first]), int(j[first]), float(overlap[first])


class ModelBuilder:
    """Collects grains, wall particles, planes and materials, checks them, and makes a :class:`Model`.

    Every ``add_*`` call is checked at once (radius > 0, known material and world ids); :meth:`finalize`
    checks what needs the whole picture (grains overlapping a wall by more than their radius) before
    allocating anything on the device.
    """

    def __init__(self, *, materials: MaterialTable, world_count: int = 1, gravity=(0.0, -1.0)):
        world_count = _check.integer("world_count", world_count, 1, _check.INT32_MAX)
        g = _check.floats("gravity", gravity)
        if g.shape != (2,) or not np.isfinite(g).all():
            raise ConfigError(f"gravity = {gravity!r}: must be two finite numbers (gx, gy)")
        self.materials = materials
        self.world_count = world_count
        self.gravity = g
        self._grains: list[dict[str, np.ndarray]] = []
        self._walls: list[dict[str, np.ndarray]] = []
        self._grain_total = self._wall_total = 0  # the next index (a sum over the lists per call would be quadratic)
        self._planes: list[tuple[np.ndarray, np.ndarray, int]] = []
        self._vibration = None

    # -- grains ---------------------------------------------------------------------------------------------
    def add_grains(self, *, world, positions, radii, masses=None, density=None, velocities=None, omega=None,
                   material=0) -> np.ndarray:
        """Add grains; returns their indices.

        ``positions`` (n, 2); ``radii`` (n,) or scalar; ``masses`` (n,) or scalar, or ``density`` (mass per
        volume of a sphere, m = density 4/3 pi R^3); by default m = (R / 0.5)^3 (small grain d1 = 1 has M = 1,
        SPEC §1). ``velocities`` (n, 2) (or one (2,) for all), ``omega`` (n,) default 0; ``world`` and
        ``material`` scalars or (n,), integers (or floats with no fraction) in range. Every value must be a finite
        number (no strings, no bools) and every array of its shape: each refusal is one ConfigError naming the
        argument.
        """
        pos = _positions("grain positions", positions)
        n = pos.shape[0]
        rad = _check.per_item("grain radius", radii, n)
        _positive("grain radius", rad)
        if masses is not None and density is not None:
            raise ConfigError("add_grains: give masses or density, not both")
        if masses is not None:
            mass = _check.per_item("grain mass", masses, n)
        elif density is not None:
            rho = _check.per_item("grain density", density, n)
            _positive("grain density", rho)
            mass = rho * 4.0 / 3.0 * np.pi * rad**3
        else:
            mass = (rad / 0.5) ** 3
        _positive("grain mass", mass)
        vel = np.zeros((n, 2)) if velocities is None else _velocities("grain velocities", velocities, n)
        spin = np.zeros(n) if omega is None else _check.per_item("grain omega", omega, n)
        _finite("grain omega", spin)
        worlds = self._check_worlds(world, n)
        mats = _check.ids("grain material id", material, n, self.materials.count, unknown=True)
        start = self._grain_total
        self._grain_total += len(rad)
        self._grains.append(dict(x=pos, v=vel, omega=spin, radius=rad, mass=mass, world=worlds, material=mats))
        return np.arange(start, start + n)

    def add_grain(self, *, world=0, x, y, radius, mass=None, vx=0.0, vy=0.0, omega=0.0, material=0) -> int:
        """Add one grain (see :meth:`add_grains`); returns its index."""
        return int(self.add_grains(world=world, positions=[[x, y]], radii=radius,
                                   masses=None if mass is None else [mass], velocities=[[vx, vy]],
                                   omega=[omega], material=material)[0])

    # -- walls ----------------------------------------------------------------------------------------------
    def add_wall_particles(self, *, world, positions, radii, material=0, moving=False, masses=None) -> np.ndarray:
        """Add wall particles (never integrated: they stay at rest or follow a prescribed motion). A grain touching
        one has m_eff = m_grain (LAMMPS ``fix freeze``), or with ``finalize(wall_mass="particle")`` m_eff = m_grain
        m_w / (m_grain + m_w) (LAMMPS ``fix move`` alone; :class:`WallMass`), m_w = ``masses`` ((n,) or scalar;
        by default (R / 0.5)^3, d^3 like a grain's). ``moving=True`` makes them follow their world's vibration
        (:class:`Control`). ``positions`` (n, 2); ``radii``, ``masses``, ``world`` and ``material`` scalars or
        (n,), checked as in :meth:`add_grains`; ``moving`` a bool."""
        pos = _positions("wall particle positions", positions)
        n = pos.shape[0]
        rad = _check.per_item("wall particle radius", radii, n, "wall particles")
        _positive("wall particle radius", rad)
        if masses is None:
            mass = (rad / 0.5) ** 3
        else:
            mass = _check.per_item("wall particle mass", masses, n, "wall particles")
        _positive("wall particle mass", mass)
        mats = _check.ids("wall particle material id", material, n, self.materials.count, unknown=True)
        if not isinstance(moving, (bool, np.bool_)):
            raise ConfigError(f"wall particle moving = {_check.shown(moving)}: must be True or False")
        worlds = self._check_worlds(world, n)
        start = self._wall_total
        self._wall_total += n
        self._walls.append(dict(x=pos, radius=rad, world=worlds, material=mats,
                                moving=np.full(n, 1 if moving else 0), mass=mass))
        return np.arange(start, start + n)

    def add_plane(self, *, point, normal, material=0) -> int:
        """Add a flat wall shared by all worlds: the line through ``point`` with unit ``normal`` (pointing to the
        grains' side). LAMMPS ``fix wall/gran hertz/history`` semantics: R_eff = R_grain, m_eff = m_grain, one
        tangential history per grain and plane."""
        p = _check.floats("plane point", point)
        nrm = _check.floats("plane normal", normal)
        if p.shape != (2,) or nrm.shape != (2,) or not (np.isfinite(p).all() and np.isfinite(nrm).all()):
            raise ConfigError(f"plane point = {point!r}, normal = {normal!r}: must be two finite numbers each")
        length = float(np.hypot(*nrm))
        if length == 0.0:
            raise ConfigError("plane normal = (0, 0): must be non-zero")
        self._planes.append((p, nrm / length, _check.ids("plane material id", material, None, self.materials.count,
                                                          unknown=True)))
        return len(self._planes) - 1

    def set_vibration(self, *, amplitude, frequency, start_step=0) -> None:
        """Initial vibration of moving wall particles per world: amplitude A, frequency f and the step index
        ``start_step`` at which the phase is 0 (see :class:`Control`)."""
        self._vibration = _vibration_arrays(self.world_count, amplitude, frequency, start_step)

    def _check_worlds(self, world, n):
        return _check.ids("world id", world, n, self.world_count)

    # -- finalize -------------------------------------------------------------------------------------------
    def _gather(self, parts, key, shape, dtype):
        if not parts:
            return np.zeros(shape, dtype=dtype)
        return np.concatenate([p[key] for p in parts]).astype(dtype)

    def finalize(self, device=None, *, precision=DEFAULT_PRECISION, domain=None, pair_list=None,
                 slot_major: bool | None = None, contact_scheme=DEFAULT_CONTACT_SCHEME,
                 wall_mass=DEFAULT_WALL_MASS, waveforms=(), wall_costs: bool = False,
                 waveform_modes: int = 0) -> Model:
        """Check everything and make the :class:`Model` on ``device`` (``"cpu"``, ``"cuda"``, or None for
        Warp's default). ``domain`` = (xmin, ymin, xmax, ymax) of the neighbour grid of each world; by default
        the bounding box of all grains and wall particles (grains that later leave it are still found, but
        are binned into the border cells). ``pair_list`` "half" (CPU only) or "full"; by default half on the
        CPU and full on CUDA (see :class:`Features`). ``slot_major``: the per-slot storage layout, by default
        slot-major on CUDA and grain-major on the CPU; the CUDA layout can be chosen on the CPU to test it.
        ``precision``: a :class:`Precision` or its value, by default the package's one default
        (:data:`warpgran.precision.DEFAULT_PRECISION`, float64, which says why). ``contact_scheme``: a
        :class:`ContactScheme` or its value (default LAMMPS's). ``wall_mass``: a :class:`WallMass` or its value,
        the m_eff of a grain-wall-particle contact (default ``"frozen"``, m_eff = m_grain). ``waveforms``: the
        wall-motion kinds to compile (names of :class:`~warpgran.waveforms.WaveformKind`; the lab), with room for
        ``waveform_modes`` noise modes per world; ``wall_costs``: accumulate the walls' cost (see
        :class:`Features`). Both need moving wall particles."""
        prec = Precision.parse(precision)
        scheme = ContactScheme.parse(contact_scheme)
        wall_reading = WallMass.parse(wall_mass)
        dev = _device(device)
        if pair_list is None:
            pair_list = "full" if dev.is_cuda else "half"
        if pair_list not in ("half", "full"):
            raise ConfigError(f"pair_list = {pair_list!r}: allowed values are 'half' and 'full'")
        if pair_list == "half" and dev.is_cuda:
            raise ConfigError("pair_list = 'half' needs float atomics on CUDA (not reproducible): use 'full' there")
        g = {k: self._gather(self._grains, k, s, t) for k, s, t in [
            ("x", (0, 2), np.float64), ("v", (0, 2), np.float64), ("omega", (0,), np.float64),
            ("radius", (0,), np.float64), ("mass", (0,), np.float64), ("world", (0,), np.int32),
            ("material", (0,), np.int32)]}
        w = {k: self._gather(self._walls, k, s, t) for k, s, t in [
            ("x", (0, 2), np.float64), ("radius", (0,), np.float64), ("world", (0,), np.int32),
            ("material", (0,), np.int32), ("moving", (0,), np.int32), ("mass", (0,), np.float64)]}
        n = len(g["radius"])
        if n == 0:
            raise ConfigError("the model has no grains: add some with add_grains before finalize")
        table = self.materials.as_array()
        moving = bool(w["moving"].any())
        from .waveforms import MAX_MODES, WaveformKind

        allowed = [k.value for k in WaveformKind]
        bad = [k for k in waveforms if k not in allowed]
        if bad:
            raise ConfigError(f"waveforms = {bad[0]!r}: allowed kinds are {', '.join(allowed)}")
        kinds = tuple(sorted(set(waveforms)))
        if (kinds or wall_costs) and not moving:
            raise ConfigError("waveforms and wall_costs need moving wall particles (add them with moving=True)")
        if wall_costs and not kinds:
            raise ConfigError("wall_costs: needs waveforms (the lab's models); "
                              "the scene's sine has its cost in closed form")
        _check.integer("waveform_modes", waveform_modes, 0, MAX_MODES)
        if moving and self._vibration is None:
            self._vibration = _vibration_arrays(self.world_count, 0.0, 0.0, 0)
        self._check_wall_overlaps(g, w)
        found = deep_grain_overlap(g["x"], g["radius"], g["world"])
        if found is not None:
            i, j, overlap = found
            raise ConfigError(f"grains {i} and {j} (world {g['world'][i]}, at {tuple(g['x'][i].tolist())} and "
                              f"{tuple(g['x'][j].tolist())}) overlap by {overlap:.6g}, more than the smaller radius "
                              f"{min(g['radius'][i], g['radius'][j]):.6g}: one's centre is inside the other")

        mus = self._used_pair_values(g, w, table)
        tangential_damping = bool(((mus[:, 3] > 0.0) & (mus[:, 4] > 0.0)).any())
        friction = bool((mus[:, 4] > 0.0).any())
        if not (friction or (mus[:, 2] > 0.0).any()):
            scheme = ContactScheme.LAMMPS  # no dashpot, no history: both schemes are the same arithmetic
        if len(w["radius"]) == 0:
            wall_reading = WallMass.FROZEN  # no wall particle: nothing to compile
        particle_mass = wall_reading is WallMass.PARTICLE
        features = Features(
            precision=prec,
            friction=friction,
            tangential_damping=tangential_damping,
            moving_walls=moving,
            wall_particles=len(w["radius"]) > 0,
            planes=len(self._planes) > 0,
            slot_major=dev.is_cuda if slot_major is None else bool(slot_major),
            half_list=pair_list == "half",
            contact_scheme=scheme,
            wall_mass=wall_reading,
            waveforms=kinds,
            wall_costs=bool(wall_costs),
        )
        if domain is None:
            lo = np.min(np.vstack([g["x"] - g["radius"][:, None]]
                                  + ([w["x"] - w["radius"][:, None]] if len(w["x"]) else [])), axis=0)
            hi = np.max(np.vstack([g["x"] + g["radius"][:, None]]
                                  + ([w["x"] + w["radius"][:, None]] if len(w["x"]) else [])), axis=0)
            domain = (lo[0], lo[1], hi[0], hi[1])
        domain = _domain(domain)

        s, v2, pv2 = prec.scalar, prec.vec2, prec.position_vec2
        npf, npp = prec.numpy, prec.position_numpy
        planes = self._planes
        plane_point = np.array([p[0] for p in planes], dtype=np.float64).reshape(-1, 2)
        plane_normal = np.array([p[1] for p in planes], dtype=np.float64).reshape(-1, 2)
        plane_material = np.array([p[2] for p in planes], dtype=np.int32)
        vec5 = wp.types.vector(5, s)

        def arr(values, dtype):
            return wp.array(values, dtype=dtype, device=dev)

        fields = dict(
            device=dev,
            features=features,
            world_count=self.world_count,
            grain_count=n,
            wall_particle_count=len(w["radius"]),
            plane_count=len(planes),
            material_count=self.materials.count,
            gravity=tuple(float(c) for c in self.gravity),
            domain=domain,
            grain_radius=arr(g["radius"].astype(npf), s),
            grain_mass=arr(g["mass"].astype(npf), s),
            grain_material=arr(g["material"], wp.int32),
            grain_world=arr(g["world"], wp.int32),
            wall_position=arr(w["x"].astype(npp), pv2),
            wall_radius=arr(w["radius"].astype(npf), s),
            wall_material=arr(w["material"], wp.int32),
            wall_world=arr(w["world"], wp.int32),
            wall_moving=arr(w["moving"], wp.int32) if moving else None,
            wall_mass=arr(w["mass"].astype(npf), s) if particle_mass else None,
            plane_point=arr(plane_point.astype(npp), pv2),
            plane_normal=arr(plane_normal.astype(npf), v2),
            plane_material=arr(plane_material, wp.int32),
            pair_params=arr(table.astype(npf), vec5),
            grain_radius_np=g["radius"], grain_mass_np=g["mass"], grain_world_np=g["world"],
            grain_material_np=g["material"],
            wall_position_np=w["x"], wall_radius_np=w["radius"], wall_world_np=w["world"],
            wall_material_np=w["material"], wall_moving_np=w["moving"], wall_mass_np=w["mass"],
            plane_point_np=plane_point, plane_normal_np=plane_normal, plane_material_np=plane_material,
            pair_params_np=table,
            _initial=dict(x=g["x"], v=g["v"], omega=g["omega"]),
            _vibration=self._vibration,
            waveform_mode_capacity=int(waveform_modes) if kinds else 0,
        )
        arrays = model_arrays_type(features)()
        for name in ("grain_radius", "grain_mass", "grain_material", "grain_world", "wall_position", "wall_radius",
                     "wall_material", "wall_world", "wall_moving", "wall_mass", "plane_point", "plane_normal",
                     "plane_material", "pair_params", "material_count", "world_count"):
            setattr(arrays, name, fields[name])
        arrays.gravity = v2(*fields["gravity"])
        return Model(arrays=arrays, **fields)

    def _used_pair_values(self, g, w, table):
        m = self.materials.count
        grain_mats = np.unique(g["material"])
        partners = set(grain_mats.tolist()) | set(np.unique(w["material"]).tolist()) | {p[2] for p in self._planes}
        rows = [a * m + b for a in grain_mats for b in partners]
        return table[rows]

    def _check_wall_overlaps(self, g, w):
        """A grain overlapping a wall by more than its radius has its centre past the wall: refuse it."""
        for k, (p, nrm, _) in enumerate(self._planes):
            dist = (g["x"] - p) @ nrm
            bad = np.flatnonzero(dist <= 0.0)
            if bad.size:
                i = int(bad[0])
                raise ConfigError(f"grain {i} at {tuple(g['x'][i])} overlaps plane {k} by "
                                  f"{g['radius'][i] - dist[i]:.6g}, more than its radius {g['radius'][i]:.6g}")
        found = deep_wall_overlap(g["x"], g["radius"], g["world"], w["x"], w["radius"], w["world"])
        if found is not None:
            i, j, overlap = found
            raise ConfigError(f"grain {i} overlaps wall particle {j} by {overlap:.6g}, "
                              f"more than its radius {g['radius'][i]:.6g}")
