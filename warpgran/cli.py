"""Command line: ``warpgran settle`` (batched fill and settle of small hoppers; the README's main job) and
``warpgran analyze`` (the paper's figures and numbers from a results file).

Run ``warpgran --help`` or ``warpgran settle --help``.
"""

import argparse
import math
import sys
import time

import numpy as np

__all__ = ["main"]


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be an integer >= 1")
    return value


def _positive_float(text):
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{value}: must be a finite number > 0")
    return value


def _parser():
    ap = argparse.ArgumentParser(prog="warpgran", description="Batched quasi-2D granular dynamics on NVIDIA Warp.")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser(
        "settle", help="fill hoppers with random grains and let them settle (outlet closed)",
        description="Fill WORLDS hoppers (one seed each) with bidisperse grains on a loose lattice, let them "
                    "settle under gravity with the outlet closed until the kinetic energy per grain is below "
                    "--ke-per-grain (or --max-time), and write the result to an HDF5 file.")
    s.add_argument("--worlds", type=_positive_int, default=4, help="number of hopper replicas (default 4)")
    s.add_argument("--grains", type=_positive_int, default=200, help="grains per hopper (default 200)")
    s.add_argument("--width", type=_positive_float, default=12.0, help="hopper width W in d1 (default 12)")
    s.add_argument("--outlet", type=_positive_float, default=4.2, help="outlet width L in d1 (default 4.2)")
    s.add_argument("--seed", type=int, default=0, help="seed of world 0; world k uses seed + k")
    s.add_argument("--device", default="cpu", help="Warp device: cpu or cuda[:N] (default cpu)")
    s.add_argument("--precision", choices=["float32", "float64"], default="float32")
    s.add_argument("--dt", type=_positive_float, default=1e-4, help="time step in sqrt(d1/g) (default 1e-4)")
    s.add_argument("--ke-per-grain", type=_positive_float, default=1e-4,
                   help="stop when every world's kinetic energy per grain is below this (default 1e-4)")
    s.add_argument("--max-time", type=_positive_float, default=40.0, help="time limit in sqrt(d1/g) (default 40)")
    s.add_argument("--out", default="settle.h5", help="HDF5 output file (default settle.h5)")
    r = sub.add_parser(
        "run", help="the clog-unclog protocol for a batch of replicas of a scene",
        description="Fill, settle, open, clog and vibrate REPLICAS hoppers of SCENE (one world each, seeds "
                    "--seed .. --seed + REPLICAS - 1) at each --gamma, and append every finished replica to --out "
                    "(schema: docs/results.md). Progress (stages, rate) on stderr.")
    r.add_argument("scene", help="scene file (scenes/*.toml)")
    r.add_argument("--device", default="cpu", help="Warp device: cpu or cuda[:N] (default cpu)")
    r.add_argument("--replicas", type=_positive_int, default=4, help="replicas per Gamma (default 4)")
    r.add_argument("--gamma", type=_positive_float, nargs="+", help="vibration strengths (default: the scene's)")
    r.add_argument("--seed", type=int, default=1, help="seed of the first replica (default 1)")
    r.add_argument("--check-steps", type=_positive_int, default=1000,
                   help="steps between the host's looks at the worlds (default 1000 = one period at dt 1e-4)")
    r.add_argument("--out", default="results.h5", help="HDF5 results file (default results.h5)")
    a = sub.add_parser(
        "analyze", help="the paper's figures and numbers from a results file",
        description="Read RESULTS.h5 (schema: docs/results.md) and write into --out the unclogging-time CCDF "
                    "and PDF per (Gamma, L), and for arches with angle series the TAMSD, <delta^2> against T, "
                    "phi(xi) and EB against Delta/T beside a CTRW of the same alpha and T, and the ensemble MSD "
                    "(PNG), plus summary.json and summary.txt.")
    a.add_argument("results", help="HDF5 results file")
    a.add_argument("--out", default="analysis", help="output folder (default ./analysis)")
    a.add_argument("--margin", type=_positive_int, default=100,
                   help="periods between the end of a TAMSD window and the arch's unclogging (default 100)")
    a.add_argument("--walkers", type=_positive_int, default=2000,
                   help="CTRW walkers simulated for the model EB beside the data (default 2000)")
    return ap


def settle(args) -> int:
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    from . import hopper as hp
    from .io import SettleWriter
    from .model import ModelBuilder
    from .simulate import Simulator

    geom = hp.HopperGeometry(width=args.width, outlet=args.outlet)
    b = ModelBuilder(materials=hp.paper_materials(), world_count=args.worlds)
    top = 0.0
    for w in range(args.worlds):
        pos, rad = hp.lattice_fill(geom, args.grains, np.random.default_rng(args.seed + w))
        b.add_grains(world=w, positions=pos, radii=rad, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=True, moving=False)
        top = max(top, float(pos[:, 1].max()))
    hp.add_side_planes(b, geom)
    model = b.finalize(args.device, precision=args.precision, domain=(0.0, -2.0, geom.width, top + 2.0))
    sim = Simulator(model, dt=args.dt, skin=0.2, neighbor_capacity=40)
    mass = model.grain_mass_np[:, None]
    world = model.grain_world_np
    chunk = max(2, int(round(0.5 / args.dt / 2)) * 2)  # report every 0.5 time units
    print(f"settling {args.worlds} hoppers x {args.grains} grains (W = {geom.width}, L = {geom.outlet}) on "
          f"{model.device} in {args.precision}, dt = {args.dt}", flush=True)
    t0 = time.perf_counter()
    with SettleWriter(args.out, model=model, dt=args.dt) as out:
        while True:
            sim.run(chunk)
            v = sim.state.v.numpy().astype(np.float64)
            ke = np.bincount(world, weights=0.5 * (mass * v * v).sum(axis=1), minlength=args.worlds)
            out.append(sim.time, ke)
            worst = float(ke.max()) / args.grains
            rate = model.grain_count * sim.steps / (time.perf_counter() - t0)
            print(f"  t = {sim.time:6.1f}  max KE/grain = {worst:.2e}  ({rate:.2e} grain-steps/s)", flush=True)
            if worst < args.ke_per_grain or sim.time >= args.max_time:
                break
        x = sim.state.x.numpy().astype(np.float64)
        out.finish(x)
    y_top = np.array([x[world == w, 1].max() for w in range(args.worlds)])
    settled = ke / args.grains < args.ke_per_grain
    print(f"\n world  grains  KE/grain   top (d1)  settled")
    for w in range(args.worlds):
        print(f" {w:5d}  {args.grains:6d}  {ke[w] / args.grains:.2e}  {y_top[w]:8.2f}  {'yes' if settled[w] else 'no'}")
    print(f"\nwrote {args.out}: {sim.steps} steps, {time.perf_counter() - t0:.1f} s wall")
    return 0 if settled.all() else 1


def analyze(args) -> int:
    from pathlib import Path

    from .analyze import analyze as run

    if not Path(args.results).is_file():
        print(f"warpgran analyze: {args.results}: no such file", file=sys.stderr)
        return 2
    res = run(args.results, args.out, margin=args.margin, walkers=args.walkers)
    print(res["table"], end="")
    print(f"wrote {len(res['summary']['figures'])} figures, summary.json and summary.txt to {args.out}")
    return 0


def run(args) -> int:
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    from .errors import ConfigError
    from .io import ResultsWriter
    from .protocol import run_replicas
    from .scene import load_scene

    try:
        scene = load_scene(args.scene)
    except (ConfigError, OSError) as e:
        print(f"warpgran run: {e}", file=sys.stderr)
        return 2
    gammas = args.gamma or scene.vibration.gamma
    seeds = list(range(args.seed, args.seed + args.replicas))
    with ResultsWriter(args.out, attrs={"scene": scene.text, "scene_path": scene.path, "device": args.device,
                                        "dt": scene.numerics.dt, "seeds": seeds}) as writer:
        for g in gammas:
            print(f"Gamma = {g:g}: {args.replicas} replicas of {scene.name} on {args.device}", file=sys.stderr)
            res = run_replicas(scene, seeds=seeds, gamma=g, device=args.device, writer=writer,
                               check_steps=args.check_steps)
            done = [r for r in res if not r.get("rejected")]
            print(f"Gamma = {g:g}: {len(done)} clogged and vibrated, {len(res) - len(done)} rejected, "
                  f"{sum(r['censored'] for r in done)} censored; unclogging times (periods): "
                  + ", ".join("censored" if r["censored"] else f"{r['unclog_time']:g}" for r in done))
    print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "settle":
        return settle(args)
    if args.command == "run":
        return run(args)
    if args.command == "analyze":
        return analyze(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
