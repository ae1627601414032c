"""Kinetic energy of a settling paper hopper against time, float32, float64 and mixed (same fill, seed 1).

The settle and clog thresholds of a scene must be reachable: this records how far the total kinetic energy
falls in each precision. Writes docs/benchmarks/settle_floor.json (one record per precision: times and total
kinetic energy every time unit, the device, the date) and prints a short table.

    python tools/settle_floor.py [--scene scenes/hopper_paper.toml] [--t-end 100] [--seed 1] [--precisions ...]
"""

import argparse
import datetime
import json
import time
from pathlib import Path

import numpy as np
import warp as wp

from warpgran.events import WorldIndex, world_kinetic_energy
from warpgran.io import write_whole
from warpgran.scene import build_fill, load_scene
from warpgran.simulate import Simulator

ROOT = Path(__file__).resolve().parents[1]


def trace(scene, precision, t_end, seed, device):
    sc = scene.model_copy(update={"numerics": scene.numerics.model_copy(update={"precision": precision})})
    model, _ = build_fill(sc, seeds=[seed], device=device)
    num = sc.numerics
    steps = int(round(1.0 / num.dt))
    sim = Simulator(model, dt=num.dt, skin=num.skin, neighbor_capacity=num.neighbor_capacity, graph_steps=1000)
    index = WorldIndex(model)
    energy = wp.zeros(1, dtype=wp.float64, device=model.device)
    active = wp.zeros(1, dtype=wp.int32, device=model.device)
    times, ke = [], []
    t0 = time.perf_counter()
    while sim.time < t_end - 1e-9:
        sim.run(steps)
        world_kinetic_energy(model, sim.state, sim.control, index, energy=energy, active_count=active)
        times.append(sim.time)
        ke.append(float(energy.numpy()[0]))
        print(f"{precision} t = {sim.time:6.1f}  KE = {ke[-1]:.3e}", flush=True)
    return {"precision": precision, "grains": model.grain_count, "time": times, "kinetic_energy": ke,
            "seconds": time.perf_counter() - t0}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "hopper_paper.toml"))
    ap.add_argument("--t-end", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--precisions", nargs="+", default=["float32", "float64", "mixed"])
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "settle_floor.json"))
    args = ap.parse_args()
    wp.config.quiet = True
    scene = load_scene(args.scene)
    dev = wp.get_device(args.device)
    records = []
    for prec in args.precisions:
        rec = trace(scene, prec, args.t_end, args.seed, args.device)
        rec.update(scene=Path(args.scene).name, seed=args.seed, dt=scene.numerics.dt, device=dev.name if dev.is_cuda
                   else "CPU (1 thread)", date=datetime.date.today().isoformat(),
                   what="total kinetic energy (M g d1, translation + rotation) of one world after each time unit; "
                        "fill, lid closed, no vibration")
        records.append(rec)
        write_whole(Path(args.out), json.dumps(records, indent=1))  # each precision's as it comes
    print(f"{'t':>6} " + " ".join(f"{r['precision']:>12}" for r in records))
    for k in range(9, len(records[0]["time"]), 10):
        print(f"{records[0]['time'][k]:6.1f} " + " ".join(f"{r['kinetic_energy'][k]:12.3e}" for r in records))
    late = [np.median(r["kinetic_energy"][-10:]) for r in records]
    print("median of the last 10 time units: " + ", ".join(f"{r['precision']} {v:.3e}" for r, v in zip(records, late)))


if __name__ == "__main__":
    main()
