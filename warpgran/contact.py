"""Hertz normal force with viscous damping and a tangential spring with history (LAMMPS
``pair_style gran/hertz/history`` and ``fix wall/gran hertz/history``), three ways:

1. :func:`make_contact_law` -- the pure pair law as a ``@wp.func`` (one contact, no arrays);
2. the neighbour loop ``grain_force`` (a ``@wp.func`` over one grain's neighbour slots and the flat walls)
   and the kernel ``contact_force_kernel`` that runs it for every grain;
3. the launcher :func:`compute_forces`.

Per contact (SPEC §2; Brilliantov et al., PRE 53, 5382, 1996 for the Hertz damping form; LAMMPS
``pair_gran_hertz_history.cpp``), with d = x_i - x_j, r = |d|, n = d / r, delta = R_i + R_j - r,
h = sqrt(delta R_eff)::

    F_n = h (kn delta n - m_eff gamma_n v_n)
    v_slip = v_t + n x (R_i omega_i + R_j omega_j)
    s += v_slip dt ; s -= (s . n) n                      (history update; no length restoration)
    F_t = -h (kt s + m_eff gamma_t v_slip)
    if |F_t| > mu |F_n|: rescale s and F_t to the Coulomb cap (s only if |s| != 0, else F_t = 0)
    f_i += F_n + F_t ; tau_i -= R_i n x F_t

The history s of pair (i, j) is stored by i, from i's side, and flagged valid by the touching flag of the
list entry (per grain and flat wall, by a bit of ``plane_touch``); j stores its own copy, which is bitwise -s since
every operation above is odd under (d, v_rel, s) -> -(d, v_rel, s). Forces are gathered per grain from its
own neighbour list (each pair is evaluated by both partners), so the full list (the CUDA path) has no float
atomics and a run is bitwise reproducible. The half list (the CPU path) evaluates each pair once and subtracts
the reaction from the partner's accumulator with ``atomic_sub``; its kernel is one task that loops the grains in
index order (:func:`grain_launch_dim`), so that sum is in a fixed order and reproducible too. A wall particle
partner has m_eff = m_grain (LAMMPS ``fix freeze``), or with :attr:`~warpgran.model.WallMass.PARTICLE`
m_eff = m_grain m_w / (m_grain + m_w), m_w its own mass (LAMMPS ``fix move`` without ``fix freeze``); a flat
wall has R_eff = R_grain and m_eff = m_grain (LAMMPS ``fix wall/gran``).

The velocity terms (the gamma_n and gamma_t dashpots, the history increment v_slip dt) see the velocities as
LAMMPS hands them over (:attr:`warpgran.model.ContactScheme.LAMMPS`); with ``SECOND_ORDER`` each sees the
velocity at the time it belongs to (the dashpots full-step estimates, the increment midpoint velocities over the
time in contact; :class:`~warpgran.model.ContactScheme` derives both).
"""


import functools
import math

import warp as wp

from .model import (SOLID_SPHERE_INERTIA, ContactScheme, Control, Features, Model, State, WallMass,
                    control_arrays_type, model_arrays_type, state_arrays_type)
from .neighbors import list_funcs, neighbor_arrays_type
from .walls import WallCost, WallMotion, motion_type

__all__ = ["make_contact_law", "make_grain_force", "make_contact_force_kernel", "grain_launch_dim", "compute_forces"]


@functools.lru_cache(maxsize=None)
def make_contact_law(features: Features):
    """The pure law: ``law(d, v_rel, w_sum, radsum, r_eff, m_eff, params, s, dt, update, v_damp, w_damp, d_mid)
    -> (force, tor, s)``.

    ``d`` = x_i - x_j (vec2), ``v_rel`` = v_i - v_j, ``w_sum`` = R_i omega_i + R_j omega_j (z), ``radsum``
    the distance below which the pair touches (R_i + R_j, or R_i for a flat wall), ``r_eff`` the Hertz radius,
    ``params`` (kn, kt, gamma_n, gamma_t, mu), ``s`` the tangential history from i's side, ``dt`` the time the
    history increment covers (the step; with :attr:`~warpgran.model.ContactScheme.SECOND_ORDER` a new contact's
    time in contact), ``update`` 1 to integrate the history (0 in the setup force evaluation, as LAMMPS).
    ``v_damp``, ``w_damp``: the relative velocity and spin sum the dashpots see with ``SECOND_ORDER``, and
    ``d_mid`` the separation at the midpoint of the time the history increment covers, whose direction is the
    normal its slip velocity is taken against (unused otherwise: the dashpots see ``v_rel``, ``w_sum`` like the
    history, and the slip is taken against ``d``). Returns the force on i,
    ``tor`` = (n x F_t)_z so that tau_i -= R_i tor, and the new history. The arithmetic follows LAMMPS
    operation by operation, so float64 results agree with it to a few ulps per step. The caller has checked that the
    pair touches.
    """
    s_t = features.precision.scalar
    vec2 = features.precision.vec2
    vec5 = wp.types.vector(5, s_t)
    friction = features.friction
    damping = features.tangential_damping
    second_order = features.contact_scheme is ContactScheme.SECOND_ORDER

    @wp.func
    def hertz_history(d: vec2, v_rel: vec2, w_sum: s_t, radsum: s_t, r_eff: s_t, m_eff: s_t, params: vec5,
                      s: vec2, dt: s_t, update: int, v_damp: vec2, w_damp: s_t, d_mid: vec2):
        kn = params[0]
        gamma_n = params[2]
        rsq = wp.dot(d, d)
        r = wp.sqrt(rsq)
        rinv = s_t(1.0) / r
        rsqinv = s_t(1.0) / rsq
        vnnr = wp.dot(v_rel, d)
        damp = m_eff * gamma_n * vnnr * rsqinv
        vnnr_d = vnnr
        if wp.static(second_order):
            vnnr_d = wp.dot(v_damp, d)
            damp = m_eff * gamma_n * vnnr_d * rsqinv
        polyhertz = wp.sqrt((radsum - r) * r_eff)
        ccel = (kn * (radsum - r) * rinv - damp) * polyhertz
        force = d * ccel
        tor = s_t(0.0)
        s_new = s
        if wp.static(friction):
            kt = params[1]
            gamma_t = params[3]
            mu = params[4]
            vt = v_rel - d * vnnr * rsqinv
            wr = w_sum * rinv
            # v_slip = v_t + n x (R_i w_i + R_j w_j), with w along z: n x (0, 0, W) = (n_y W, -n_x W)
            vtr = vec2(vt[0] + d[1] * wr, vt[1] - d[0] * wr)
            vtr_d = vtr  # the dashpot's slip velocity; the history integrates vtr
            if wp.static(second_order):
                # the increment's slip at the midpoint of the time it covers: against the normal there
                rm2 = s_t(1.0) / wp.dot(d_mid, d_mid)
                vt_h = v_rel - d_mid * (wp.dot(v_rel, d_mid) * rm2)
                wr_h = w_sum * wp.sqrt(rm2)
                vtr = vec2(vt_h[0] + d_mid[1] * wr_h, vt_h[1] - d_mid[0] * wr_h)
                if wp.static(damping):
                    vt_d = v_damp - d * vnnr_d * rsqinv
                    wr_d = w_damp * rinv
                    vtr_d = vec2(vt_d[0] + d[1] * wr_d, vt_d[1] - d[0] * wr_d)
            if update != 0:
                s_new = s_new + vtr * dt
            shrmag = wp.length(s_new)
            rsht = wp.dot(s_new, d) * rsqinv
            if update != 0:
                s_new = s_new - d * rsht
            spring = s_new * kt
            if wp.static(damping):
                spring = spring + vtr_d * (m_eff * gamma_t)
            fs = spring * (-polyhertz)
            fsm = wp.length(fs)
            fn = mu * wp.abs(ccel * r)
            if fsm > fn:
                if shrmag != s_t(0.0):
                    scale = fn / fsm
                    if wp.static(damping):
                        dash = vtr_d * (m_eff * gamma_t / kt)
                        s_new = (s_new + dash) * scale - dash
                    else:
                        s_new = s_new * scale
                    fs = fs * scale
                else:
                    fs = vec2(s_t(0.0), s_t(0.0))
            force = force + fs
            tor = rinv * (d[0] * fs[1] - d[1] * fs[0])
        return force, tor, s_new

    return hertz_history


@functools.lru_cache(maxsize=None)
def make_grain_force(features: Features):
    """The neighbour loop: the total force and torque on grain ``i`` and its updated histories.

    ``grain_force(i, m, wall_motion, motion_offset, vibration_frequency, x, v, omega, f_prev, tau_prev, dt,
    update, predict, neighbors_out, f_out, torque_out) -> (force, torque, wall power)`` (inputs first, outputs last:
    ``neighbors_out`` holds the histories and touching flags it updates in place and the watch's deepest-overlap record)
    loops the grain's neighbour slots (grains and wall particles), then the flat walls, then adds gravity m g, and
    returns the total. With a half list it also subtracts each pair's force (and R_j-weighted torque) from the partner's
    accumulator ``f_out``, ``torque_out`` (not touched with a full list).
    With :attr:`~warpgran.model.ContactScheme.SECOND_ORDER` (the class derives each term): the dashpots see
    the full-step estimates v + dt/2 f_prev/m, omega + dt/2 tau_prev/I of the grain and of a grain partner
    (``f_prev``, ``tau_prev``: the previous step's force and torque, state_in's) where ``predict`` != 0 (0 in the
    setup evaluation, whose velocities v(0) are full-step already), and a wall particle's prescribed v(t); the
    history increment sees the grains' v(n - 1/2) and a moving wall particle's v(t - dt/2) = v(t) + dt/2 (2 pi
    f)^2 y(t) (the sine law of :mod:`warpgran.walls`, f = ``vibration_frequency`` of the world, to O(dt^2)),
    against the normal at the midpoint separation d - v_rel dt_h/2; a new contact's first increment covers
    dt_h = delta / (closing speed), the time it has been in contact, when that is shorter than the step.
    A moving wall particle of world w sits at its rest position plus (0, wall_motion[motion_offset + w][0])
    and moves with (0, wall_motion[motion_offset + w][1]) (:mod:`warpgran.walls` tabulates the motion law; with
    waveforms the entry's third component is v(t - dt/2) for the second-order history increment).
    The third return value is the walls' power on the grain, F_wall,y v_y (float64; 0 unless
    ``Features.wall_costs``), F_wall,y the y force of its moving wall-particle contacts.
    Against a wall particle m_eff = m_i, or with :attr:`~warpgran.model.WallMass.PARTICLE` m_i m_w / (m_i + m_w)
    (m_w = ``wall_mass[b]``, LAMMPS's m_i m_j / (m_i + m_j), the same bits in either order).
    Sums follow LAMMPS's order where it matters: contacts, then flat walls, then gravity. A grain whose
    centre is on or behind a flat wall gets no force from it (the builder refuses such a start).
    """
    s_t = features.precision.scalar
    vec2 = features.precision.vec2
    p_t = features.precision.position_scalar
    pvec2 = features.precision.position_vec2
    ModelArrays = model_arrays_type(features)
    NeighborArrays = neighbor_arrays_type(features)
    law = make_contact_law(features)
    friction = features.friction
    moving = features.moving_walls
    has_walls = features.wall_particles
    has_planes = features.planes
    slot_of, partner_of, touching_entry = list_funcs(features)
    half = features.half_list
    second_order = features.contact_scheme is ContactScheme.SECOND_ORDER
    particle_mass = features.wall_mass is WallMass.PARTICLE
    inertia = SOLID_SPHERE_INERTIA
    two_pi = 2.0 * math.pi  # a closure constant keeps float64
    mvec = motion_type(features)
    waveforms = bool(features.waveforms)
    costs = features.wall_costs

    # Inlined on the CPU path: left to itself the CPU compiler kept this function out of line and passed the
    # model's and the lists' array structs (about 1.4 kB) by value, a copy per grain; nvcc decides on CUDA.
    @wp.func(inline=half or None)
    def grain_force(
        i: int,
        m: ModelArrays,
        wall_motion: wp.array(dtype=mvec),
        motion_offset: int,
        vibration_frequency: wp.array(dtype=wp.float64),
        x: wp.array(dtype=pvec2),
        v: wp.array(dtype=vec2),
        omega: wp.array(dtype=s_t),
        f_prev: wp.array(dtype=vec2),
        tau_prev: wp.array(dtype=s_t),
        dt: s_t,
        update: int,
        predict: int,
        neighbors_out: NeighborArrays,
        f_out: wp.array(dtype=vec2),
        torque_out: wp.array(dtype=s_t),
    ):
        n_grains = m.grain_radius.shape[0]
        capacity = neighbors_out.index.shape[0] // n_grains
        xi = x[i]
        vi = v[i]
        ri = m.grain_radius[i]
        mi = m.grain_mass[i]
        wi = omega[i] * ri
        mat_i = m.grain_material[i] * m.material_count
        f = vec2(s_t(0.0), s_t(0.0))
        tau = s_t(0.0)
        zero2 = vec2(s_t(0.0), s_t(0.0))
        # SECOND_ORDER: v(n) - v(n - 1/2) ~ dt/2 f(n - 1)/m and R (omega(n) - omega(n - 1/2)), in kick_drift's form
        dtf = s_t(0.5) * dt
        dv_i = zero2
        dw_i = s_t(0.0)
        if wp.static(second_order):
            if predict != 0:
                dv_i = f_prev[i] * (dtf / mi)
                dw_i = (dtf / s_t(inertia)) / (ri * ri * mi) * tau_prev[i] * ri
        # the world's wall offset and velocity at this step (tabulated by warpgran.walls)
        wy = p_t(0.0)
        vy = s_t(0.0)
        vy_h = s_t(0.0)  # SECOND_ORDER: the wall velocity at t - dt/2, for the history increment
        if wp.static(moving):
            motion = wall_motion[motion_offset + m.grain_world[i]]
            wy = motion[0]
            vy = s_t(motion[1])
            if wp.static(second_order):
                if wp.static(waveforms):
                    vy_h = s_t(motion[2])
                else:
                    om = wp.float64(two_pi) * vibration_frequency[m.grain_world[i] % vibration_frequency.shape[0]]
                    vy_h = s_t(wp.float64(motion[1]) + om * om * wp.float64(motion[0]) * wp.float64(dtf))
        wall_fy = s_t(0.0)  # wall_costs: the y force of the moving wall particles on the grain
        limit = neighbors_out.overlap_limit[m.grain_world[i]]  # the world's deep-overlap limit (the watch's)
        for k in range(neighbors_out.count[i]):
            slot = slot_of(i, k, n_grains, capacity)
            entry = neighbors_out.index[slot]
            j = partner_of(entry)
            was_touching = entry != j
            # position and radius first: a third of the listed pairs do not touch and need nothing else
            xj = pvec2(p_t(0.0), p_t(0.0))
            rj = s_t(0.0)
            if j < n_grains:
                xj = x[j]
                rj = m.grain_radius[j]
            else:
                if wp.static(has_walls):
                    b = j - n_grains
                    xj = m.wall_position[b]
                    rj = m.wall_radius[b]
                    if wp.static(moving):
                        if m.wall_moving[b] != 0:
                            xj = pvec2(xj[0], xj[1] + wy)
            d = vec2(xi - xj)  # formed in the position precision (Precision)
            radsum = ri + rj
            dd = wp.dot(d, d)
            if dd >= radsum * radsum:
                if wp.static(friction):
                    if was_touching:
                        neighbors_out.index[slot] = j  # separated: the history is void from now on
                continue
            deep = radsum - limit * wp.min(ri, rj)
            # a limit beyond radsum / min(ri, rj) (a lab's sharp pulse: limit ~5) leaves deep < 0, where no overlap
            # can pass it; squared, deep would flag every contact
            if deep > s_t(0.0) and dd < deep * deep:
                # the watch's record: the world's deepest overlap (atomic max: the same in any thread order)
                wp.atomic_max(neighbors_out.deep_overlap, m.grain_world[i],
                              wp.float64((radsum - wp.sqrt(dd)) / wp.min(ri, rj)))
            vj = zero2
            w_sum = wi
            m_eff = mi
            mat = 0
            dv_j = zero2
            dw_j = s_t(0.0)
            vj_h = zero2
            if j < n_grains:
                vj = v[j]
                w_sum = wi + omega[j] * rj
                mj = m.grain_mass[j]
                m_eff = mi * mj / (mi + mj)
                mat = mat_i + m.grain_material[j]
                if wp.static(second_order):
                    vj_h = vj
                    if predict != 0:
                        dv_j = f_prev[j] * (dtf / mj)
                        dw_j = (dtf / s_t(inertia)) / (rj * rj * mj) * tau_prev[j] * rj
            else:
                if wp.static(has_walls):
                    b = j - n_grains
                    mat = mat_i + m.wall_material[b]
                    if wp.static(particle_mass):
                        mw = m.wall_mass[b]
                        m_eff = mi * mw / (mi + mw)
                    if wp.static(moving):
                        if m.wall_moving[b] != 0:
                            vj = vec2(s_t(0.0), vy)
                            vj_h = vec2(s_t(0.0), vy_h)
            v_rel = vi - vj
            v_rel_d = v_rel
            w_sum_d = w_sum
            if wp.static(second_order):
                v_rel_d = v_rel + (dv_i - dv_j)  # the dashpots: full-step estimates (a wall's v(t) is exact)
                w_sum_d = w_sum + (dw_i + dw_j)
                v_rel = vi - vj_h  # the history increment: midpoint velocities (a wall's at t - dt/2)
            s = zero2
            dt_h = dt
            if wp.static(friction):
                if was_touching:
                    s = neighbors_out.history[slot]
                else:
                    neighbors_out.index[slot] = touching_entry(j)  # a new contact starts from zero history
                    if wp.static(second_order):
                        # its first increment covers the time in contact, delta / closing speed, if within the step
                        r_ij = wp.sqrt(dd)
                        closing = -wp.dot(v_rel, d) / r_ij
                        if closing * dt > radsum - r_ij:
                            dt_h = (radsum - r_ij) / closing
            d_mid = d
            if wp.static(second_order and friction):
                d_mid = d - v_rel * (s_t(0.5) * dt_h)  # the separation at the increment's midpoint
            force, tor, s_new = law(d, v_rel, w_sum, radsum, ri * rj / radsum, m_eff, m.pair_params[mat], s, dt_h,
                                    update, v_rel_d, w_sum_d, d_mid)
            if wp.static(friction):
                neighbors_out.history[slot] = s_new
            f = f + force
            tau = tau - ri * tor
            if wp.static(costs):
                if j >= n_grains:
                    if m.wall_moving[j - n_grains] != 0:
                        wall_fy = wall_fy + force[1]
            if wp.static(half):
                if j < n_grains:  # the reaction on the partner (half list: it does not evaluate this pair)
                    wp.atomic_sub(f_out, j, force)
                    wp.atomic_sub(torque_out, j, m.grain_radius[j] * tor)
        if wp.static(has_planes):
            touch_in = int(0)
            if wp.static(friction):
                touch_in = neighbors_out.plane_touch[i]
            touch = touch_in
            for p in range(m.plane_point.shape[0]):
                nrm = m.plane_normal[p]
                dist = wp.dot(vec2(xi - m.plane_point[p]), nrm)
                bit = 1 << p
                if dist * dist > ri * ri or dist <= s_t(0.0):
                    touch = touch & ~bit
                    continue
                if dist < ri * (s_t(1.0) - limit):
                    wp.atomic_max(neighbors_out.deep_overlap, m.grain_world[i], wp.float64((ri - dist) / ri))
                slot = p * n_grains + i
                s = zero2
                dt_h = dt
                if wp.static(friction):
                    if (touch & bit) != 0:
                        s = neighbors_out.plane_history[slot]
                    else:
                        if wp.static(second_order):  # a new contact: as for a pair
                            closing = -wp.dot(vi, nrm)
                            if closing * dt > ri - dist:
                                dt_h = (ri - dist) / closing
                    touch = touch | bit
                # a flat wall's normal does not turn: the midpoint separation has the same direction
                force, tor, s_new = law(nrm * dist, vi, wi, ri, ri, mi, m.pair_params[mat_i + m.plane_material[p]],
                                        s, dt_h, update, vi + dv_i, wi + dw_i, nrm)
                if wp.static(friction):
                    neighbors_out.plane_history[slot] = s_new
                f = f + force
                tau = tau - ri * tor
            if wp.static(friction):
                if touch != touch_in:
                    neighbors_out.plane_touch[i] = touch
        power = wp.float64(0.0)
        if wp.static(costs):
            power = wp.float64(wall_fy) * wp.float64(vy)
        return f + m.gravity * mi, tau, power

    return grain_force


@functools.lru_cache(maxsize=None)
def make_contact_force_kernel(features: Features):
    """Kernel ``contact_force_kernel(m, control, state_in, wall_motion, motion_row, dt, update, predict,
    neighbors_out, f_out, torque_out, wall_work_out)``: total force and torque on every active grain into ``f_out``,
    ``torque_out`` (the histories in ``neighbors_out`` are updated in place); with ``Features.wall_costs`` each
    grain's wall power times dt added to ``wall_work_out`` (:class:`warpgran.walls.WallCost`). With a half list the
    outputs must be zero on entry: they accumulate the partners' reactions. ``state_in.f``, ``state_in.torque``: the
    previous step's (read only with the second-order scheme and ``predict`` != 0, see :func:`make_grain_force`).
    Launch it with :func:`grain_launch_dim` threads: with a half list one task loops the grains in index order."""
    half = features.half_list
    mvec = motion_type(features)
    s_t = features.precision.scalar
    vec2 = features.precision.vec2
    ModelArrays = model_arrays_type(features)
    ControlArrays = control_arrays_type(features)
    StateArrays = state_arrays_type(features)
    NeighborArrays = neighbor_arrays_type(features)
    grain_force = make_grain_force(features)
    costs = features.wall_costs

    @wp.func(inline=half or None)  # as grain_force
    def forces_on_grain(
        i: int, m: ModelArrays, control: ControlArrays, state_in: StateArrays, wall_motion: wp.array(dtype=mvec),
        motion_row: int, dt: s_t, update: int, predict: int,
        neighbors_out: NeighborArrays, f_out: wp.array(dtype=vec2), torque_out: wp.array(dtype=s_t),
        wall_work_out: wp.array(dtype=wp.float64),
    ):
        # grain i's forces (the kernel's arguments after i)
        if control.grain_active[i] != 0:
            f, tau, power = grain_force(i, m, wall_motion, motion_row, control.vibration_frequency, state_in.x,
                                        state_in.v, state_in.omega, state_in.f, state_in.torque, dt, update,
                                        predict, neighbors_out, f_out, torque_out)
            if wp.static(costs):
                wall_work_out[i] = wall_work_out[i] + power * wp.float64(dt)
            if wp.static(half):
                # lower-index partners have already added their reactions (the grains run in index order)
                f_out[i] = f_out[i] + f
                torque_out[i] = torque_out[i] + tau
            else:
                f_out[i] = f
                torque_out[i] = tau

    @wp.kernel(module="unique", enable_backward=False)
    def contact_force_kernel(
        m: ModelArrays, control: ControlArrays, state_in: StateArrays, wall_motion: wp.array(dtype=mvec),
        motion_row: int, dt: s_t, update: int, predict: int,
        neighbors_out: NeighborArrays, f_out: wp.array(dtype=vec2), torque_out: wp.array(dtype=s_t),
        wall_work_out: wp.array(dtype=wp.float64),
    ):
        if wp.static(half):  # one task loops the grains in index order (grain_launch_dim)
            for i in range(m.grain_radius.shape[0]):
                forces_on_grain(i, m, control, state_in, wall_motion, motion_row, dt, update, predict,
                                neighbors_out, f_out, torque_out, wall_work_out)
        else:
            forces_on_grain(wp.tid(), m, control, state_in, wall_motion, motion_row, dt, update, predict,
                            neighbors_out, f_out, torque_out, wall_work_out)

    return contact_force_kernel


def grain_launch_dim(model: Model) -> int:
    """The launch size of a per-grain kernel (this module's and :mod:`warpgran.integrate`'s): one thread per grain,
    or with a half list (the CPU path) a single task whose loop runs the grains in index order. The half list
    needs that order (each grain adds its own force after its lower-index partners' reactions), and on the CPU one
    task is also the faster launch: Warp's CPU launch runs a task per thread in turn, each one copying the
    kernel's arguments and reloading every array's pointer and strides, about a sixth of the contact kernel's
    time in a sampled profile (docs/performance.md, CPU section), where one task loads them once per step."""
    return 1 if model.features.half_list else model.grain_count


def compute_forces(model: Model, state: State, control: Control, neighbors, *, t: float, dt: float,
                   update_history: bool) -> None:
    """Launcher: fill ``state.f`` and ``state.torque`` with the force and torque on every active grain at the
    positions ``state.x`` and velocities ``state.v``, ``state.omega``, with wall particles at time ``t``.
    ``neighbors`` (:class:`warpgran.neighbors.NeighborList`) must be valid for ``state.x``; its histories
    are integrated over ``dt`` when ``update_history`` is true. The dashpots see ``state.v`` and ``state.omega``
    as they are (no extrapolation, whatever the model's contact scheme: ``predict`` = 0, so the kernel never
    reads ``state_in.f``, ``state_in.torque``, which are here the very arrays it writes as ``f_out``,
    ``torque_out``)."""
    p = model.precision
    motion = WallMotion(model, steps=1)
    motion.tabulate(control, t0=t, dt=dt)
    kernel = make_contact_force_kernel(model.features)
    state.f.zero_()
    state.torque.zero_()
    work = WallCost(model).grain_work  # the walls' work of this one evaluation is not kept
    wp.launch(kernel, dim=grain_launch_dim(model), device=model.device,
              inputs=[model.arrays, control.arrays, state.arrays, motion.table, 0, p.scalar(dt),
                      1 if update_history else 0, 0],
              outputs=[neighbors.arrays, state.f, state.torque, work])
