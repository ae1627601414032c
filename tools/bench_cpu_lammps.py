"""The CPU path beside LAMMPS on one core, on two packings, in one run (docs/performance.md, CPU section).

* ``hopper``: the engine benchmark's settled paper hopper (tools/data/hopper_settled_1600.npz: 1600 grains, two
  inclined walls of wall particles vibrating at Gamma = 14, the lid, two side planes);
* ``pile``: a dense quasi-2D pile of 2000 bidisperse grains settled on a flat floor between two side planes
  (tools/data/pile_settled_2000.npz, made by ``--make-pile``): no wall particles, so LAMMPS runs exactly warpgran's
  contact law (mu 0.8 between grains, 0.5 against the planes) where the hopper needs one mu for all pairs.

Both engines run the same state for the same steps (dt = 1e-4, skin 0.2, one thread: warpgran's CPU kernels are
single-threaded, LAMMPS runs one MPI rank with OMP_NUM_THREADS=1). The runs alternate, warpgran then LAMMPS,
``--pairs`` times per packing and precision, so that a shared machine's slow spells fall on both; each pair gives a
ratio, and the record keeps every run's seconds with the medians and the ratio of the two engines' fastest runs
(slow spells only ever add time, so the fastest runs are the least disturbed). warpgran times ``Simulator.run``
after a 201-step warm-up (compiled, recorded); LAMMPS's time is the "Loop time" of its timed run after a 200-step setup
run.

    python tools/bench_cpu_lammps.py [--packings hopper pile] [--precision float64 float32] [--pairs 3]
    python tools/bench_cpu_lammps.py --make-pile     # regenerate tools/data/pile_settled_2000.npz

Results are appended to --out (default docs/benchmarks/cpu_lammps.json); the last lines print the table.
"""

import argparse
import datetime
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))
import bench_engine  # noqa: E402
from arguments import require_at_least  # noqa: E402
from packing import PILE, Pile, load_packing, load_pile, save_pile  # noqa: E402
from records import append_records  # noqa: E402
import warpgran as wg  # noqa: E402
from warpgran import hopper as hp  # noqa: E402
from warpgran.precision import PRECISIONS  # noqa: E402

PILE_WIDTH = 40.0
"""The width --make-pile settles a pile in; a stored pile is built in its own stored width."""
DT, SKIN = 1e-4, 0.2


# -- the pile ----------------------------------------------------------------------------------------------------
def build_pile(pile, device, precision):
    """One world: the pile's grains (a packing.Pile), the floor y = 0 and the side planes x = 0, x = W (the pile's
    width), all of material WALL."""
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=1)
    b.add_grains(world=0, positions=pile.x, radii=pile.radius, material=hp.GRAIN)
    b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0), material=hp.WALL)
    b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0), material=hp.WALL)
    b.add_plane(point=(pile.width, 0.0), normal=(-1.0, 0.0), material=hp.WALL)
    top = float(pile.x[:, 1].max()) + 2.0
    return b.finalize(device, precision=precision, domain=(0.0, -1.0, pile.width, top))


def make_pile(grains=2000, seed=1, max_time=60.0, ke_per_grain=1e-8):
    """Grains on a jittered square lattice (spacing 1.25 d1, 32 columns) dropped onto the floor and settled in
    float64 until the kinetic energy per grain is below ``ke_per_grain`` (M g d1) or for ``max_time`` (the stored
    pile ran the 60 time units and kept 1.5e-4 per grain: a dense, quasi-static packing)."""
    rng = np.random.default_rng(seed)
    cols = int(PILE_WIDTH // 1.25)
    k = np.arange(grains)
    pos = np.stack([0.65 + 1.25 * (k % cols), 0.65 + 1.25 * (k // cols)], 1) + rng.uniform(-0.02, 0.02, (grains, 2))
    rad = rng.choice([0.5, 0.6], grains)
    model = build_pile(Pile(x=pos, radius=rad, width=PILE_WIDTH, time=0.0, ke_per_grain=math.nan), "cpu", "float64")
    sim = wg.Simulator(model, dt=DT, skin=SKIN, neighbor_capacity=32)
    mass = model.grain_mass_np
    while sim.time < max_time:
        sim.run(10000)
        ke = 0.5 * float((mass[:, None] * sim.state.v.numpy() ** 2).sum()) / grains
        print(f"t = {sim.time:6.1f}  KE/grain = {ke:.2e}", flush=True)
        if ke < ke_per_grain:
            break
    save_pile(PILE, x=sim.state.x.numpy(), radius=rad, width=PILE_WIDTH, time=sim.time, ke_per_grain=ke)
    print("wrote", PILE)


# -- LAMMPS --------------------------------------------------------------------------------------------------------
def lammps_pile_seconds(packing, steps):
    """(seconds, sections) of ``steps`` LAMMPS steps of the pile after a 200-step setup run: the timed run's loop
    time and its timer breakdown (seconds of Pair, Neigh, Comm, Output, Modify, Other: Pair is the pair law,
    Modify the integration, gravity and the flat walls)."""
    lmp = shutil.which("lmp")
    x, r, width = packing.x, packing.radius, packing.width
    lines = ["LAMMPS data file: warpgran pile", "", f"{len(x)} atoms", "2 atom types", "",
             f"-1.0 {width + 1.0} xlo xhi", f"-1.0 {x[:, 1].max() + 3.0} ylo yhi", "-0.5 0.5 zlo zhi", "",
             "Atoms # sphere", ""]
    for k, ((px, py), rad) in enumerate(zip(x, r), start=1):
        lines.append(f"{k} {1 if rad < 0.55 else 2} {2 * rad:.17g} {6.0 / math.pi:.17g} {px:.17g} {py:.17g} 0.0")
    kn, kt = bench_engine.LAMMPS_KN, bench_engine.LAMMPS_KT
    script = bench_engine.LAMMPS_HEADER + f"""
read_data data.pile
set type 1 mass 1.0
set type 2 mass 1.728
neighbor {SKIN} bin
neigh_modify delay 0 every 1 check yes
pair_style gran/hertz/history {kn:.17g} {kt:.17g} 500.0 0.0 0.8 0
pair_coeff * *
timestep {DT}
fix 1 all nve/sphere
fix 2 all gravity 1.0 vector 0 -1 0
fix 3 all wall/gran hertz/history {kn:.17g} {kt:.17g} 500.0 0.0 0.5 0 xplane 0.0 {width:.17g}
fix 4 all wall/gran hertz/history {kn:.17g} {kt:.17g} 500.0 0.0 0.5 0 yplane 0.0 NULL
fix 5 all enforce2d
thermo 1000
run 200
run {steps}
"""
    with tempfile.TemporaryDirectory() as tmp:
        Path(tmp, "data.pile").write_text("\n".join(lines) + "\n")
        Path(tmp, "in.pile").write_text(script)
        proc = subprocess.run([lmp, "-in", "in.pile", "-log", "log.lammps", "-screen", "none"], cwd=tmp,
                              capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        log = Path(tmp, "log.lammps").read_text() if Path(tmp, "log.lammps").exists() else proc.stdout
        if proc.returncode != 0:
            print(log[-2000:])
            raise RuntimeError("LAMMPS failed")
    lines = log.splitlines()
    seconds = float([ln for ln in lines if ln.startswith("Loop time of")][-1].split()[3])
    start = max(k for k, ln in enumerate(lines) if ln.startswith("Section |"))
    sections = {}
    for ln in lines[start + 2:start + 8]:
        cols = [c.strip() for c in ln.split("|")]
        sections[cols[0]] = float(cols[2])  # the average over ranks (one rank here)
    return seconds, sections


def lammps_seconds(name, packing, steps):
    """(seconds, sections or None) of ``steps`` LAMMPS steps of the packing ``name``."""
    if name == "pile":
        return lammps_pile_seconds(packing, steps)
    return bench_engine.lammps_run(packing, steps)["seconds"], None


# -- the side-by-side run -------------------------------------------------------------------------------------------
def packing_named(name):
    """The stored packing ``name``: "pile" (a packing.Pile) or "hopper" (the engine benchmark's packing.Packing)."""
    return load_pile(PILE) if name == "pile" else load_packing(bench_engine.PACKING)


def warpgran_sim(name, packing, precision):
    model = (build_pile(packing, "cpu", precision) if name == "pile"
             else bench_engine.build(packing, 1, "cpu", precision))
    sim = wg.Simulator(model, dt=DT, skin=SKIN, neighbor_capacity=32, graph_steps=100)
    # compile, record, first rebuild: the setup step and four chunks of 50, so that the timed runs start from the
    # buffer the chunk's graph was recorded for (an odd warm-up would record the other one inside the first run)
    sim.run(201)
    return sim


def kernel_split(sim, launches=50, repeats=20):
    """ns per grain of each of a step's two CPU kernels alone (contact forces, then kick-drift with the rebuild
    check), each timed as a recorded graph of ``launches`` launches on the same buffers (a timing, not a
    simulation: the positions do not advance but the histories and force accumulators do, so ``sim`` is not to be
    run on afterwards), median of ``repeats`` replays."""
    from warpgran.integrate import step

    out = {}
    for k, name in enumerate(("contact_force", "kick_drift")):
        with wp.ScopedCapture(device=sim.model.device, force_module_load=True) as capture:
            for _ in range(launches):
                step(sim.model, sim.state, sim._spare, sim.control, sim.neighbors, wall_motion=sim.wall_motion,
                     wall_work=sim.wall_cost.grain_work, substep=0, dt=sim.dt, record=True)[k].launch()
        wp.capture_launch(capture.graph)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            wp.capture_launch(capture.graph)
            times.append(time.perf_counter() - t0)
        out[f"{name}_ns_per_grain"] = statistics.median(times) / launches / sim.model.grain_count * 1e9
    return out


def warpgran_seconds(sim, steps):
    wp.synchronize_device(sim.model.device)
    t0 = time.perf_counter()
    sim.run(steps)
    wp.synchronize_device(sim.model.device)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--packings", nargs="+", default=["hopper", "pile"], choices=["hopper", "pile"])
    ap.add_argument("--precision", nargs="+", default=["float64", "float32"], choices=PRECISIONS)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "cpu_lammps.json"))
    ap.add_argument("--make-pile", action="store_true", help="settle and store the pile, then exit")
    args = ap.parse_args()
    require_at_least(args, "bench_cpu_lammps", ("pairs", "steps"))
    wp.config.quiet = True
    wp.init()
    if args.make_pile:
        make_pile()
        return
    if shutil.which("lmp") is None:
        sys.exit("bench_cpu_lammps: no lmp on PATH (apt-get install -y lammps)")
    machine = f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores; 1 thread each)"
    version = subprocess.run(["lmp", "-h"], capture_output=True, text=True).stdout.splitlines()
    lammps = next((ln.strip() for ln in version if ln.startswith("Large-scale")), "LAMMPS")
    commit = subprocess.run(["git", "describe", "--always", "--dirty=+changes"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    rows = []
    for name in args.packings:
        packing = packing_named(name)
        grains = len(packing.radius)
        for prec in args.precision:
            sim = warpgran_sim(name, packing, prec)
            ours, theirs, sections = [], [], []
            for pair in range(args.pairs):
                ours.append(warpgran_seconds(sim, args.steps))
                seconds, sec = lammps_seconds(name, packing, args.steps)
                theirs.append(seconds)
                sections.append(sec)
                print(f"{name:6s} {prec:8s} pair {pair + 1}: warpgran {ours[-1]:.3f} s, LAMMPS {theirs[-1]:.3f} s, "
                      f"ratio {theirs[-1] / ours[-1]:.3f}", flush=True)
            rec = {"machine": machine, "date": datetime.date.today().isoformat(), "packing": name,
                   "grains": grains, "steps": args.steps, "dt": DT, "skin": SKIN, "precision": prec,
                   "lammps": lammps, "warpgran_seconds": ours, "lammps_seconds": theirs,
                   "warpgran_grain_steps_per_s": grains * args.steps / statistics.median(ours),
                   "lammps_grain_steps_per_s": grains * args.steps / statistics.median(theirs),
                   "ratio_per_pair": [t / o for o, t in zip(ours, theirs)],
                   "ratio_of_medians": statistics.median(theirs) / statistics.median(ours),
                   "ratio_of_fastest": min(theirs) / min(ours), "commit": commit,
                   "rebuilds": int(sim.neighbors.rebuild_count), **kernel_split(sim)}
            if sections[0] is not None:  # LAMMPS's own timers, ns per grain-step (medians over the pairs)
                rec["lammps_ns_per_grain"] = {k: statistics.median(s[k] for s in sections) / (grains * args.steps) * 1e9
                                              for k in sections[0]}
            rec["warpgran_ns_per_grain"] = statistics.median(ours) / (grains * args.steps) * 1e9
            rows.append(rec)
            append_records(args.out, rec)  # each as it comes
    print(f"\n{machine}, {args.steps} steps, {args.pairs} alternating pairs (speed-up = LAMMPS time / warpgran time)")
    print("packing  grains precision  warpgran gs/s   LAMMPS gs/s  speed-up (median; fastest; per pair)   ns/grain: "
          "warpgran step [contact kernel, kick-drift kernel]; LAMMPS [Pair, Modify]")
    for r in rows:
        per = ", ".join(f"{x:.2f}" for x in r["ratio_per_pair"])
        lmp = r.get("lammps_ns_per_grain")
        theirs = f"[{lmp['Pair']:.0f}, {lmp['Modify']:.0f}]" if lmp else ""
        print(f"{r['packing']:7s} {r['grains']:6d} {r['precision']:9s} {r['warpgran_grain_steps_per_s']:12.3e} "
              f"{r['lammps_grain_steps_per_s']:12.3e}  {r['ratio_of_medians']:.2f}; {r['ratio_of_fastest']:.2f} "
              f"({per})   "
              f"{r['warpgran_ns_per_grain']:.0f} [{r['contact_force_ns_per_grain']:.0f}, "
              f"{r['kick_drift_ns_per_grain']:.0f}]; {theirs}")


if __name__ == "__main__":
    main()
