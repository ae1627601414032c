"""Two versions of warpgran's engine side by side on one device in one run: a base tree against this one.

A change to the step kernel is measured here before its speed is claimed (tools/bench_cpu_ab.py is the CPU
path's twin). The base is a folder holding another version's ``warpgran/`` and ``tools/`` (the device machine
has no git: ``git archive BASE warpgran tools scenes pyproject.toml | tar -x -C .dev/base`` makes one here, and
it travels with the run); each side runs in a process of its own (its own compiled kernels) on the engine
benchmark's scene (tools/bench_engine.py: the settled paper hopper, every feature on), the sides alternate
``--rounds`` times per configuration, and each process times ``--repeats`` runs of the same number of steps after
the same warm-up. Each configuration is a precision, a number of worlds R and a launch (block size, register cap).

Both sides must end in the same state, bit for bit (a digest of x, v, omega after every timed run): a change
meant for speed alone that changes the physics is refused here, not timed. The figure compared is each side's
fastest run (``ratio_of_fastest``; the machine's slow spells only ever add time), the medians beside it.

    python tools/bench_gpu_ab.py --base .dev/base --device cuda --worlds 1 1000 --rounds 3 --out $OUT/gpu_ab.json

Appends one record per configuration to --out (default docs/benchmarks/gpu_ab.json) as each is measured, and
prints a table last.
"""

import argparse
import datetime
import hashlib
import json
import platform
import subprocess
import sys
from pathlib import Path

from arguments import require_at_least  # tools/, the script's own folder (imports no warpgran)

ROOT = Path(__file__).resolve().parents[1]
# the fastest launch of each precision at R = 1000 on an H100 (warpgran.simulate.LAUNCH, 2026-12-24); written
# here, not imported, since this process must not import this tree's warpgran before a worker imports its side's
LAUNCHES = {"float32": (128, 64), "float64": (128, 96), "mixed": (128, 72)}


def worker(root, device, precision, worlds, block_dim, max_registers, steps, repeats):
    """In a process of its own: the seconds of each timed run and the state's digest after them, for the
    warpgran at ``root`` (its tools/bench_engine.py builds the scene)."""
    sys.path[:0] = [str(root), str(Path(root) / "tools")]
    import time

    import numpy as np
    import warp as wp

    wp.config.quiet = True
    import bench_engine as be
    from packing import load_packing

    import warpgran as wg

    from warpgran import simulate

    model = be.build(load_packing(be.PACKING), worlds, device, precision)
    # no cap: 0 since the launch defaults to the precision's best (simulate.LAUNCH), None before
    cap = max_registers if hasattr(simulate, "LAUNCH") else (max_registers or None)
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100, block_dim=block_dim,
                       max_registers=cap)
    sim.run(201)  # compile, capture, first rebuild (bench_engine's warm-up)
    seconds = []
    for _ in range(repeats):
        wp.synchronize_device(model.device)
        t0 = time.perf_counter()
        sim.run(steps)
        wp.synchronize_device(model.device)
        seconds.append(time.perf_counter() - t0)
    digest = hashlib.sha256()
    for name in ("x", "v", "omega"):
        digest.update(np.ascontiguousarray(getattr(sim.state, name).numpy()).tobytes())
    return {"seconds": seconds, "digest": digest.hexdigest(), "grains": model.grain_count,
            "warpgran": str(Path(wg.__file__).resolve().parent)}


def run_side(root, args, precision, worlds, block_dim, max_registers, steps):
    proc = subprocess.run([sys.executable, __file__, "--worker", str(root), "--device", args.device,
                           "--precision", precision, "--worlds", str(worlds), "--block-dim", str(block_dim),
                           "--max-registers", str(max_registers), "--steps", str(steps),
                           "--repeats", str(args.repeats)], capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:] or ["no output"]
        sys.exit(f"bench_gpu_ab: the side at {root} failed: {tail[0]}")
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    if Path(got["warpgran"]) != Path(root).resolve() / "warpgran":  # e.g. an installed warpgran ahead on the path
        sys.exit(f"bench_gpu_ab: the side at {root} imported the warpgran at {got['warpgran']}")
    return got


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", help="a folder with the base version's warpgran/ and tools/")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--precision", nargs="+", default=list(LAUNCHES), choices=list(LAUNCHES))
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 1000])
    ap.add_argument("--uncapped", action="store_true", help="also each precision's launch without a register cap")
    ap.add_argument("--grain-steps", type=float, default=1e9, help="work per timed run (sets steps per R)")
    ap.add_argument("--max-steps", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the two sides (default 3)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per process (default 3)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "gpu_ab.json"))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--block-dim", type=int, default=128, help=argparse.SUPPRESS)  # the worker's launch
    ap.add_argument("--max-registers", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        rec = worker(args.worker, args.device, args.precision[0], args.worlds[0], args.block_dim,
                     args.max_registers, args.steps, args.repeats)
        print(json.dumps(rec))
        return
    require_at_least(args, "bench_gpu_ab", ("rounds", "repeats", "max_steps"))
    # records imports warpgran: only here, never in a worker, which must import its own side's
    from records import append_records, read_records

    if args.base is None:
        sys.exit("bench_gpu_ab: --base: required (a folder with the base version's warpgran/ and tools/)")
    base = Path(args.base).resolve()
    if not (base / "warpgran" / "__init__.py").is_file() or not (base / "tools" / "bench_engine.py").is_file():
        sys.exit(f"bench_gpu_ab: --base {args.base}: no warpgran/__init__.py and tools/bench_engine.py there")
    read_records(args.out)  # a bad --out refused now, not after the first measurement
    device_name = device_label(args.device)
    sides = {"base": base, "this": ROOT}
    rows = []
    for prec in args.precision:
        launches = [LAUNCHES[prec]] + ([(LAUNCHES[prec][0], 0)] if args.uncapped else [])
        for worlds in args.worlds:
            for block_dim, cap in launches:
                steps = min(args.max_steps, max(200, int(round(args.grain_steps / (worlds * 1600) / 100.0)) * 100))
                runs = {name: [] for name in sides}
                digests = {name: set() for name in sides}
                grains = None
                for _ in range(args.rounds):
                    for name, root in sides.items():
                        got = run_side(root, args, prec, worlds, block_dim, cap, steps)
                        runs[name] += got["seconds"]
                        digests[name].add(got["digest"])
                        grains = got["grains"]
                same = len(digests["base"] | digests["this"]) == 1
                rate = {name: grains * steps / min(s) for name, s in runs.items()}
                median = {name: grains * steps / sorted(s)[len(s) // 2] for name, s in runs.items()}
                rec = {"device": device_name, "precision": prec, "worlds": worlds, "grains": grains, "steps": steps,
                       "block_dim": block_dim, "max_registers": cap or None, "rounds": args.rounds,
                       "repeats": args.repeats, "seconds": runs,
                       "grain_steps_per_s_fastest": rate, "grain_steps_per_s_median": median,
                       "ratio_of_fastest": rate["this"] / rate["base"],
                       "ratio_of_medians": median["this"] / median["base"], "same_state_bitwise": same,
                       "state_digest": sorted(digests["base"] | digests["this"]),  # to compare launches too
                       "base": str(base), "date": datetime.date.today().isoformat()}
                append_records(args.out, rec)  # each as it comes: a lease taken back keeps what was measured
                rows.append(rec)
                print(f"{prec:8s} R={worlds:5d} block={block_dim} cap={cap or '-':>3}: base {rate['base']:.3e}, "
                      f"this {rate['this']:.3e} grain-steps/s (fastest), x{rec['ratio_of_fastest']:.3f} "
                      f"(medians x{rec['ratio_of_medians']:.3f}); same state: {same}", flush=True)
                if not same:
                    sys.exit(f"bench_gpu_ab: {prec} R={worlds}: the two sides end in different states; a speed "
                             "change must not change the physics")
    by_config = {}
    for r in rows:
        by_config.setdefault((r["precision"], r["worlds"]), set()).update(r["state_digest"])
    for (prec, worlds), found in by_config.items():
        if len(found) > 1:
            print(f"note: {prec} R={worlds}: the launches end in {len(found)} different states", flush=True)
    print(f"\n{device_name}: this tree against {base}")
    print("precision  worlds  block  cap  base grain-steps/s  this grain-steps/s  ratio (fastest)  ratio (medians)")
    for r in rows:
        print(f"{r['precision']:9s} {r['worlds']:7d} {r['block_dim']:6d} {r['max_registers'] or '-':>4} "
              f"{r['grain_steps_per_s_fastest']['base']:19.3e} {r['grain_steps_per_s_fastest']['this']:19.3e} "
              f"{r['ratio_of_fastest']:16.3f} {r['ratio_of_medians']:16.3f}")


def device_label(device):
    """The device's name as the engine benchmark writes it (a CUDA device's own, or the CPU's)."""
    if device.startswith("cuda"):
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                             text=True)
        names = out.stdout.strip().splitlines()
        return names[0] if out.returncode == 0 and names else device
    return f"CPU ({platform.processor() or platform.machine()}, 1 thread)"


if __name__ == "__main__":
    main()
