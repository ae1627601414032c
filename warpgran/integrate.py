"""Velocity Verlet for translation and rotation (LAMMPS ``fix nve/sphere``), fused with the force evaluation.

LAMMPS advances each step as::

    v += dt/2 f/m ; omega += dt/2 tau/I ; x += dt v      (initial_integrate)
    [neighbour check] ; f, tau = forces(x, v, omega)      (pairs with history, walls, gravity; enforce2d)
    v += dt/2 f/m ; omega += dt/2 tau/I                  (final_integrate)

with I = 0.4 m R^2. The final half-kick of step n and the initial half-kick and drift of step n + 1 use the
same force, so one kernel per step does both: it reads the state at x(n), v(n - 1/2), omega(n - 1/2),
evaluates the forces there, applies the two half-kicks in LAMMPS's order (so float64 results match LAMMPS to
rounding) and drifts::

    F = forces(x(n), v(n - 1/2), omega(n - 1/2))
    v(n) = v(n - 1/2) + dt/2 F/m ; v(n + 1/2) = v(n) + dt/2 F/m ; x(n + 1) = x(n) + dt v(n + 1/2)

reading buffer A and writing buffer B (no grain reads a neighbour's updated value). The first launch of a run
is LAMMPS's setup (forces at x(0), v(0) with no history update) followed by one half-kick and the drift.
After it a :class:`~warpgran.model.State` holds x at t = n dt, v and omega at t - dt/2, f and tau at t - dt.
Quasi-2D (``fix enforce2d``) is structural, see :mod:`warpgran.model`.
"""


import functools

import numpy as np
import warp as wp

from .contact import grain_launch_dim, make_contact_force_kernel, make_grain_force
from .model import (SOLID_SPHERE_INERTIA, Control, Features, Model, State, control_arrays_type,
                    model_arrays_type, state_arrays_type)
from .neighbors import neighbor_arrays_type
from .walls import motion_type

__all__ = ["make_kick_drift", "make_step_kernel", "step", "full_step"]


@functools.lru_cache(maxsize=None)
def make_kick_drift(features: Features):
    """``kick_drift(i, f, tau, m, control, state_in, x_ref, dt, kicks, skin, state_out, world_rebuild_out,
    rebuild_any_out, pass_through_out, pass_speed_out)``: the two half-kicks and the drift of grain i (LAMMPS
    order) from ``state_in`` into ``state_out`` (x, v, omega), the neighbour-list validity check that raises its
    world's rebuild flag, and the watch's pass-through record (:class:`warpgran.guards.WorldWatch`).

    Pass-through: two grains can only pass through each other in one step unseen by the force evaluation if
    their relative displacement exceeds R_i + R_j, and |dx_i - dx_j| > R_i + R_j implies |dx_i| > R_i or
    |dx_j| > R_j, so a one-step displacement |x(n+1) - x(n)| = |v dt| above the grain's own radius is a
    sufficient per-grain test (a flat wall or a wall particle, slower by far, is covered alike). It is one
    compare per grain and step, inside the step kernel, so no transient between the watch's checks is missed;
    only where it fires (never in a sound run: at the paper's dt it needs |v| > 5000) does the grain write its
    displacement in radii and its speed to its world's ``pass_through`` and ``pass_speed`` (atomic max,
    order-independent). Positions are x(n) + (v dt) exactly as before: the record changes no trajectory."""
    s_t = features.precision.scalar
    vec2 = features.precision.vec2
    pvec2 = features.precision.position_vec2
    ModelArrays = model_arrays_type(features)
    ControlArrays = control_arrays_type(features)
    StateArrays = state_arrays_type(features)
    moving = features.moving_walls
    inertia = SOLID_SPHERE_INERTIA

    @wp.func
    def kick_drift(i: int, f: vec2, tau: s_t, m: ModelArrays, control: ControlArrays, state_in: StateArrays,
                   x_ref: wp.array(dtype=pvec2), dt: s_t, kicks: int, skin: s_t,
                   state_out: StateArrays, world_rebuild_out: wp.array(dtype=wp.int32),
                   rebuild_any_out: wp.array(dtype=wp.int32), pass_through_out: wp.array(dtype=wp.float64),
                   pass_speed_out: wp.array(dtype=wp.float64)):
        mass = m.grain_mass[i]
        r = m.grain_radius[i]
        dtf = s_t(0.5) * dt
        dtfm = dtf / mass
        dtirotate = (dtf / s_t(inertia)) / (r * r * mass)
        v = state_in.v[i] + f * dtfm
        w = state_in.omega[i] + dtirotate * tau
        if kicks == 2:
            v = v + f * dtfm
            w = w + dtirotate * tau
        dx = v * dt
        x = state_in.x[i] + pvec2(dx)
        state_out.x[i] = x
        state_out.v[i] = v
        state_out.omega[i] = w
        world = m.grain_world[i]
        # the watch's pass-through record: a step longer than the grain's radius (docstring)
        if wp.dot(dx, dx) > r * r:
            wp.atomic_max(pass_through_out, world, wp.float64(wp.length(dx) / r))
            wp.atomic_max(pass_speed_out, world, wp.float64(wp.length(v)))
        # neighbour-list validity: a pair can only have closed by the grains' displacement since the last
        # rebuild plus the wall particles' vibration amplitude (they are binned at rest)
        limit = s_t(0.5) * skin
        if wp.static(moving):
            amp = control.vibration_amplitude[world % control.vibration_amplitude.shape[0]]
            limit = wp.max(s_t(0.0), wp.min(limit, skin - s_t(amp)))
        moved = vec2(x - x_ref[i])
        if wp.dot(moved, moved) > limit * limit:
            wp.atomic_max(world_rebuild_out, world, 1)
            wp.atomic_max(rebuild_any_out, 0, 1)

    return kick_drift


@functools.lru_cache(maxsize=None)
def make_step_kernel(features: Features, max_registers: int | None = None):
    """The fused force + leapfrog kernel for a model's features (see module docstring); ``max_registers``
    caps the registers per thread on CUDA (more resident threads to hide memory latency, at the price of
    spills; docs/performance.md has the measurements).

    ``step_kernel(m, control, state_in, wall_motion, motion_row, dt, kicks, update, skin, neighbors_out,
    state_out, f_next, torque_next, world_rebuild_out, rebuild_any_out, wall_work_out)``: inputs first, outputs last
    (tests/test_kernel_signatures.py checks it), ``state_in`` only read. ``neighbors_out``: the lists, whose
    histories and touching flags the force evaluation updates in place, and the watch's records.

    With a half list (CPU) this is the second of two kernels: the forces have been accumulated into
    ``state_out.f``, ``state_out.torque`` by the contact-force kernel, and this one zeroes ``f_next``,
    ``torque_next``: the arrays of ``state_in.f``, ``state_in.torque`` (stale from here on), which are the next
    step's ``state_out`` accumulators (the caller swaps the buffers). They are passed again among the outputs
    under those names, so that nothing named ``_in`` is written. With a full list ``f_next``, ``torque_next`` are
    not touched, ``state_in.f``, ``state_in.torque`` (the previous step's) are only read, by the second-order
    scheme's dashpots (:class:`~warpgran.model.ContactScheme`), and the setup evaluation (``update`` = 0)
    extrapolates nothing: its velocities are the initial full-step ones."""
    s_t = features.precision.scalar
    vec2 = features.precision.vec2
    ModelArrays = model_arrays_type(features)
    ControlArrays = control_arrays_type(features)
    StateArrays = state_arrays_type(features)
    NeighborArrays = neighbor_arrays_type(features)
    grain_force = make_grain_force(features)
    kick_drift = make_kick_drift(features)
    half = features.half_list
    mvec = motion_type(features)
    costs = features.wall_costs

    @wp.func(inline=half or None)  # the CPU compiler is told (contact.make_grain_force); nvcc decides on CUDA
    def step_grain(
        i: int,
        m: ModelArrays, control: ControlArrays, state_in: StateArrays, wall_motion: wp.array(dtype=mvec),
        motion_row: int, dt: s_t, kicks: int, update: int, skin: s_t,
        neighbors_out: NeighborArrays, state_out: StateArrays, f_next: wp.array(dtype=vec2),
        torque_next: wp.array(dtype=s_t), world_rebuild_out: wp.array(dtype=wp.int32),
        rebuild_any_out: wp.array(dtype=wp.int32), wall_work_out: wp.array(dtype=wp.float64),
    ):
        # grain i's step (the kernel's arguments after i)
        if wp.static(half):
            f_next[i] = vec2(s_t(0.0), s_t(0.0))
            torque_next[i] = s_t(0.0)
        if control.grain_active[i] == 0:
            state_out.x[i] = state_in.x[i]
            state_out.v[i] = state_in.v[i]
            state_out.omega[i] = state_in.omega[i]
            return
        f = vec2(s_t(0.0), s_t(0.0))
        tau = s_t(0.0)
        if wp.static(half):
            f = state_out.f[i]
            tau = state_out.torque[i]
        else:
            f, tau, power = grain_force(i, m, wall_motion, motion_row, control.vibration_frequency, state_in.x,
                                        state_in.v, state_in.omega, state_in.f, state_in.torque, dt, update, update,
                                        neighbors_out, state_out.f, state_out.torque)
            if wp.static(costs):
                wall_work_out[i] = wall_work_out[i] + power * wp.float64(dt)
            state_out.f[i] = f
            state_out.torque[i] = tau
        kick_drift(i, f, tau, m, control, state_in, neighbors_out.x_ref, dt, kicks, skin, state_out,
                   world_rebuild_out, rebuild_any_out, neighbors_out.pass_through, neighbors_out.pass_speed)

    @wp.kernel(module="unique", enable_backward=False, cuda_max_registers=max_registers)
    def step_kernel(
        m: ModelArrays, control: ControlArrays, state_in: StateArrays, wall_motion: wp.array(dtype=mvec),
        motion_row: int, dt: s_t, kicks: int, update: int, skin: s_t,
        neighbors_out: NeighborArrays, state_out: StateArrays, f_next: wp.array(dtype=vec2),
        torque_next: wp.array(dtype=s_t), world_rebuild_out: wp.array(dtype=wp.int32),
        rebuild_any_out: wp.array(dtype=wp.int32), wall_work_out: wp.array(dtype=wp.float64),
    ):
        if wp.static(half):  # one task loops the grains (contact.grain_launch_dim)
            for i in range(m.grain_radius.shape[0]):
                step_grain(i, m, control, state_in, wall_motion, motion_row, dt, kicks, update, skin, neighbors_out,
                           state_out, f_next, torque_next, world_rebuild_out, rebuild_any_out, wall_work_out)
        else:
            step_grain(wp.tid(), m, control, state_in, wall_motion, motion_row, dt, kicks, update, skin, neighbors_out,
                       state_out, f_next, torque_next, world_rebuild_out, rebuild_any_out, wall_work_out)

    return step_kernel


def step(model: Model, state_in: State, state_out: State, control: Control, neighbors, *, wall_motion,
         wall_work, substep: int, dt: float, setup: bool = False, record: bool = False, block_dim: int = 256,
         max_registers: int | None = None):
    """Launch one fused step from ``state_in`` to ``state_out`` (see module docstring).

    ``wall_motion`` (:class:`warpgran.walls.WallMotion`) tabulates the moving walls for the current chunk of
    steps and ``substep`` is this step's row in it (the time of ``state_in.x``). ``setup`` makes this
    LAMMPS's setup force evaluation (no history update) followed by a single half-kick and the drift.
    The caller must rebuild ``neighbors`` when the kernel raises ``neighbors.rebuild_any``. With ``record``
    the launches are not run but returned as a list of ``wp.Launch`` to replay (set ``motion_row`` =
    substep * R by name). With a half list (CPU) a step is two launches, forces then kick-drift.
    ``wall_work``: the grains' wall-work accumulators (:attr:`warpgran.walls.WallCost.grain_work`).
    """
    p = model.precision
    launches = []
    if model.features.half_list:
        # forces first, accumulated into state_out.f / state_out.torque (zeroed by the previous step); state_in.f
        # and state_in.torque still hold the previous step's (the second-order scheme's dashpots read them)
        launches.append(wp.launch(
            make_contact_force_kernel(model.features), dim=grain_launch_dim(model), device=model.device,
            inputs=[model.arrays, control.arrays, state_in.arrays, wall_motion.table,
                    int(substep) * model.world_count, p.scalar(dt), 0 if setup else 1, 0 if setup else 1],
            outputs=[neighbors.arrays, state_out.f, state_out.torque, wall_work],
            record_cmd=record))
    launches.append(wp.launch(
        make_step_kernel(model.features, max_registers), dim=grain_launch_dim(model), device=model.device,
        block_dim=block_dim,
        inputs=[model.arrays, control.arrays, state_in.arrays, wall_motion.table, int(substep) * model.world_count,
                p.scalar(dt), 1 if setup else 2, 0 if setup else 1, p.scalar(neighbors.skin)],
        # state_in.f / state_in.torque as f_next / torque_next: zeroed (half list) for the next step's accumulation
        outputs=[neighbors.arrays, state_out.arrays, state_in.f, state_in.torque, neighbors.world_rebuild,
                 neighbors.rebuild_any, wall_work],
        record_cmd=record))
    return launches if record else None


def full_step(model: Model, state: State, dt: float) -> dict[str, np.ndarray]:
    """LAMMPS-style snapshot of the step before ``state``: x(n - 1) = x - dt v, v(n - 1) = v - dt/2 f/m,
    omega(n - 1) = omega - dt/2 tau/I (host arrays; equal to LAMMPS's values up to rounding)."""
    x = state.x.numpy().astype(np.float64)
    v = state.v.numpy().astype(np.float64)
    w = state.omega.numpy().astype(np.float64)
    f = state.f.numpy().astype(np.float64)
    tau = state.torque.numpy().astype(np.float64)
    m = model.grain_mass_np
    inertia = SOLID_SPHERE_INERTIA * m * model.grain_radius_np**2
    return {"x": x - dt * v, "v": v - 0.5 * dt * f / m[:, None], "omega": w - 0.5 * dt * tau / inertia}
