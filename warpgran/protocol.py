"""The clog-unclog protocol per world (SPEC §3), for a batch of replicas in one simulation.

Each world goes through its own stages with its own clock; the host looks at all worlds every
``check_steps`` steps (a few small per-world arrays computed on the device, :mod:`warpgran.events`):

1. SETTLE -- filled (the scene's random drop) with the outlet closed by a lid, until the world's kinetic
   energy is below ``protocol.settle_kinetic_energy`` (or ``settle_time_limit``);
2. FLOW -- the lid is removed; grains below the outlet (y < -exit_depth) leave the world; clogged when no
   grain has left for ``protocol.clog_time`` and the kinetic energy is below ``protocol.clog_kinetic_energy``;
   a clog with fewer than ``protocol.min_grains`` grains left is rejected;
3. VIBRATE -- the clogging arch is detected (:mod:`warpgran.arches`), the inclined walls vibrate at
   (f, Gamma) from this moment, until the first grain centre passes below the outlet (y < 0): the unclogging
   time, in vibration periods, measured to one check interval; or until ``protocol.t_max_periods``
   (right-censored);
4. DONE.

This version runs one replica per world (no recycling of finished worlds) and checks the unclogging at the
check interval, so a time is known to ``check_steps`` steps; results are appended to a
:class:`~warpgran.io.ResultsWriter` as worlds finish.
"""

import enum
import math
import sys
import time

import numpy as np
import warp as wp

from .arches import find_arch
from .events import WorldIndex, count_below, remove_below, world_kinetic_energy
from .scene import Scene, build_fill
from .simulate import Simulator

__all__ = ["Stage", "run_replicas"]


class Stage(enum.IntEnum):
    SETTLE = 0
    FLOW = 1
    VIBRATE = 2
    DONE = 3
    REJECTED = 4


def run_replicas(scene: Scene, *, seeds, gamma: float, device="cpu", writer=None, check_steps: int = 1000,
                 settle_time_limit: float = 200.0, exit_depth: float = 1.0, progress=sys.stderr) -> list[dict]:
    """Run the protocol for one replica per seed at vibration ``gamma``; returns a dict per replica (and
    appends each finished replica to ``writer``)."""
    from . import hopper as hp

    seeds = list(seeds)
    model, lid_walls = build_fill(scene, seeds=seeds, device=device)
    R = model.world_count
    num = scene.numerics
    check_steps = max(2, (check_steps // 2) * 2)
    sim = Simulator(model, dt=num.dt, skin=num.skin, neighbor_capacity=num.neighbor_capacity,
                    graph_steps=check_steps)
    geom = hp.HopperGeometry(width=scene.hopper.width, outlet=scene.hopper.outlet, angle=scene.hopper.angle,
                             wall_diameter=scene.hopper.wall_diameter, wall_spacing=scene.hopper.wall_spacing)
    lid = np.zeros(model.wall_particle_count, dtype=bool)
    lid[lid_walls] = True
    index = WorldIndex(model)
    energy = wp.zeros(R, dtype=wp.float64, device=model.device)
    active = wp.zeros(R, dtype=wp.int32, device=model.device)
    exits = wp.zeros(R, dtype=wp.int32, device=model.device)
    unclog = wp.zeros(R, dtype=wp.int32, device=model.device)
    period = 1.0 / scene.vibration.frequency
    amp = np.zeros(R)
    start = np.zeros(R)
    stage = np.full(R, Stage.SETTLE)
    last_exit = np.zeros(R)
    last_exits = np.zeros(R, dtype=np.int64)
    t_vib = np.full(R, np.nan)
    results = [None] * R
    t0 = time.perf_counter()
    tty = progress is not None and hasattr(progress, "isatty") and progress.isatty()
    last_report, last_counts = -math.inf, None

    def finish(w, **fields):
        row = dict(gamma=gamma, outlet_width=scene.hopper.outlet, seed=seeds[w], **fields)
        results[w] = row
        if writer is not None:
            angles = row.pop("angles", None)
            writer.add_replica(angles=angles, **{k: row[k] for k in ("gamma", "outlet_width", "unclog_time",
                                                                      "censored", "grains_left", "arch_size",
                                                                      "t_max", "seed")})
            row["angles"] = angles

    while (stage < Stage.DONE).any():
        sim.run(check_steps)
        now = sim.time
        world_kinetic_energy(model, sim.state, sim.control, index, energy=energy, active_count=active)
        ke, left = energy.numpy(), active.numpy()
        flowing = stage == Stage.FLOW
        if flowing.any():
            remove_below(model, sim.state, sim.control, sim.neighbors, y_exit=-exit_depth, exits=exits)
        ex = exits.numpy()
        vib = stage == Stage.VIBRATE
        if vib.any():
            count_below(model, sim.state, sim.control, y_line=0.0, count=unclog)
            below = unclog.numpy() > 0
        else:
            below = np.zeros(R, dtype=bool)
        x = None
        for w in range(R):
            if stage[w] == Stage.SETTLE and (ke[w] < scene.protocol.settle_kinetic_energy or now > settle_time_limit):
                sim.remove_wall_particles(np.flatnonzero(lid & (model.wall_world_np == w)))
                stage[w], last_exit[w], last_exits[w] = Stage.FLOW, now, ex[w]
            elif stage[w] == Stage.FLOW:
                if ex[w] > last_exits[w]:
                    last_exit[w], last_exits[w] = now, ex[w]
                elif now - last_exit[w] > scene.protocol.clog_time and ke[w] < scene.protocol.clog_kinetic_energy:
                    if left[w] < scene.protocol.min_grains:
                        stage[w] = Stage.REJECTED
                        results[w] = dict(seed=seeds[w], rejected=True, grains_left=int(left[w]))
                        continue
                    if x is None:
                        x = sim.state.x.numpy().astype(np.float64)
                        on = sim.control.grain_active.numpy() != 0
                    sel = np.flatnonzero((model.grain_world_np == w) & on)
                    walls = model.wall_world_np == w
                    arch = find_arch(x[sel], model.grain_radius_np[sel], model.wall_position_np[walls & ~lid],
                                     model.wall_radius_np[walls & ~lid], outlet_center=geom.width / 2)
                    results[w] = dict(arch_size=len(arch.grains), angles=arch.angles, grains_left=int(left[w]))
                    amp[w], start[w], t_vib[w] = scene.vibration.amplitude(gamma), now, now
                    sim.control.set_vibration(amp, scene.vibration.frequency, start)
                    stage[w] = Stage.VIBRATE
            elif stage[w] == Stage.VIBRATE:
                elapsed = round((now - t_vib[w]) / period, 9)
                if below[w] or elapsed >= scene.protocol.t_max_periods:
                    info = results[w]
                    amp[w] = 0.0
                    sim.control.set_vibration(amp, scene.vibration.frequency, start)
                    stage[w] = Stage.DONE
                    finish(w, unclog_time=elapsed if below[w] else math.nan, censored=not below[w],
                           grains_left=info["grains_left"], arch_size=info["arch_size"], angles=info["angles"],
                           t_max=scene.protocol.t_max_periods)
        if progress is not None:
            # a live line on a terminal; in a log, one line when a world changes stage or every 30 s
            counts = {s.name.lower(): int((stage == s).sum()) for s in Stage}
            wall = time.perf_counter() - t0
            if tty or counts != last_counts or wall - last_report > 30.0:
                rate = model.grain_count * sim.steps / wall
                line = (f" t = {now:8.1f}  " + "  ".join(f"{k} {v}" for k, v in counts.items()) +
                        f"  ({rate:.2e} grain-steps/s, {wall:.0f} s)")
                print(("\r" + line) if tty else line, end="" if tty else "\n", file=progress, flush=True)
                last_report, last_counts = wall, counts
    if tty:
        print(file=progress)
    return results
