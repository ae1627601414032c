"""The whole protocol's throughput on a scene, beside the step alone, in one run (docs/performance.md).

The engine benchmark times the step on a settled packing, where rebuilds are rare. The protocol also fills,
settles, opens and clogs (grains falling, so the neighbour lists are rebuilt often, and the host looks at
every world at each check), then vibrates the clogs with a rebuild and a look at every period. This tool times
each phase on R worlds for a bounded time and reports its grain-steps per second (grains launched times steps,
the engine benchmark's measure) beside the step alone on the same R:

1. **pool**: ``make_pool`` with R fill seeds in one batch (the paper's way), for at most ``--pool-seconds``
   (then abandoned: the fill, settle and open of R hoppers, and their clogs where they come in time);
2. **vibration**: R replicas at ``--gamma`` vibrated for ``--vib-seconds`` (``run_vibration`` with R slots),
   started from the clogs of a pool of ``--vib-states`` fill seeds (made first, timed apart), replica k from
   clog k mod n, uncensored within the window;
3. **step alone**: ``Simulator.run`` of R worlds of the benchmark's settled paper hopper
   (tools/data/hopper_settled_1600.npz, tools/bench_engine.py) at the same precision.

Each phase's time includes what the protocol does around the step (building the batch, recording its graphs,
the host's checks), since that is what a user's run pays, and the host's building of the batches is also given
apart (``build_seconds``; the fill's random drops are most of it, about 0.5 s per paper hopper on one core, in
threads); the kernels are compiled before timing.

    python tools/bench_protocol.py --device cuda --worlds 1000 [--precision float64] [--pool-seconds 120]
    python tools/bench_protocol.py --scene scenes/hopper_small.toml --worlds 4 --pool-seconds 20   # CPU check

Results are appended to --out (default docs/benchmarks/protocol.json); the last lines print the table.
"""

import argparse
import datetime
import sys
import time
from pathlib import Path

import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))
import bench_engine  # noqa: E402
from arguments import require_at_least, require_positive  # noqa: E402
from packing import load_packing  # noqa: E402
from records import append_records, read_records  # noqa: E402
import warpgran as wg  # noqa: E402
from warpgran.precision import PRECISIONS  # noqa: E402
from warpgran.protocol import Replica, make_pool, run_vibration  # noqa: E402
from warpgran.scene import load_scene  # noqa: E402


class Deadline:
    """A callable that turns true ``seconds`` after it is made; ``hit`` says whether it ever answered true (the
    phase was cut short rather than finished)."""

    def __init__(self, seconds):
        self.end, self.hit = time.perf_counter() + seconds, False

    def __call__(self):
        self.hit = self.hit or time.perf_counter() > self.end
        return self.hit


def timed(fn, **kw):
    """(result, seconds, counters) of ``fn(counters=..., **kw)`` with the device synchronised on both sides."""
    counters = {}
    wp.synchronize()
    t0 = time.perf_counter()
    out = fn(counters=counters, **kw)
    wp.synchronize()
    return out, time.perf_counter() - t0, counters


def phase(name, seconds, counters, **extra):
    """A phase's record: its counters (warpgran.protocol.count_work), its grain-steps per second over the whole
    phase and over the phase less the host's building of its batches (``stepping``)."""
    rate = counters.get("grain_steps", 0) / seconds if seconds > 0 else float("nan")
    stepping = seconds - counters.get("build_seconds", 0.0)
    per_k = 1000.0 * counters.get("rebuilds", 0) / max(counters.get("steps", 0), 1)
    return {"phase": name, "seconds": seconds, **counters, "grain_steps_per_s": rate,
            "stepping_grain_steps_per_s": counters.get("grain_steps", 0) / stepping if stepping > 0 else float("nan"),
            "rebuilds_per_1000_steps": per_k, **extra}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "hopper_paper.toml"))
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, default=1000, help="R: fill seeds of the pool phase, replicas vibrated")
    ap.add_argument("--precision", choices=PRECISIONS, help="default: the scene's")
    ap.add_argument("--pool-seconds", type=float, default=120.0)
    ap.add_argument("--vib-states", type=int, default=8, help="fill seeds of the pool the replicas start from")
    ap.add_argument("--vib-seconds", type=float, default=120.0)
    ap.add_argument("--gamma", type=float, default=14.0)
    ap.add_argument("--seed", type=int, default=1, help="the first fill seed")
    ap.add_argument("--step-steps", type=int, default=5000, help="steps of each timed step-alone run")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "protocol.json"))
    args = ap.parse_args()
    require_at_least(args, "bench_protocol", ("worlds", "vib_states", "step_steps"))
    require_positive(args, "bench_protocol", ("pool_seconds", "vib_seconds"))
    read_records(args.out)  # a bad --out refused now, not after every phase has run

    wp.init()
    try:
        device = wp.get_device(args.device)
        scene = load_scene(args.scene)
    except (ValueError, RuntimeError, wg.ConfigError) as err:  # a device Warp does not have, a bad scene file
        sys.exit(f"bench_protocol: {err}")
    if args.precision is not None:
        scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"precision": args.precision})})
    prec = scene.numerics.precision
    R = args.worlds
    print(f"{scene.name} on {device} ({device.name}), {prec}, R = {R}", flush=True)

    # compile every kernel of both phases (one check of a one-world fill, one period of a one-world vibration)
    make_pool(scene, seed_count=1, slots=1, device=args.device, progress=None, interrupted=Deadline(0.0))

    # 2a. the clogs the vibration starts from (made first: the pool phase below is abandoned unfinished)
    (states, rejected), pool_small_s, pool_small = timed(
        make_pool, scene=scene, seed_count=args.vib_states, slots=args.vib_states, first_seed=args.seed,
        device=args.device, progress="stderr")
    if not states:
        sys.exit(f"bench_protocol: none of the {args.vib_states} fill seeds from {args.seed} clogged with enough "
                 f"grains ({len(rejected)} rejected); try another --seed")
    run_vibration(scene, states[:1], [Replica(0, args.gamma, 1.0)], slots=1, device=args.device, progress=None)

    # 1. the pool phase on R worlds, bounded
    cut = Deadline(args.pool_seconds)
    (made, _), pool_s, pool = timed(
        make_pool, scene=scene, seed_count=R, slots=R, first_seed=args.seed + args.vib_states, device=args.device,
        progress="stderr", interrupted=cut)
    rows = [phase("pool (fill, settle, open, clog)", pool_s, pool, finished=not cut.hit, clogs=len(made),
                  limit_seconds=args.pool_seconds),
            phase(f"pool of the vibration's {args.vib_states} seeds", pool_small_s, pool_small, finished=True,
                  clogs=len(states))]

    # 2b. the vibration phase on R replicas, bounded
    replicas = [Replica(k % len(states), args.gamma, 1e9) for k in range(R)]
    cut = Deadline(args.vib_seconds)
    results, vib_s, vib = timed(run_vibration, scene=scene, pool=states, replicas=replicas, slots=R,
                                device=args.device, progress="stderr", should_stop=cut)
    unclogged = sum(1 for r in results if r is not None and not r.get("censored", True))
    rows.append(phase(f"vibration (Gamma = {args.gamma:g})", vib_s, vib, finished=not cut.hit,
                      unclogged=unclogged, limit_seconds=args.vib_seconds))

    # 3. the step alone on R worlds of the settled paper hopper
    packing = load_packing(bench_engine.PACKING)
    sim = wg.Simulator(bench_engine.build(packing, R, args.device, prec), dt=scene.numerics.dt,
                       skin=scene.numerics.skin, neighbor_capacity=scene.numerics.neighbor_capacity)
    sim.run(201)  # compiled and recorded (bench_cpu_lammps.warpgran_sim says why 201)
    rebuilds0, steps0 = sim.neighbors.rebuild_count, sim.steps
    _, times = bench_engine.time_run(sim, args.step_steps, 3)
    steps = sim.steps - steps0
    step_counts = {"batches": 1, "steps": steps, "grain_steps": sim.model.grain_count * steps,
                   "rebuilds": sim.neighbors.rebuild_count - rebuilds0, "worlds": R, "build_seconds": 0.0}
    rows.append(phase("step alone (settled hopper)", sum(times), step_counts, note="3 runs"))
    step_rate = rows[-1]["grain_steps_per_s"]
    for r in rows:
        r["of_step_alone"] = r["grain_steps_per_s"] / step_rate
        r["stepping_of_step_alone"] = r["stepping_grain_steps_per_s"] / step_rate

    rec = {"date": datetime.date.today().isoformat(), "device": device.name, "device_alias": str(device),
           "scene": scene.name, "precision": prec, "worlds": R, "dt": scene.numerics.dt, "phases": rows}
    append_records(args.out, rec)
    print(f"\n{scene.name}, {device.name}, {prec}, R = {R} (grain-steps: grains launched x steps)")
    print(f"{'phase':40s} {'seconds':>8s} {'build s':>8s} {'steps':>9s} {'rebuilds/1k':>11s} {'grain-steps/s':>14s} "
          f"{'of step':>8s} {'less build':>10s}")
    for r in rows:
        print(f"{r['phase']:40s} {r['seconds']:8.1f} {r['build_seconds']:8.1f} {r['steps']:9d} "
              f"{r['rebuilds_per_1000_steps']:11.2f} {r['grain_steps_per_s']:14.3e} {r['of_step_alone']:8.2f} "
              f"{r['stepping_of_step_alone']:10.2f}")


if __name__ == "__main__":
    main()
