"""The fill of a pool batch, two ways side by side in one run: the overlap rule in numpy (hopper.random_fill,
one fill per thread, the way batches were filled before 2026-12-24) and in a Warp kernel (hopper.random_fills,
as warpgran.scene.build_fill now does: on the CPU a share of the seeds per thread, on a GPU one call).

Each way fills the same ``--seeds`` fill seeds of the scene (the paper's: 50000 candidates per hopper), the two
alternate ``--rounds`` times, and the grains must be the same bit for bit. Also times the whole batch build
(``build_fill``: the fills and the ModelBuilder) once.

    python tools/bench_fill.py [--scene scenes/hopper_paper.toml] [--seeds 64] [--device cpu] [--rounds 3]

Appends one record to --out (default docs/benchmarks/fill.json) and prints a table.
"""

import argparse
import concurrent.futures
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from arguments import require_at_least  # tools/, the script's own folder

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "hopper_paper.toml"))
    ap.add_argument("--seeds", type=int, default=64)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "fill.json"))
    args = ap.parse_args()
    require_at_least(args, "bench_fill", ("seeds", "rounds"))
    from records import append_records, read_records

    read_records(args.out)
    from warpgran import hopper as hp
    from warpgran import scene as sc
    from warpgran.runtime import init_warp

    wp = init_warp()
    scene = sc.load_scene(args.scene)
    geom = sc.geometry_of(scene)
    radii = tuple(0.5 * d for d in scene.grains.diameters)
    seeds = list(range(1, args.seeds + 1))
    cores = os.cpu_count() or 1
    try:
        dev = wp.get_device(args.device)
    except (ValueError, RuntimeError) as e:
        sys.exit(f"bench_fill: --device {args.device}: {e}")

    def numpy_way():
        def one(seed):
            return hp.random_fill(geom, scene.grains.candidates, np.random.default_rng(seed), radii=radii,
                                  y_range=scene.grains.fill_height)
        with concurrent.futures.ThreadPoolExecutor(max_workers=min(len(seeds), cores)) as ex:
            return list(ex.map(one, seeds))

    def kernel_way():
        def part(p):
            return hp.random_fills(geom, scene.grains.candidates, p, radii=radii, y_range=scene.grains.fill_height,
                                   device=dev)
        if dev.is_cuda:
            return part(seeds)
        size = max(1, min(hp.FILL_WORLDS_PER_LAUNCH, -(-len(seeds) // cores)))
        with concurrent.futures.ThreadPoolExecutor(max_workers=min(len(seeds), cores)) as ex:
            return [f for ps in ex.map(part, [seeds[k:k + size] for k in range(0, len(seeds), size)]) for f in ps]

    kernel_way()  # compile the kernel first
    times = {"numpy": [], "kernel": []}
    results = {}
    for _ in range(args.rounds):
        for name, way in (("numpy", numpy_way), ("kernel", kernel_way)):
            t0 = time.perf_counter()
            results[name] = way()
            times[name].append(time.perf_counter() - t0)
    same = all(a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
               for a, b in zip(results["numpy"], results["kernel"]))
    if not same:
        sys.exit("bench_fill: the two ways gave different grains")
    t0 = time.perf_counter()
    sc.build_fill(scene, seeds=seeds, device=dev)
    build = time.perf_counter() - t0
    machine = (dev.name if dev.is_cuda else f"CPU ({platform.processor() or platform.machine()})") + \
        f", {cores} cores"
    rec = {"date": datetime.date.today().isoformat(), "machine": machine, "device": str(dev),
           "scene": Path(args.scene).name, "seeds": len(seeds), "candidates": scene.grains.candidates,
           "seconds": times, "fastest": {k: min(v) for k, v in times.items()},
           "speedup_of_fastest": min(times["numpy"]) / min(times["kernel"]), "same_grains_bitwise": same,
           "build_fill_seconds": build}
    append_records(args.out, rec)
    print(f"{machine}: {len(seeds)} fills of {scene.grains.candidates} candidates ({Path(args.scene).name})")
    print("way     fastest s   all s")
    for k, v in times.items():
        print(f"{k:7s} {min(v):9.2f}   {', '.join(f'{t:.2f}' for t in v)}")
    print(f"speed-up {rec['speedup_of_fastest']:.2f}; the same grains: {same}; build_fill of the batch {build:.2f} s")


if __name__ == "__main__":
    main()
