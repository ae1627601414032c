"""Work-precision: error against measured run time, per time step and precision (docs/accuracy.md).

1. Two-body head-on collision (small grains, the paper's materials) at impact speeds 0.1, 1 and 10: the error
   of the coefficient of restitution and of the contact duration against the high-accuracy ODE solution
   (DOP853, rtol 1e-12, the same reference as tests/test_physics.py). Run time: one batched run of
   ``--copies`` identical collisions, divided by the copies.
2. The settled paper hopper (tools/data, 1600 grains, lid closed) vibrating at Gamma = 14 for 5 periods:
   the largest and the RMS position error at t = 0.5 against a float64 run at dt = 1.25e-5 (dt/8 of the
   paper's), and the run time.
3. Energy balance: the same packing made conservative (no damping, no friction), outlet opened at t = 0, so
   the pile flows under gravity for 1 time unit; the largest drift of kinetic + gravitational + elastic
   energy (:func:`energy_run`), against the run time.

Time steps from 1e-5 up to 0.8 of the estimated critical step (warpgran.timestep). Writes
docs/benchmarks/work_precision_<device>.json and docs/images/work_precision_<device>.png, prints a table.

    python tools/work_precision.py [--device cpu|cuda] [--copies 256]
"""

import argparse
import datetime
import json
import math
import platform
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpgran as wg
from warpgran import hopper as hp
from warpgran._reference import contact_ode
from warpgran.timestep import contact_step

ROOT = Path(__file__).resolve().parents[1]
KN, GN = 2.0e5, 500.0  # the paper's grain-grain kn and gamma_n

DTS = [1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3]
HOPPER_DTS = [1e-5, 2.5e-5, 5e-5, 1e-4, 2e-4, 4e-4, 8e-4]
T_END = 0.5  # 5 periods at f = 10
PRECISIONS = ("float32", "float64", "mixed")  # mixed: float64 positions, float32 the rest (warpgran.Precision)
LINE = {"float32": "--", "float64": "-", "mixed": ":"}


def collision_batch(v, dt, precision, copies, device):
    """``copies`` identical head-on collisions (each in its own world); returns (COR, contact time, seconds
    per collision: the steady cost per step, after a warm-up chunk, times the collision's steps, divided by the
    copies). The contact time is counted in steps with the grains touching (a separate single world)."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=0.0, mu=0.5))
    b = wg.ModelBuilder(materials=mats, world_count=copies, gravity=(0.0, 0.0))
    gap = 2.5 * v * dt
    for w in range(copies):
        b.add_grains(world=w, positions=[[-0.5 - gap / 2, 0.0], [0.5 + gap / 2, 0.0]], radii=0.5, masses=1.0,
                     velocities=[[0.5 * v, 0.0], [-0.5 * v, 0.0]])
    model = b.finalize(device, precision=precision, domain=(-3.0, -3.0, 3.0, 3.0))
    t_c = contact_ode(0.5, 0.25, v)[1]
    steps = int(math.ceil(1.5 * t_c / dt)) + 8
    chunk = 2 if steps < 400 else 50
    steps = int(math.ceil(steps / chunk) * chunk)
    sim = wg.Simulator(model, dt=dt, skin=0.05, graph_steps=chunk)
    # warm-up, not timed: the setup step and one chunk, which records the graph of each state buffer
    sim.run(chunk + 1)
    sim.run(chunk)
    sim.synchronize()
    timed = max(1, (steps - 2 * chunk - 1) // chunk + 1)
    t0 = time.perf_counter()
    for _ in range(timed):
        sim.run(chunk)
    sim.synchronize()
    per_step = (time.perf_counter() - t0) / (timed * chunk)
    seconds = per_step * steps / copies  # the collision's steps at the steady per-step cost
    v_now = sim.state.v.numpy().astype(np.float64)
    cor = (v_now[1, 0] - v_now[0, 0]) / v
    # contact time: world 0 alone, step by step
    touching = 0
    b1 = wg.ModelBuilder(materials=mats, gravity=(0.0, 0.0))
    b1.add_grains(world=0, positions=[[-0.5 - gap / 2, 0.0], [0.5 + gap / 2, 0.0]], radii=0.5, masses=1.0,
                  velocities=[[0.5 * v, 0.0], [-0.5 * v, 0.0]])
    s1 = wg.Simulator(b1.finalize(device, precision=precision, domain=(-3.0, -3.0, 3.0, 3.0)), dt=dt, skin=0.05,
                      graph=False)
    for _ in range(steps):
        s1.run(1)
        x = s1.state.x.numpy().astype(np.float64)
        touching += bool(x[1, 0] - x[0, 0] < 1.0)
    return cor, touching * dt, seconds


def hopper_run(dt, precision, device):
    pack = np.load(ROOT / "tools" / "data" / "hopper_settled_1600.npz")
    geom = hp.HopperGeometry(width=float(pack["width"]), outlet=float(pack["outlet"]))
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=1)
    b.add_grains(world=0, positions=pack["x"], radii=pack["radius"], material=hp.GRAIN)
    hp.add_hopper(b, geom, world=0, lid=True)
    hp.add_side_planes(b, geom)
    b.set_vibration(amplitude=14.0 * math.sqrt(2.0) / (2.0 * math.pi * 10.0) ** 2, frequency=10.0)
    model = b.finalize(device, precision=precision, domain=(0.0, -2.0, geom.width, 102.0))
    steps = int(round(T_END / dt))
    chunk = math.gcd(steps, 1000)
    chunk += chunk % 2
    sim = wg.Simulator(model, dt=dt, skin=0.2, neighbor_capacity=32, graph_steps=max(2, chunk))
    t0 = time.perf_counter()
    sim.run(steps)
    sim.synchronize()
    return sim.state.x.numpy().astype(np.float64), time.perf_counter() - t0


E_END = 1.0  # time units of the energy-balance run (outlet opened at t = 0)


def energy_run(dt, precision, device, samples=20):
    """Energy balance of the settled paper packing made conservative (gamma_n = gamma_t = 0, mu = 0: no
    dissipation) with the lid taken away at t = 0, so that the pile starts to flow out under gravity for
    ``E_END`` time units (static walls, so no work is done on the grains either): E = kinetic + gravitational +
    Hertz elastic energy, U = (2/5) kn sqrt(R*) delta^(5/2) per contact (grain pairs, wall particles, the two
    side planes with R* = R), must stay constant. The leapfrog's velocities are at half steps; the full-step
    velocity is v_(n-1/2) + dt/2 a_n with a_n from the same Hertz forces in numpy. Returns (largest |E(t) -
    E(0)| over ``samples`` times, the kinetic energy at the end (the scale of what moved), seconds of stepping)."""
    pack = np.load(ROOT / "tools" / "data" / "hopper_settled_1600.npz")
    geom = hp.HopperGeometry(width=float(pack["width"]), outlet=float(pack["outlet"]))
    mats = wg.MaterialTable(2)
    c = wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=0.0, gamma_t=0.0, mu=0.0)
    for a, b_ in ((0, 0), (0, 1), (1, 1)):
        mats.set(a, b_, c)
    b = wg.ModelBuilder(materials=mats, world_count=1)
    b.add_grains(world=0, positions=pack["x"], radii=pack["radius"], material=hp.GRAIN)
    lid = hp.add_hopper(b, geom, world=0, lid=True, moving=False)
    hp.add_side_planes(b, geom)
    model = b.finalize(device, precision=precision, domain=(0.0, -4.0, geom.width, 102.0))
    r, m = model.grain_radius_np.astype(np.float64), model.grain_mass_np.astype(np.float64)
    keep = np.setdiff1d(np.arange(model.wall_particle_count), lid)
    wx, wr = model.wall_position_np[keep].astype(np.float64), model.wall_radius_np[keep].astype(np.float64)

    def energy(x, v_half):
        f = np.zeros_like(x)
        f[:, 1] -= m
        u = 0.0
        i, j = hp.close_pairs(x, 2.0 * r.max())
        d = x[i] - x[j]
        dist = np.linalg.norm(d, axis=1)
        delta = r[i] + r[j] - dist
        t = delta > 0
        i, j, d, dist, delta = i[t], j[t], d[t], dist[t], delta[t]
        rs = r[i] * r[j] / (r[i] + r[j])
        u += (0.4 * KN * np.sqrt(rs) * delta**2.5).sum()
        fn = (KN * delta * np.sqrt(rs * delta))[:, None] * d / dist[:, None]
        np.add.at(f, i, fn)
        np.add.at(f, j, -fn)
        d = x[:, None, :] - wx[None, :, :]
        dist = np.linalg.norm(d, axis=2)
        delta = r[:, None] + wr[None, :] - dist
        gi, wi = np.nonzero(delta > 0)
        rs = r[gi] * wr[wi] / (r[gi] + wr[wi])
        dl = delta[gi, wi]
        u += (0.4 * KN * np.sqrt(rs) * dl**2.5).sum()
        np.add.at(f, gi, (KN * dl * np.sqrt(rs * dl))[:, None] * d[gi, wi] / dist[gi, wi][:, None])
        for dist_p, normal in ((x[:, 0], 1.0), (geom.width - x[:, 0], -1.0)):
            dl = np.maximum(r - dist_p, 0.0)
            u += (0.4 * KN * np.sqrt(r) * dl**2.5).sum()
            f[:, 0] += normal * KN * dl * np.sqrt(r * dl)
        v = v_half + 0.5 * dt * f / m[:, None]
        return 0.5 * (m * (v * v).sum(axis=1)).sum() + (m * x[:, 1]).sum() + u, 0.5 * (m * (v * v).sum(axis=1)).sum()

    every = int(round(E_END / samples / dt))
    every += every % 2
    sim = wg.Simulator(model, dt=dt, skin=0.2, neighbor_capacity=32, graph_steps=max(2, math.gcd(every, 1000)))
    sim.remove_wall_particles(lid)
    sim.setup()
    e0, _ = energy(sim.state.x.numpy().astype(np.float64), sim.state.v.numpy().astype(np.float64))
    worst, seconds = 0.0, 0.0
    for _ in range(samples):
        t0 = time.perf_counter()
        sim.run(every)
        sim.synchronize()
        seconds += time.perf_counter() - t0
        e, ke = energy(sim.state.x.numpy().astype(np.float64), sim.state.v.numpy().astype(np.float64))
        worst = max(worst, abs(e - e0))
    return worst, ke, seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--copies", type=int, default=256)
    ap.add_argument("--skip-hopper", action="store_true", help="redo the two-body part only (keep the hopper records)")
    args = ap.parse_args()
    wp.config.quiet = True
    dev = wp.get_device(args.device)
    name = dev.name if dev.is_cuda else f"CPU ({platform.processor() or platform.machine()}, 1 thread)"
    tag = "cuda" if dev.is_cuda else "cpu"
    out = {"device": name, "date": datetime.date.today().isoformat(), "two_body": [], "hopper": []}
    path = ROOT / "docs" / "benchmarks" / f"work_precision_{tag}.json"
    if args.skip_hopper and path.exists():  # keep the hopper records of the last full run
        old = json.loads(path.read_text())
        out["hopper"], out["hopper_reference"] = old.get("hopper", []), old.get("hopper_reference")
        out["energy"] = old.get("energy", [])
    for v in (0.1, 1.0, 10.0):
        cor_ref, tc_ref = contact_ode(0.5, 0.25, v)
        dt_crit = contact_step(KN, GN, 0.5, 0.25, v)[0]
        for prec in PRECISIONS:
            for dt in DTS:
                if dt > 0.8 * dt_crit or 1.5 * tc_ref / dt > 2e5:
                    continue
                cor, tc, sec = collision_batch(v, dt, prec, args.copies, args.device)
                rec = {"v": v, "precision": prec, "dt": dt, "cor": cor, "cor_ode": cor_ref,
                       "cor_rel_error": abs(cor - cor_ref) / cor_ref, "contact_time": tc, "contact_time_ode": tc_ref,
                       "contact_time_rel_error": abs(tc - tc_ref) / tc_ref, "seconds_per_collision": sec}
                out["two_body"].append(rec)
                print(f"v={v:5.1f} {prec} dt={dt:.0e}: COR err {rec['cor_rel_error']:.2e}, t_c err "
                      f"{rec['contact_time_rel_error']:.2e}, {sec:.2e} s/collision", flush=True)
                path.write_text(json.dumps(out, indent=1))
    if not args.skip_hopper:
        ref, ref_s = hopper_run(T_END / 40000, "float64", args.device)
        out["hopper_reference"] = {"dt": T_END / 40000, "precision": "float64", "seconds": ref_s}
        for prec in PRECISIONS:
            for dt in HOPPER_DTS:
                x, sec = hopper_run(dt, prec, args.device)
                err = np.linalg.norm(x - ref, axis=1)
                rec = {"precision": prec, "dt": dt, "max_position_error": float(err.max()),
                       "rms_position_error": float(np.sqrt((err**2).mean())), "seconds": sec,
                       "finite": bool(np.isfinite(x).all())}
                out["hopper"].append(rec)
                print(f"hopper {prec} dt={dt:.1e}: max |dx| {rec['max_position_error']:.2e}, rms "
                      f"{rec['rms_position_error']:.2e}, {sec:.2f} s", flush=True)
                path.write_text(json.dumps(out, indent=1))
        out["energy"] = []
        for prec in PRECISIONS:
            for dt in HOPPER_DTS:
                err, ke, sec = energy_run(dt, prec, args.device)
                rec = {"precision": prec, "dt": dt, "max_energy_error": float(err), "kinetic_energy_end": float(ke),
                       "relative_to_kinetic": float(err / ke), "seconds": sec}
                out["energy"].append(rec)
                print(f"energy {prec} dt={dt:.1e}: max |E - E0| {err:.2e} ({err / ke:.1e} of the final KE "
                      f"{ke:.0f}), {sec:.2f} s", flush=True)
                path.write_text(json.dumps(out, indent=1))
    plot(out, ROOT / "docs" / "images" / f"work_precision_{tag}.png")
    print(f"wrote {path}")


def plot(out, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = 2 + bool(out["hopper"]) + bool(out.get("energy"))
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 4.5))
    for ax, key, label in ((axes[0], "cor_rel_error", "COR relative error"),
                           (axes[1], "contact_time_rel_error", "contact-time relative error")):
        for v, marker in ((0.1, "o"), (1.0, "s"), (10.0, "^")):
            for prec, ls in LINE.items():
                rows = [r for r in out["two_body"] if r["v"] == v and r["precision"] == prec]
                if rows:
                    ax.loglog([r["seconds_per_collision"] for r in rows], [max(r[key], 1e-16) for r in rows],
                              ls, marker=marker, label=f"v = {v:g}, {prec}")
        ax.set_xlabel("run time per collision (s)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    if out["hopper"]:
        ax = axes[2]
        for prec, ls in LINE.items():
            rows = [r for r in out["hopper"] if r["precision"] == prec]
            ax.loglog([r["seconds"] for r in rows], [max(r["max_position_error"], 1e-16) for r in rows], ls,
                      marker="o", label=f"{prec}, max")
            for r in rows:
                ax.annotate(f"{r['dt']:.0e}", (r["seconds"], max(r["max_position_error"], 1e-16)), fontsize=6)
        ax.set_xlabel("run time, 1600 grains x 5 periods (s)")
        ax.set_ylabel("position error vs float64 dt = 1.25e-5 (d1)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    if out.get("energy"):
        ax = axes[-1]
        for prec, ls in LINE.items():
            rows = [r for r in out["energy"] if r["precision"] == prec]
            ax.loglog([r["seconds"] for r in rows], [max(r["relative_to_kinetic"], 1e-16) for r in rows], ls,
                      marker="o", label=prec)
            for r in rows:
                ax.annotate(f"{r['dt']:.0e}", (r["seconds"], max(r["relative_to_kinetic"], 1e-16)), fontsize=6)
        ax.set_xlabel(f"run time, 1600 grains x {E_END:g} time unit (s)")
        ax.set_ylabel("max |E(t) - E(0)| / final kinetic energy")
        ax.set_title("energy balance, conservative contacts, outlet opened", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"warpgran work-precision, {out['device']}, {out['date']}")
    fig.tight_layout()
    fig.savefig(png, dpi=110)


if __name__ == "__main__":
    main()
