"""Settle one paper-sized hopper (W = 20, L = 4.2, 1600 bidisperse grains, outlet closed by a lid) and save it.

The settled packing is the input of the engine benchmark (tools/bench_engine.py) and of the LAMMPS
side-by-side run; tools/packing.py owns the file (every geometry field stored, outlet_reading included). Usage: python
tools/make_packing.py [--grains 1600] [--out tools/data/hopper_settled_1600.npz]
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import warpgran as wg  # noqa: E402
from warpgran import hopper as hp  # noqa: E402
from packing import HOPPER, save_packing  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--grains", type=int, default=1600)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--max-time", type=float, default=60.0, help="settling time limit (sqrt(d1/g))")
    ap.add_argument("--ke-per-grain", type=float, default=1e-8, help="stop when KE / grain is below this")
    ap.add_argument("--out", default=str(HOPPER))
    args = ap.parse_args()
    wp.config.quiet = True
    geom = hp.HopperGeometry()
    pos, rad = hp.lattice_fill(geom, args.grains, np.random.default_rng(args.seed))
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=1)
    b.add_grains(world=0, positions=pos, radii=rad, material=hp.GRAIN)
    hp.add_hopper(b, geom, world=0, lid=True)
    hp.add_side_planes(b, geom)
    model = b.finalize(args.device, precision="float64", domain=(0.0, -2.0, geom.width, pos[:, 1].max() + 2.0))
    sim = wg.Simulator(model, dt=args.dt, skin=0.2, neighbor_capacity=40)
    mass = model.grain_mass_np
    chunk = 5000
    t0 = time.time()
    while sim.time < args.max_time:
        sim.run(chunk)
        v = sim.state.v.numpy()
        ke = 0.5 * float((mass[:, None] * v**2).sum())
        y = sim.state.x.numpy()[:, 1]
        print(f"t = {sim.time:7.2f}  KE/grain = {ke / args.grains:.3e}  top = {y.max():.2f}  "
              f"rebuilds = {sim.neighbors.rebuild_count}  wall {time.time() - t0:.0f} s", flush=True)
        if ke / args.grains < args.ke_per_grain:
            break
    x = sim.state.x.numpy()
    save_packing(args.out, x=x, radius=rad, geometry=geom, time=sim.time, ke_per_grain=ke / args.grains)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
