"""Prescribed motion of the wall particles (LAMMPS ``fix move wiggle``), tabulated per world and step.

Moving wall particles of world w follow its vibration (:class:`~warpgran.model.Control`)::

    y(n) = y0 + A_w sin(2 pi f_w (n - n0_w) dt),   v_y(n) = 2 pi f_w A_w cos(2 pi f_w (n - n0_w) dt)

at step index n, with n0_w the world's start step (``Control.vibration_start_step``, a whole step index, so
the steps since the start n - n0_w are exact, formed in float64 as float64(n) - float64(n0_w)): the phase is a
function of the steps since the start alone (not of the global clock), which makes a recycled world's
trajectory independent of when and in which slot it started.

A model built with waveforms (the protocol lab, ``Features.waveforms``) has instead a waveform per world
(:mod:`warpgran.waveforms`: kind ``Control.waveform_kind``, parameters ``Control.waveform_params``, noise modes
``Control.waveform_modes``), y = y0 + y_w(t) with t = (n - n0_w) dt formed the same way; only the kinds in
``Features.waveforms`` are compiled into the tabulation, and its sine is the expression above, bit for bit.

A motion law depends on the world and the time only, so it is evaluated once per world and step -- in float64,
so that the phase keeps its precision over 2e6 vibration periods -- into a table of ``steps x R`` entries
(offset, velocity), for a whole chunk of steps in one launch before the chunk. The force kernel reads its row:
no transcendental functions (and none of their registers) in the hot loop. Wall particles are never
integrated: their positions and velocities come from the table at the time of each force evaluation. With
waveforms the entries are (offset, velocity, velocity half a step earlier; with the LAMMPS scheme, which never
reads it, the velocity again), the third for the second-order
contact scheme's history increment (the sine's is its O(dt^2) expansion, :mod:`warpgran.contact`).

**The walls' cost** (``Features.wall_costs``, :class:`WallCost`): per world, the work done by the walls on the
grains W = sum over force evaluations of F_wall . v_wall dt (F_wall the force of the moving wall particles on
the world's grains at the step, v_wall = (0, v_y) theirs; a rectangle sum of the integral of the power, exact
to O(dt)), and the wall motion's sum of a^2 over the steps (for the RMS acceleration sqrt(sum a^2 / steps)),
its largest |a| and its largest |v|, each over the steps since the world's start. Each grain's thread adds its
own power to its own accumulator (no atomics), and after every chunk one thread per world folds its grains'
accumulators into the world's total in grain order and runs through the chunk's rows: the totals are bitwise
reproducible and the same whether a run was checkpointed and resumed at a check or not.
"""

import functools
import math

import numpy as np
import warp as wp

from .model import ContactScheme, Control, Features, Model, control_arrays_type
from .waveforms import WaveformKind

__all__ = ["WallMotion", "WallCost", "motion_type"]


def motion_type(features: Features):
    """The dtype of a motion table entry: (y offset, v_y) in the position precision, and with waveforms also
    v_y half a step earlier under the second-order scheme (module docstring)."""
    p_t = features.precision.position_scalar
    return wp.types.vector(3, p_t) if features.waveforms else features.precision.position_vec2


@functools.lru_cache(maxsize=None)
def _tabulate_kernel(features: Features):
    if features.waveforms:
        return _waveform_kernel(features)
    pvec2 = features.precision.position_vec2
    p_t = features.precision.position_scalar
    ControlArrays = control_arrays_type(features)
    two_pi = 2.0 * math.pi  # a closure constant keeps float64; an inline 2.0 * math.pi would be float32

    @wp.kernel(module="unique", enable_backward=False)
    def tabulate_wall_motion(
        control: ControlArrays, clock: wp.array(dtype=wp.int64), step0: wp.float64, dt: wp.float64,
        world_count: int, table_out: wp.array(dtype=pvec2), accel_out: wp.array(dtype=wp.float64),
    ):
        k, w = wp.tid()
        amp = control.vibration_amplitude[w % control.vibration_amplitude.shape[0]]
        omega = wp.float64(two_pi) * control.vibration_frequency[w % control.vibration_frequency.shape[0]]
        # whole steps since the start: the phase depends on the time since the world's own start only, not on
        # the global clock, so a replica started at any step of any batch sees the same wall motion bit for bit
        start_step = control.vibration_start_step[w % control.vibration_start_step.shape[0]]
        since = wp.float64(clock[0]) + step0 + wp.float64(k) - wp.float64(start_step)
        phase = omega * (since * dt)
        table_out[k * world_count + w] = pvec2(p_t(amp * wp.sin(phase)), p_t(amp * omega * wp.cos(phase)))

    return tabulate_wall_motion


@functools.lru_cache(maxsize=None)
def make_waveform_motion(features: Features):
    """``waveform_motion(kind, params, base, modes, mode_base, mode_count, t) -> vec3d (y, v, a)`` (float64): the
    closed forms of :mod:`warpgran.waveforms` at time t since the start, for the kinds in ``features.waveforms``
    only (the others are not compiled); ``params[base : base + PARAM_COUNT]`` in
    :meth:`~warpgran.waveforms.Waveform.device_params`' layout, the noise's modes (a_k, w_k, phi_k) at
    ``modes[mode_base : mode_base + mode_count]``."""
    kinds = {WaveformKind(k) for k in features.waveforms}
    two_pi = 2.0 * math.pi
    pi = math.pi
    codes = {k: k.code for k in WaveformKind}
    SINE, TRAP, PULSE, RAMP, TWO, NOISE = (codes[k] for k in WaveformKind)
    has = {k: (k in kinds) for k in WaveformKind}
    f64 = wp.float64

    @wp.func
    def waveform_motion(kind: int, params: wp.array(dtype=wp.float64), base: int, modes: wp.array(dtype=wp.vec3d),
                        mode_base: int, t: wp.float64):
        zero = f64(0.0)
        out = wp.vec3d(zero, zero, zero)
        if wp.static(has[WaveformKind.SINE]):
            if kind == SINE:
                amp = params[base]
                omega = f64(two_pi) * params[base + 1]
                phase = omega * t  # t = since * dt: the scene's sine, bit for bit
                s = wp.sin(phase)
                out = wp.vec3d(amp * s, amp * omega * wp.cos(phase), -amp * omega * omega * s)
        if wp.static(has[WaveformKind.TRAPEZOID]):
            if kind == TRAP:
                amp = params[base]
                period = f64(1.0) / params[base + 1]
                rise = params[base + 2]
                u = t + f64(0.5) * rise
                u = u - period * wp.floor(u / period)
                half = f64(0.5) * period
                k = f64(pi) / rise
                if u < rise:  # rising edge: -A cos(k u)
                    out = wp.vec3d(-amp * wp.cos(k * u), amp * k * wp.sin(k * u), amp * k * k * wp.cos(k * u))
                elif u < half:
                    out = wp.vec3d(amp, zero, zero)
                elif u < half + rise:  # falling edge: A cos(k s)
                    s = u - half
                    out = wp.vec3d(amp * wp.cos(k * s), -amp * k * wp.sin(k * s), -amp * k * k * wp.cos(k * s))
                else:
                    out = wp.vec3d(-amp, zero, zero)
        if wp.static(has[WaveformKind.PULSE]):
            if kind == PULSE:
                amp = params[base]
                tau = params[base + 1]
                interval = params[base + 2]
                s = t - interval * wp.floor(t / interval)
                if s < tau:
                    k = f64(two_pi) / tau
                    h = f64(0.5) * amp
                    out = wp.vec3d(h * (f64(1.0) - wp.cos(k * s)), h * k * wp.sin(k * s), h * k * k * wp.cos(k * s))
        if wp.static(has[WaveformKind.RAMP]):
            if kind == RAMP:
                omega = f64(two_pi) * params[base + 1]
                rate = params[base + 2]
                amp = params[base] + rate * t
                if amp >= params[base + 3]:
                    amp = params[base + 3]
                    rate = zero
                s = wp.sin(omega * t)
                c = wp.cos(omega * t)
                out = wp.vec3d(amp * s, rate * s + amp * omega * c,
                               f64(2.0) * rate * omega * c - amp * omega * omega * s)
        if wp.static(has[WaveformKind.TWO_FREQUENCY]):
            if kind == TWO:
                a1 = params[base]
                w1 = f64(two_pi) * params[base + 1]
                a2 = params[base + 2]
                w2 = f64(two_pi) * params[base + 3]
                phi = params[base + 4]
                s1 = wp.sin(w1 * t)
                s2 = wp.sin(w2 * t + phi)
                out = wp.vec3d(a1 * s1 + (a2 * s2 - a2 * wp.sin(phi)),
                               a1 * w1 * wp.cos(w1 * t) + a2 * w2 * wp.cos(w2 * t + phi),
                               -a1 * w1 * w1 * s1 - a2 * w2 * w2 * s2)
        if wp.static(has[WaveformKind.NOISE]):
            if kind == NOISE:
                count = int(params[base])
                for q in range(count):
                    mode = modes[mode_base + q]
                    amp = mode[0]
                    omega = mode[1]
                    phase = omega * t + mode[2]
                    s = wp.sin(phase)
                    out = out + wp.vec3d(amp * s - amp * wp.sin(mode[2]), amp * omega * wp.cos(phase),
                                         -amp * omega * omega * s)
        return out

    return waveform_motion


def _waveform_kernel(features: Features):
    from .waveforms import PARAM_COUNT

    p_t = features.precision.position_scalar
    mvec = motion_type(features)
    ControlArrays = control_arrays_type(features)
    motion = make_waveform_motion(features)
    costs = features.wall_costs
    second_order = features.contact_scheme is ContactScheme.SECOND_ORDER

    @wp.kernel(module="unique", enable_backward=False)
    def tabulate_waveforms(
        control: ControlArrays, clock: wp.array(dtype=wp.int64), step0: wp.float64, dt: wp.float64,
        world_count: int, table_out: wp.array(dtype=mvec), accel_out: wp.array(dtype=wp.float64),
    ):
        k, w = wp.tid()
        start_step = control.vibration_start_step[w % control.vibration_start_step.shape[0]]
        since = wp.float64(clock[0]) + step0 + wp.float64(k) - wp.float64(start_step)
        kind = control.waveform_kind[w]
        base = w * PARAM_COUNT
        stride = control.waveform_modes.shape[0] // world_count
        now = motion(kind, control.waveform_params, base, control.waveform_modes, w * stride, since * dt)
        v_half = now[1]  # read only by the second-order scheme's history increment: evaluated only for it
        if wp.static(second_order):
            v_half = motion(kind, control.waveform_params, base, control.waveform_modes, w * stride,
                            (since - wp.float64(0.5)) * dt)[1]
        table_out[k * world_count + w] = mvec(p_t(now[0]), p_t(now[1]), p_t(v_half))
        if wp.static(costs):
            accel_out[k * world_count + w] = now[2]

    return tabulate_waveforms


class WallMotion:
    """``table`` ((steps * R,) entries of :func:`motion_type` in the model's position precision): (y offset,
    v_y[, v_y at t - dt/2]) of world w's moving wall particles at row k; ``accel`` ((steps * R,) float64) the
    acceleration there, with ``Features.wall_costs`` only. None-free: a model without moving walls gets
    one-entry dummies that no kernel reads."""

    def __init__(self, model: Model, *, steps: int):
        self.model = model
        self.steps = int(steps)
        moving = model.features.moving_walls
        size = self.steps * model.world_count if moving else 1
        self.table = wp.zeros(size, dtype=motion_type(model.features), device=model.device)
        self.accel = wp.zeros(size if model.features.wall_costs else 1, dtype=wp.float64, device=model.device)

    def tabulate(self, control: Control, *, dt: float, steps: int | None = None, clock=None, t0: float = 0.0):
        """Fill rows 0 .. steps-1 for times t = (clock + k) dt (``clock`` a (1,) int64 device array, read on the
        device so that this can sit in a CUDA graph) or t = t0 + k dt without a clock."""
        if not self.model.features.moving_walls:
            return
        steps = self.steps if steps is None else int(steps)
        if clock is None:
            clock = wp.zeros(1, dtype=wp.int64, device=self.model.device)
            step0 = t0 / dt
        else:
            step0 = 0.0
        wp.launch(_tabulate_kernel(self.model.features), dim=(steps, self.model.world_count),
                  device=self.model.device,
                  inputs=[control.arrays, clock, wp.float64(step0), wp.float64(dt), self.model.world_count],
                  outputs=[self.table, self.accel])


@wp.struct
class WallCostArrays:
    """The walls' cost per world (module docstring), float64: ``grain_work`` (N,) each grain's work since the
    last fold; ``work`` (R,), ``accel_square`` (R,) sum of a^2 over the steps, ``accel_peak`` (R,) max |a|,
    ``speed_peak`` (R,) max |v|; ``world_start`` (R + 1,) int32, the first grain of each world (grains stored
    world after world)."""

    grain_work: wp.array(dtype=wp.float64)
    work: wp.array(dtype=wp.float64)
    accel_square: wp.array(dtype=wp.float64)
    accel_peak: wp.array(dtype=wp.float64)
    speed_peak: wp.array(dtype=wp.float64)
    world_start: wp.array(dtype=wp.int32)


@functools.lru_cache(maxsize=None)
def _fold_kernel(features: Features):
    mvec = motion_type(features)

    @wp.kernel(module="unique", enable_backward=False)
    def fold_wall_cost(steps: int, world_count: int, table: wp.array(dtype=mvec), accel: wp.array(dtype=wp.float64),
                       cost_out: WallCostArrays):
        w = wp.tid()
        work = cost_out.work[w]
        for i in range(cost_out.world_start[w], cost_out.world_start[w + 1]):
            work = work + cost_out.grain_work[i]
            cost_out.grain_work[i] = wp.float64(0.0)
        cost_out.work[w] = work
        sq = cost_out.accel_square[w]
        a_peak = cost_out.accel_peak[w]
        v_peak = cost_out.speed_peak[w]
        for k in range(steps):
            a = accel[k * world_count + w]
            v = wp.abs(wp.float64(table[k * world_count + w][1]))
            sq = sq + a * a
            a_peak = wp.max(a_peak, wp.abs(a))
            v_peak = wp.max(v_peak, v)
        cost_out.accel_square[w] = sq
        cost_out.accel_peak[w] = a_peak
        cost_out.speed_peak[w] = v_peak

    return fold_wall_cost


class WallCost:
    """The walls' cost accumulators of a model with ``Features.wall_costs`` (module docstring); without, one-entry
    dummies (``grain_work`` is still passed to the step kernels, which then never touch it).

    :meth:`fold` after each chunk (inside the captured graph), :meth:`read` (R, 4) host rows (work, sum a^2,
    max |a|, max |v|), :meth:`reset` a world's to zero or to saved values (a replica's start or resume)."""

    COLUMNS = ("wall_work", "accel_square", "accel_peak", "speed_peak")

    def __init__(self, model: Model):
        self.model = model
        on = model.features.wall_costs
        n, r, dev = (model.grain_count, model.world_count, model.device) if on else (1, 1, model.device)
        self.arrays = WallCostArrays()
        self.arrays.grain_work = wp.zeros(n, dtype=wp.float64, device=dev)
        for name in ("work", "accel_square", "accel_peak", "speed_peak"):
            setattr(self.arrays, name, wp.zeros(r, dtype=wp.float64, device=dev))
        starts = np.zeros(r + 1, dtype=np.int32)
        if on:
            gw = model.grain_world_np
            if gw.size and (np.diff(gw) < 0).any():
                raise ValueError("wall costs need the grains stored world after world")
            starts = np.searchsorted(gw, np.arange(r + 1)).astype(np.int32)
        self.arrays.world_start = wp.array(starts, dtype=wp.int32, device=dev)
        self._starts = starts

    @property
    def grain_work(self):
        return self.arrays.grain_work

    def fold(self, motion: WallMotion, steps: int) -> None:
        if not self.model.features.wall_costs:
            return
        wp.launch(_fold_kernel(self.model.features), dim=self.model.world_count, device=self.model.device,
                  inputs=[int(steps), self.model.world_count, motion.table, motion.accel], outputs=[self.arrays])

    def read(self) -> np.ndarray:
        a = self.arrays
        return np.column_stack([a.work.numpy(), a.accel_square.numpy(), a.accel_peak.numpy(), a.speed_peak.numpy()])

    def reset(self, w: int, values=(0.0, 0.0, 0.0, 0.0)) -> None:
        """World ``w``'s accumulators set to ``values`` (work, sum a^2, max |a|, max |v|) and its grains' to 0."""
        a = self.arrays
        for arr, v in zip((a.work, a.accel_square, a.accel_peak, a.speed_peak), values):
            arr[int(w):int(w) + 1].fill_(float(v))
        a.grain_work[int(self._starts[w]):int(self._starts[w + 1])].zero_()
