"""Engine benchmark: grain-steps per second for a settled paper-sized hopper packing, batched over R worlds.

Every feature of the paper scene is on: 1600 bidisperse grains per world, two inclined walls of vibrating
wall particles (Gamma = 14, f = 10), the static lid that closes the outlet, two side planes with tangential
history, mu = 0.8 / 0.5, float32, float64 or mixed (float64 positions, float32 the rest). The packing comes from
tools/make_packing.py.

    python tools/bench_engine.py --device cuda --worlds 1 10 100 1000 4000 --precision float32 float64
    python tools/bench_engine.py --device cpu --worlds 1 --lammps        # CPU, with LAMMPS side by side

Each record (appended to --out, a JSON list) holds the device, precision, worlds, grains_per_world, steps,
grain_steps_per_s (median of --repeats timed runs after a warm-up, wp.synchronize_device around each),
bytes_per_grain_step (the DRAM traffic model of docs/performance.md), the measured copy bandwidth, the mean
neighbour-slot and contact counts, and the date. On CUDA the run first checks the device result against the
CPU result of the same small batch.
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
import warpgran as wg  # noqa: E402
from warpgran import hopper as hp  # noqa: E402
from warpgran.precision import PRECISIONS  # noqa: E402
from records import append_records, read_records  # noqa: E402
from packing import HOPPER, load_packing  # noqa: E402

PACKING = HOPPER
GAMMA, FREQ = 14.0, 10.0


def build(packing, worlds, device, precision, pair_list=None):
    """``worlds`` copies of ``packing`` (a packing.Packing) in the hopper it settled in, walls vibrating at GAMMA."""
    geom, x, radius = packing.geometry, packing.x, packing.radius
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=worlds)
    for w in range(worlds):
        b.add_grains(world=w, positions=x, radii=radius, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=True, moving=True)
    hp.add_side_planes(b, geom)
    amp = GAMMA * math.sqrt(2.0) / (2.0 * math.pi * FREQ) ** 2
    b.set_vibration(amplitude=amp, frequency=FREQ)
    top = float(x[:, 1].max()) + 2.0
    return b.finalize(device, precision=precision, domain=(0.0, -2.0, geom.width, top), pair_list=pair_list)


def copy_bandwidth(device, nbytes=1 << 30, repeats=10):
    """Device-to-device copy rate in GB/s, counting bytes read plus bytes written."""
    n = nbytes // 4
    a = wp.zeros(n, dtype=wp.float32, device=device)
    b = wp.zeros(n, dtype=wp.float32, device=device)
    wp.copy(b, a)
    wp.synchronize_device(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        wp.copy(b, a)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t0)
    return 2 * n * 4 / statistics.median(times) / 1e9


def traffic_model(sim, contacts):
    """Bytes one step moves per grain between DRAM and the chip, if every neighbour read hits the cache.

    Per grain: read x and x_ref (4 position reals), v, omega, radius and mass (5 reals), and the material,
    world, active flag and slot count (4 int32); write x (2 position reals), v, omega, f, torque (6 reals);
    read each listed partner id (int32); read and write the 2-real tangential history of every touching pair
    and flat wall; read the plane-contact bits (int32). Neighbours' x, v, omega are assumed cached (they are
    the same grains' own data). Position reals are 8 bytes in float64 and mixed, other reals 8 only in float64.
    """
    m, nl = sim.model, sim.neighbors
    s = np.dtype(m.precision.numpy).itemsize
    sp = np.dtype(m.precision.position_numpy).itemsize
    slots = float(nl.count.numpy().mean())
    per = 6 * sp + 11 * s + 4 * 4 + 4 * slots
    if m.features.friction:
        per += 2 * 2 * s * contacts + 4
    return per, slots


def contacts_per_grain(sim):
    """Mean number of touching partners (grains, wall particles and flat walls) per grain."""
    x = sim.state.x.numpy().astype(np.float64)
    m = sim.model
    n = m.grain_count
    cnt = sim.neighbors.count.numpy()
    idx = sim.neighbors.slot_table("index")
    r = m.grain_radius_np
    touching = 0
    for k in range(sim.neighbors.capacity):
        j = idx[k]
        valid = k < cnt
        jg = np.where(j < n, j, 0)
        jw = np.where(j >= n, j - n, 0)
        xj = np.where((j < n)[:, None], x[jg], m.wall_position_np[jw] if m.wall_particle_count else 0)
        rj = np.where(j < n, r[jg], m.wall_radius_np[jw] if m.wall_particle_count else 0)
        touching += int((valid & (np.linalg.norm(x - xj, axis=1) < r + rj)).sum())
    for p, nrm in zip(m.plane_point_np, m.plane_normal_np):
        touching += int(((x - p) @ nrm < r).sum())
    return touching / n


def contacts_per_grain_of(packing):
    """Touching partners per grain of the benchmark packing (one world, float64, after 200 steps on the CPU;
    stored with the CPU check reference since the GPU machine compiles no CPU kernels), on the full list that
    CUDA runs: each grain reads and writes the history of every touching partner. (The CPU's default half list
    holds each pair once and would count half of them: 1.77 instead of 3.46, which made the traffic model's
    bytes 27 B (float32, mixed) and 54 B (float64) short until 2026-12-24.)"""
    model = build(packing, 1, "cpu", "float64", pair_list="full")
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32)
    sim.run(200)
    return contacts_per_grain(sim)


def step_only_graph_rate(sim, steps=20000, repeats=3):
    """Diagnostic: the same step kernels captured without the per-step rebuild check (and so not a valid
    simulation beyond the skin): what one world costs when only the step kernel is on the critical path."""
    from warpgran.integrate import step

    k = sim.graph_steps
    with wp.ScopedCapture(device=sim.model.device, force_module_load=True) as cap:
        a, b = sim.state, sim._spare
        for j in range(k):
            step(sim.model, a, b, sim.control, sim.neighbors, wall_motion=sim.wall_motion,
                 wall_work=sim.wall_cost.grain_work, substep=j, dt=sim.dt, **sim._launch)
            a, b = b, a
    times = []
    for _ in range(repeats):
        wp.synchronize_device(sim.model.device)
        t0 = time.perf_counter()
        for _ in range(steps // k):
            wp.capture_launch(cap.graph)
        wp.synchronize_device(sim.model.device)
        times.append(time.perf_counter() - t0)
    return sim.model.grain_count * (steps // k) * k / statistics.median(times)


def time_run(sim, steps, repeats):
    times = []
    for _ in range(repeats):
        wp.synchronize_device(sim.model.device)
        t0 = time.perf_counter()
        sim.run(steps)
        wp.synchronize_device(sim.model.device)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


CPU_REFERENCE = ROOT / "tools" / "data" / "cpu_check_2worlds_400steps.npz"


def check_run(packing, device):
    model = build(packing, 2, device, "float64", pair_list="full")  # the CUDA algorithm on both devices
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32)
    sim.run(400)
    return sim.state.x.numpy()


def check_against_cpu(packing, device, out):
    """Same 2-world batch, 400 steps, float64, on the CPU and on ``device``: max position difference. The CPU
    result is stored in tools/data (the GPU machine has no CPU kernel compiler); --make-cpu-reference
    regenerates it."""
    ref = np.load(CPU_REFERENCE)["x"]
    diff = float(np.abs(ref - check_run(packing, device)).max())
    print(f"check: max |x_cpu - x_{device}| after 400 float64 steps = {diff:.3e}", flush=True)
    out["cpu_check_max_dx"] = diff
    return diff


LAMMPS_HEADER = """
units lj
dimension 2
boundary f f p
atom_style sphere
atom_modify map array
comm_modify vel yes
newton on
"""
"""The first lines of every LAMMPS benchmark input: a quasi-2D granular system of spheres (LJ units, d1 = m1 = g = 1),
one rank, Newton's third law on (LAMMPS's half list, as warpgran's CPU path)."""
LAMMPS_KN, LAMMPS_KT = 2.0e5, 2.0 * 2.0e5 / 7.0  # the paper's k_n and k_t = 2/7 k_n (SPEC)


def lammps_run(packing, steps):
    """The same single-world packing in LAMMPS (1 MPI rank): seconds per step, after a setup run."""
    lmp = shutil.which("lmp")
    if lmp is None:
        return None
    geom = packing.geometry
    walls = np.concatenate([hp.inclined_wall_particles(geom), hp.lid_wall_particles(geom)])
    n_incl = len(hp.inclined_wall_particles(geom))
    x, r = packing.x, packing.radius
    amp = GAMMA * math.sqrt(2.0) / (2.0 * math.pi * FREQ) ** 2
    with tempfile.TemporaryDirectory() as tmp:
        lines = ["LAMMPS data file: warpgran benchmark packing", "",
                 f"{len(x) + len(walls)} atoms", "4 atom types", "",
                 f"-1.0 {geom.width + 1.0} xlo xhi", f"-3.0 {x[:, 1].max() + 3.0} ylo yhi", "-0.5 0.5 zlo zhi",
                 "", "Atoms # sphere", ""]
        k = 1
        for (px, py), rad in zip(x, r):
            lines.append(f"{k} {1 if rad < 0.55 else 2} {2 * rad:.17g} {6.0 / math.pi:.17g} {px:.17g} {py:.17g} 0.0")
            k += 1
        for b, (px, py) in enumerate(walls):
            t = 3 if b < n_incl else 4
            lines.append(f"{k} {t} 1.0 {6.0 / math.pi:.17g} {px:.17g} {py:.17g} 0.0")
            k += 1
        Path(tmp, "data.pack").write_text("\n".join(lines) + "\n")
        kn, kt = LAMMPS_KN, LAMMPS_KT
        script = LAMMPS_HEADER + f"""
read_data data.pack
set type 1 mass 1.0
set type 2 mass 1.728
set type 3 mass 1.0
set type 4 mass 1.0
group grains type 1 2
group moving type 3
group lid type 4
group wall union moving lid
neighbor 0.2 bin
neigh_modify delay 0 every 1 check yes exclude group wall wall
pair_style gran/hertz/history {kn:.17g} {kt:.17g} 500.0 0.0 0.8 0
pair_coeff * *
timestep 1e-4
fix 1 grains nve/sphere
fix 2 grains gravity 1.0 vector 0 -1 0
fix 3 grains wall/gran hertz/history {kn:.17g} {kt:.17g} 500.0 0.0 0.5 0 xplane 0.0 {geom.width:.17g}
fix 4 moving move wiggle 0.0 {amp:.17g} 0.0 {1.0 / FREQ:.17g}
fix 5 lid freeze
fix 6 grains enforce2d
thermo 1000
run 200
run {steps}
"""
        # a single mu: LAMMPS gran/hertz/history has one mu for all pairs, so the grain-wall-particle contacts use
        # 0.8 here instead of 0.5; the cost per contact is the same
        Path(tmp, "in.bench").write_text(script)
        t0 = time.perf_counter()
        proc = subprocess.run([lmp, "-in", "in.bench", "-log", "log.lammps", "-screen", "none"], cwd=tmp,
                              capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        wall = time.perf_counter() - t0
        log = Path(tmp, "log.lammps").read_text() if Path(tmp, "log.lammps").exists() else proc.stdout
        if proc.returncode != 0:
            print(log[-2000:])
            raise RuntimeError("LAMMPS failed")
        loops = [line for line in log.splitlines() if line.startswith("Loop time of")]
        seconds = float(loops[-1].split()[3])
        return {"seconds": seconds, "steps": steps, "wall_s": wall, "grain_steps_per_s": len(x) * steps / seconds}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 10, 100, 1000, 4000])
    ap.add_argument("--precision", nargs="+", default=["float32", "float64"], choices=PRECISIONS)
    ap.add_argument("--grain-steps", type=float, default=4e9, help="work per timed run (sets steps per R)")
    ap.add_argument("--max-steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lammps", action="store_true", help="also time LAMMPS on the single-world packing")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "engine.json"))
    ap.add_argument("--make-cpu-reference", action="store_true", help="write the CPU check result and exit")
    ap.add_argument("--tune", action="store_true",
                    help="first time the launch variants (block size, register cap) at --tune-worlds and keep the "
                         "fastest for the sweep")
    ap.add_argument("--tune-worlds", type=int, default=1000)
    ap.add_argument("--block-dim", type=int, default=256)
    ap.add_argument("--max-registers", type=int, default=0, help="0: no cap")
    args = ap.parse_args()
    if not args.make_cpu_reference:
        read_records(args.out)  # a bad --out refused now, not after the first measurement
    wp.config.quiet = True
    wp.init()
    packing = load_packing(PACKING)
    if args.make_cpu_reference:
        np.savez(CPU_REFERENCE, x=check_run(packing, "cpu"), contacts_per_grain=contacts_per_grain_of(packing))
        print("wrote", CPU_REFERENCE)
        return
    n_grains = len(packing.radius)
    dev = wp.get_device(args.device)
    name = dev.name if dev.is_cuda else f"CPU ({platform.processor() or platform.machine()}, 1 thread)"
    date = datetime.date.today().isoformat()
    meta = {}
    if dev.is_cuda:
        check_against_cpu(packing, args.device, meta)
        bw = copy_bandwidth(args.device)
    else:
        bw = copy_bandwidth(args.device, nbytes=1 << 28, repeats=3)
    print(f"copy bandwidth {bw:.0f} GB/s on {name}", flush=True)
    rows = []
    contacts = float(np.load(CPU_REFERENCE)["contacts_per_grain"])

    def measure(prec, worlds, block_dim, max_registers, record=True):
        model = build(packing, worlds, args.device, prec)
        sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100,
                           block_dim=block_dim, max_registers=max_registers)  # 0: no cap
        steps = min(args.max_steps, max(200, int(round(args.grain_steps / (worlds * n_grains) / 100.0)) * 100))
        # compile, capture, first rebuild: the setup step and whole chunks (100 on CUDA, 50 on the CPU), so that the
        # timed runs replay the graph recorded here (an odd count would record the other buffer's in the first run)
        sim.run(201)
        median, times = time_run(sim, steps, args.repeats)
        per, slots = traffic_model(sim, contacts)
        rate = worlds * n_grains * steps / median
        rec = {
            "device": name, "precision": prec, "worlds": worlds, "grains_per_world": n_grains, "steps": steps,
            "grain_steps_per_s": rate, "seconds_median": median, "seconds_all": times,
            "bytes_per_grain_step": per, "copy_bandwidth_GBps": bw,
            "floor_grain_steps_per_s": bw * 1e9 / per, "fraction_of_floor": rate / (bw * 1e9 / per),
            "mean_neighbor_slots": slots, "mean_contacts": contacts,
            "dt": 1e-4, "skin": 0.2, "neighbor_capacity": 32, "graph_steps": 100,
            "block_dim": block_dim, "max_registers": max_registers or None,
            "scene": "settled paper hopper, W=20, L=4.2 lid closed, Gamma=14 vibrating walls, side planes",
            "date": date, **meta,
        }
        if worlds == 1 and dev.is_cuda:
            rec["step_kernel_only_grain_steps_per_s"] = step_only_graph_rate(sim)
            print(f"   R=1 diagnostic: step kernels alone in a graph {rec['step_kernel_only_grain_steps_per_s']:.3e}")
        print(f"{prec:8s} R={worlds:5d} block={block_dim:4d} maxreg={max_registers or '-':>4} steps={steps:6d} "
              f"{rate:.3e} grain-steps/s ({rec['fraction_of_floor']:.2f} of floor "
              f"{rec['floor_grain_steps_per_s']:.2e}, {per:.0f} B/grain-step)", flush=True)
        if record:
            append_records(args.out, rec)  # each as it comes: a lease taken back keeps what was measured
        return rec

    for prec in args.precision:
        launch = (args.block_dim, args.max_registers)
        if args.tune and dev.is_cuda:
            variants = ([(128, 0), (128, 96)] if prec == "float64"
                        else [(256, 0), (128, 0), (128, 80), (128, 72), (128, 64)])
            tuned = [(measure(prec, args.tune_worlds, bd, cap)["grain_steps_per_s"], bd, cap) for bd, cap in variants]
            launch = max(tuned)[1:]
            print(f"{prec}: fastest launch block_dim={launch[0]} max_registers={launch[1] or None}", flush=True)
        for worlds in args.worlds:
            rows.append(measure(prec, worlds, *launch))
    if args.lammps:
        runs = [lammps_run(packing, 2000) for _ in range(args.repeats)]
        res = None if runs[0] is None else dict(runs[0], seconds=statistics.median(r["seconds"] for r in runs))
        if res is not None:
            res["grain_steps_per_s"] = n_grains * res["steps"] / res["seconds"]
            rec = {"device": name, "engine": "LAMMPS 29 Sep 2021 (1 MPI rank)", "precision": "float64",
                   "worlds": 1, "grains_per_world": n_grains, "steps": res["steps"],
                   "grain_steps_per_s": res["grain_steps_per_s"], "seconds_median": res["seconds"],
                   "seconds_all": [r["seconds"] for r in runs],
                   "bytes_per_grain_step": None, "copy_bandwidth_GBps": bw, "date": date}
            append_records(args.out, rec)
            print(f"LAMMPS   R=    1 steps={res['steps']:6d} {res['grain_steps_per_s']:.3e} grain-steps/s", flush=True)
    print("\nprecision  worlds  grain-steps/s  fraction-of-floor")
    for r in rows:
        print(f"{r['precision']:9s} {r['worlds']:7d}  {r['grain_steps_per_s']:.3e}  {r['fraction_of_floor']:.2f}")


if __name__ == "__main__":
    main()
