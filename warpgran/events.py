"""Per-world observables and events on the device, for the protocol's checks without copying grains to the host.

* :func:`world_kinetic_energy` -- E_w = sum over the active grains of world w of (m |v|^2 + I omega^2) / 2,
  accumulated in float64 by one thread per world over its grains in index order (deterministic: no float
  atomics). Velocities are the stored half-step ones (v(t - dt/2), :class:`~warpgran.model.State`), which
  differ from LAMMPS's full-step thermo by O(dt f/m).
* :func:`count_below` -- per world, the active grains whose centre is below a line (the unclogging event);
* :func:`remove_below` -- grains whose centre is below y_exit leave their world (the outlet's exit): they are
  deactivated, counted per world (int atomics, exact), and their worlds' neighbour lists are flagged for
  rebuild, all on the device.

A model's grains of one world need not be contiguous: :class:`WorldIndex` holds them world by world.
"""

import functools

import numpy as np
import warp as wp

from .model import (SOLID_SPHERE_INERTIA, Control, Features, Model, State, control_arrays_type,
                    model_arrays_type, state_arrays_type)

__all__ = ["WorldIndex", "world_kinetic_energy", "remove_below", "count_below"]


class WorldIndex:
    """``grains`` (N,) int32: grain indices sorted by world (stable, so by index within a world);
    ``offsets`` (R + 1,) int32: world w's grains are grains[offsets[w]:offsets[w + 1]]."""

    def __init__(self, model: Model):
        order = np.argsort(model.grain_world_np, kind="stable").astype(np.int32)
        counts = np.bincount(model.grain_world_np, minlength=model.world_count)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        self.grains = wp.array(order, dtype=wp.int32, device=model.device)
        self.offsets = wp.array(offsets, dtype=wp.int32, device=model.device)


@functools.lru_cache(maxsize=None)
def _kernels(features: Features):
    p_t = features.precision.position_scalar
    ModelArrays = model_arrays_type(features)
    ControlArrays = control_arrays_type(features)
    StateArrays = state_arrays_type(features)
    half_inertia = 0.5 * SOLID_SPHERE_INERTIA  # a closure constant keeps float64 (an inline 0.5 * 0.4 would not)

    @wp.kernel(module="unique", enable_backward=False)
    def kinetic_energy(m: ModelArrays, control: ControlArrays, state_in: StateArrays,
                       grains: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32),
                       energy_out: wp.array(dtype=wp.float64), active_count_out: wp.array(dtype=wp.int32)):
        w = wp.tid()
        e = wp.float64(0.0)
        n = int(0)
        for k in range(offsets[w], offsets[w + 1]):
            i = grains[k]
            if control.grain_active[i] != 0:
                mass = wp.float64(m.grain_mass[i])
                r = wp.float64(m.grain_radius[i])
                vi = state_in.v[i]
                vx = wp.float64(vi[0])
                vy = wp.float64(vi[1])
                wz = wp.float64(state_in.omega[i])
                e += wp.float64(0.5) * mass * (vx * vx + vy * vy) + wp.float64(half_inertia) * mass * r * r * wz * wz
                n += 1
        energy_out[w] = e
        active_count_out[w] = n

    @wp.kernel(module="unique", enable_backward=False)
    def below(m: ModelArrays, state_in: StateArrays, y_exit: p_t,
              grain_active_out: wp.array(dtype=wp.int32), exits_out: wp.array(dtype=wp.int32),
              world_rebuild_out: wp.array(dtype=wp.int32), rebuild_any_out: wp.array(dtype=wp.int32)):
        # grain_active_out is updated in place (read, and cleared for a grain that leaves): the Control's
        # array goes among the outputs alone, not inside its (read-only) struct
        i = wp.tid()
        if grain_active_out[i] == 0:
            return
        if state_in.x[i][1] < y_exit:
            grain_active_out[i] = 0
            w = m.grain_world[i]
            wp.atomic_add(exits_out, w, 1)
            wp.atomic_max(world_rebuild_out, w, 1)
            wp.atomic_max(rebuild_any_out, 0, 1)

    @wp.kernel(module="unique", enable_backward=False)
    def count_below_kernel(m: ModelArrays, control: ControlArrays, state_in: StateArrays, y_line: p_t,
                           count_out: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if control.grain_active[i] != 0:
            if state_in.x[i][1] < y_line:
                wp.atomic_add(count_out, m.grain_world[i], 1)

    return kinetic_energy, below, count_below_kernel


def world_kinetic_energy(model: Model, state: State, control: Control, index: WorldIndex, *, energy: wp.array,
                         active_count: wp.array) -> None:
    """Fill ``energy`` (R,) float64 with each world's kinetic energy (M g d1) and ``active_count`` (R,) int32
    with its active grains (device only, graph-safe)."""
    kernel = _kernels(model.features)[0]
    wp.launch(kernel, dim=model.world_count, device=model.device,
              inputs=[model.arrays, control.arrays, state.arrays, index.grains, index.offsets],
              outputs=[energy, active_count])


def remove_below(model: Model, state: State, control: Control, neighbors, *, y_exit: float,
                 exits: wp.array) -> None:
    """Deactivate every active grain with y < ``y_exit``, add them to ``exits`` (R,) int32 per world and rebuild
    the neighbour lists of those worlds at once (a conditional rebuild, so device only and graph-safe): the
    next force evaluation no longer sees them."""
    kernel = _kernels(model.features)[1]
    wp.launch(kernel, dim=model.grain_count, device=model.device,
              inputs=[model.arrays, state.arrays, model.precision.position_scalar(y_exit)],
              outputs=[control.grain_active, exits, neighbors.world_rebuild, neighbors.rebuild_any])
    wp.capture_if(neighbors.rebuild_any, on_true=functools.partial(neighbors.rebuild, state.x, control))


def count_below(model: Model, state: State, control: Control, *, y_line: float, count: wp.array) -> None:
    """count[w] = number of active grains of world w whose centre is below ``y_line`` (``count`` is zeroed
    first; device only). The unclogging event: the first grain centre below the outlet."""
    count.zero_()
    wp.launch(_kernels(model.features)[2], dim=model.grain_count, device=model.device,
              inputs=[model.arrays, control.arrays, state.arrays, model.precision.position_scalar(y_line)],
              outputs=[count])
