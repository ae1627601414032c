"""Prescribed motion of the wall particles (LAMMPS ``fix move wiggle``), tabulated per world and step.

Moving wall particles of world w follow its vibration (:class:`~warpgran.model.Control`)::

    y(n) = y0 + A_w sin(2 pi f_w (n - n0_w) dt),   v_y(n) = 2 pi f_w A_w cos(2 pi f_w (n - n0_w) dt)

at step index n, with n0_w the world's start step (``Control.vibration_start_step``, a whole step index, so
the steps since the start n - n0_w are exact, formed in float64 as float64(n) - float64(n0_w)): the phase is a
function of the steps since the start alone (not of the global clock), which makes a recycled world's
trajectory independent of when and in which slot it started.

A motion law depends on the world and the time only, so it is evaluated once per world and step -- in float64,
so that the phase keeps its precision over 2e6 vibration periods -- into a table of ``steps x R`` entries
(offset, velocity), for a whole chunk of steps in one launch before the chunk. The force kernel reads its row:
no transcendental functions (and none of their registers) in the hot loop. Wall particles are never
integrated: their positions and velocities come from the table at the time of each force evaluation.
"""

import functools
import math

import warp as wp

from .model import Control, Features, Model, control_arrays_type

__all__ = ["WallMotion"]


@functools.lru_cache(maxsize=None)
def _tabulate_kernel(features: Features):
    pvec2 = features.precision.position_vec2
    p_t = features.precision.position_scalar
    ControlArrays = control_arrays_type(features)
    two_pi = 2.0 * math.pi  # a closure constant keeps float64; an inline 2.0 * math.pi would be float32

    @wp.kernel(module="unique", enable_backward=False)
    def tabulate_wall_motion(
        control: ControlArrays, clock: wp.array(dtype=wp.int64), step0: wp.float64, dt: wp.float64,
        world_count: int, table_out: wp.array(dtype=pvec2),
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


class WallMotion:
    """``table`` ((steps * R,) vec2 in the model's position precision): (y offset, v_y) of world w's moving
    wall particles at row k. None-free:
    a model without moving walls gets a one-entry dummy table that no kernel reads."""

    def __init__(self, model: Model, *, steps: int):
        self.model = model
        self.steps = int(steps)
        moving = model.features.moving_walls
        size = self.steps * model.world_count if moving else 1
        self.table = wp.zeros(size, dtype=model.precision.position_vec2, device=model.device)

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
                  outputs=[self.table])
