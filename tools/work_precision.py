"""Work-precision: error against measured run time, per time step, precision and contact scheme
(warpgran.model.ContactScheme: ``lammps``, the default, or ``second_order``; docs/accuracy.md).

1. Two-body head-on collision (small grains, the paper's materials) at impact speeds 0.1, 1 and 10: the error
   of the coefficient of restitution and of the contact duration against the high-accuracy ODE solution
   (DOP853, rtol 1e-12, the same reference as tests/test_physics.py), over ``--phases`` touch phases: the grains
   start at the gap v dt (2 + phi), phi = (k + 1/2) / phases, so that the contact begins at the fraction phi
   of a step (the error depends on it); the record keeps the rms, the largest and the mean (signed, the
   systematic part) of the relative error over the phases. Run time: one batched run of ``--copies``
   collisions (the phases in turn), divided by the copies.
2. The settled paper hopper (tools/data, 1600 grains, lid closed) vibrating at Gamma = 14 for 5 periods:
   the largest and the RMS position error at t = 0.5 against a float64 run at dt = 1.25e-5 (dt/8 of the
   paper's) in the second-order scheme (the more accurate one; the LAMMPS-scheme run at that dt is stored
   beside it, as the record's own check of the reference), and the run time.
3. Energy balance: the same packing made conservative (no damping, no friction), outlet opened at t = 0, so
   the pile flows under gravity for 1 time unit; the largest drift of kinetic + gravitational + elastic
   energy (:func:`energy_run`), against the run time (no dashpot: one scheme).
4. Cost per step of the two contact schemes side by side (:func:`cost_run`): the settled hopper, the same
   steps timed alternately in one process.

Time steps from 1e-5 up to 0.8 of the estimated critical step (warpgran.timestep). Writes
docs/benchmarks/work_precision_<device>.json (schema 2: every two-body and hopper record names its
``contact_scheme``; schema 1, before 2026-12-17, had one touch phase and no such key, i.e. LAMMPS's) and
docs/images/work_precision_<device>.png, prints a table.

    python tools/work_precision.py [--device cpu|cuda] [--copies 256] [--phases 16]
        [--schemes lammps second_order] [--precisions float32 float64 mixed] [--skip-hopper] [--skip-energy]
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
from warpgran.io import write_whole
from warpgran._reference import contact_ode
from warpgran.timestep import contact_step
from packing import load_packing  # tools/, the script's own folder

ROOT = Path(__file__).resolve().parents[1]
KN, GN = 2.0e5, 500.0  # the paper's grain-grain kn and gamma_n

DTS = [1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3]
HOPPER_DTS = [1e-5, 2.5e-5, 5e-5, 1e-4, 2e-4, 4e-4, 8e-4]
T_END = 0.5  # 5 periods at f = 10
PRECISIONS = ("float32", "float64", "mixed")  # mixed: float64 positions, float32 the rest (warpgran.Precision)
SCHEMES = ("lammps", "second_order")  # warpgran.model.ContactScheme
LINE = {"float32": "--", "float64": "-", "mixed": ":"}
COLOUR = {"lammps": "C0", "second_order": "C3"}
HOPPER_REFERENCE_SCHEME = "second_order"


def collision_model(v, dt, precision, worlds, phases, device, scheme):
    """``worlds`` head-on collisions, world w at touch phase phi = (w % phases + 1/2) / phases (module
    docstring)."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=GN, gamma_t=0.0, mu=0.5))
    b = wg.ModelBuilder(materials=mats, world_count=worlds, gravity=(0.0, 0.0))
    for w in range(worlds):
        gap = v * dt * (2.0 + (w % phases + 0.5) / phases)
        b.add_grains(world=w, positions=[[-0.5 - gap / 2, 0.0], [0.5 + gap / 2, 0.0]], radii=0.5, masses=1.0,
                     velocities=[[0.5 * v, 0.0], [-0.5 * v, 0.0]])
    return b.finalize(device, precision=precision, domain=(-3.0, -3.0, 3.0, 3.0), contact_scheme=scheme)


def collision_batch(v, dt, precision, copies, device, scheme="lammps", phases=16):
    """``copies`` head-on collisions (each in its own world, the ``phases`` touch phases in turn); returns
    (COR per phase, contact time per phase, seconds per collision: the steady cost per step, after a warm-up
    chunk, times the collision's steps, divided by the copies). The contact time is counted in steps with the
    grains touching (a separate batch of one world per phase, stepped one step at a time)."""
    copies = max(copies, phases)
    model = collision_model(v, dt, precision, copies, phases, device, scheme)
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
    v_now = sim.state.v.numpy().astype(np.float64).reshape(copies, 2, 2)[:phases]
    cor = (v_now[:, 1, 0] - v_now[:, 0, 0]) / v
    # contact time: one world per phase, step by step
    touching = np.zeros(phases)
    s1 = wg.Simulator(collision_model(v, dt, precision, phases, phases, device, scheme), dt=dt, skin=0.05,
                      graph=False)
    for _ in range(steps):
        s1.run(1)
        x = s1.state.x.numpy().astype(np.float64).reshape(phases, 2, 2)
        touching += x[:, 1, 0] - x[:, 0, 0] < 1.0
    return cor, touching * dt, seconds


def settled_hopper(precision, device, scheme, pair_list=None):
    """The settled paper hopper of tools/data (1600 grains, lid closed), walls vibrating at Gamma = 14."""
    pack = load_packing()
    geom = pack.geometry
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=1)
    b.add_grains(world=0, positions=pack.x, radii=pack.radius, material=hp.GRAIN)
    hp.add_hopper(b, geom, world=0, lid=True)
    hp.add_side_planes(b, geom)
    b.set_vibration(amplitude=14.0 * math.sqrt(2.0) / (2.0 * math.pi * 10.0) ** 2, frequency=10.0)
    return b.finalize(device, precision=precision, domain=(0.0, -2.0, geom.width, 102.0), contact_scheme=scheme,
                      pair_list=pair_list)


def hopper_run(dt, precision, device, scheme="lammps"):
    model = settled_hopper(precision, device, scheme)
    steps = int(round(T_END / dt))
    chunk = math.gcd(steps, 1000)
    chunk += chunk % 2
    sim = wg.Simulator(model, dt=dt, skin=0.2, neighbor_capacity=32, graph_steps=max(2, chunk))
    wg.Simulator(model, dt=dt, skin=0.2, neighbor_capacity=32, graph_steps=2).run(2)  # loads the kernels, untimed
    t0 = time.perf_counter()
    sim.run(steps)
    sim.synchronize()
    return sim.state.x.numpy().astype(np.float64), time.perf_counter() - t0


def cost_run(device, precision="float64", schemes=SCHEMES, steps=1000, repeats=7, dt=1e-4, pair_list=None):
    """Seconds per step of the settled hopper for each contact scheme, side by side: one simulator each,
    warmed up (graph recorded, 2 chunks), then ``steps`` steps of each in turn, ``repeats`` times; returns
    {scheme: [seconds per step of each repeat]} (the minimum is the least disturbed by other work on the
    machine; the median is beside it)."""
    sims = {}
    for scheme in schemes:
        sim = wg.Simulator(settled_hopper(precision, device, scheme, pair_list=pair_list), dt=dt, skin=0.2,
                           neighbor_capacity=32, graph_steps=50)
        sim.run(101)
        sim.synchronize()
        sims[scheme] = sim
    out = {d: [] for d in schemes}
    for _ in range(repeats):
        for scheme, sim in sims.items():
            t0 = time.perf_counter()
            sim.run(steps)
            sim.synchronize()
            out[scheme].append((time.perf_counter() - t0) / steps)
    return out


E_END = 1.0  # time units of the energy-balance run (outlet opened at t = 0)


def energy_run(dt, precision, device, samples=20):
    """Energy balance of the settled paper packing made conservative (gamma_n = gamma_t = 0, mu = 0: no
    dissipation) with the lid taken away at t = 0, so that the pile starts to flow out under gravity for
    ``E_END`` time units (static walls, so no work is done on the grains either): E = kinetic + gravitational +
    Hertz elastic energy, U = (2/5) kn sqrt(R*) delta^(5/2) per contact (grain pairs, wall particles, the two
    side planes with R* = R), must stay constant. The leapfrog's velocities are at half steps; the full-step
    velocity is v_(n-1/2) + dt/2 a_n with a_n from the same Hertz forces in numpy. Returns (largest |E(t) -
    E(0)| over ``samples`` times, the kinetic energy at the end (the scale of what moved), seconds of stepping)."""
    pack = load_packing()
    geom = pack.geometry
    mats = wg.MaterialTable(2)
    c = wg.ContactParameters(kn=KN, kt=KN * 2 / 7, gamma_n=0.0, gamma_t=0.0, mu=0.0)
    for a, b_ in ((0, 0), (0, 1), (1, 1)):
        mats.set(a, b_, c)
    b = wg.ModelBuilder(materials=mats, world_count=1)
    b.add_grains(world=0, positions=pack.x, radii=pack.radius, material=hp.GRAIN)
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


def cost_records(args):
    """The cost per step of each scheme, side by side, for each precision and force path (the CPU half list
    and, on the CPU, also the full list that CUDA runs)."""
    rows = []
    paths = ["full"] if wp.get_device(args.device).is_cuda else ["half", "full"]
    for prec in [p for p in ("float64", "mixed") if p in args.precisions]:
        for pair_list in paths:
            costs = cost_run(args.device, precision=prec, schemes=args.schemes, pair_list=pair_list)
            rows.append({"precision": prec, "pair_list": pair_list, "grains": 1600, "dt": 1e-4, "steps": 1000,
                         "seconds_per_step": costs, "min": {d: float(np.min(c)) for d, c in costs.items()},
                         "median": {d: float(np.median(c)) for d, c in costs.items()}})
            print(f"cost per step (settled hopper, {prec}, {pair_list} list), min / median of 7: " + ", ".join(
                f"{d} {np.min(c) * 1e3:.3f} / {np.median(c) * 1e3:.3f} ms" for d, c in costs.items()), flush=True)
    return rows


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--copies", type=int, default=256)
    ap.add_argument("--phases", type=int, default=16, help="touch phases per two-body case (module docstring)")
    ap.add_argument("--schemes", nargs="+", choices=SCHEMES, default=list(SCHEMES))
    ap.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=list(PRECISIONS))
    ap.add_argument("--skip-hopper", action="store_true", help="redo the two-body part only (keep the hopper records)")
    ap.add_argument("--skip-energy", action="store_true", help="keep the energy records of the last run")
    ap.add_argument("--cost-only", action="store_true",
                    help="redo the cost per step only (keep every other record of the last run)")
    args = ap.parse_args()
    wp.config.quiet = True
    dev = wp.get_device(args.device)
    name = dev.name if dev.is_cuda else f"CPU ({platform.processor() or platform.machine()}, 1 thread)"
    tag = "cuda" if dev.is_cuda else "cpu"
    out = {"schema": 2, "device": name, "date": datetime.date.today().isoformat(), "phases": args.phases,
           "two_body": [], "hopper": []}
    path = ROOT / "docs" / "benchmarks" / f"work_precision_{tag}.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    if args.cost_only:
        args.skip_hopper = True
        out.update({k: v for k, v in old.items() if k != "cost_per_step"})
    if args.skip_hopper:  # keep the hopper records of the last full run
        for key in ("hopper", "hopper_reference", "cost_per_step"):
            if key in old:
                out[key] = old[key]
    if args.skip_energy or args.skip_hopper:
        out["energy"] = old.get("energy", [])
    for v in () if args.cost_only else (0.1, 1.0, 10.0):
        cor_ref, tc_ref = contact_ode(0.5, 0.25, v)
        dt_crit = contact_step(KN, GN, 0.5, 0.25, v)[0]
        for scheme in args.schemes:
            for prec in args.precisions:
                for dt in DTS:
                    if dt > 0.8 * dt_crit or 1.5 * tc_ref / dt > 2e5:
                        continue
                    cor, tc, sec = collision_batch(v, dt, prec, args.copies, args.device, scheme, args.phases)
                    err, tc_err = (cor - cor_ref) / cor_ref, (tc - tc_ref) / tc_ref
                    rec = {"v": v, "contact_scheme": scheme, "precision": prec, "dt": dt, "cor": float(cor.mean()),
                           "cor_ode": cor_ref, "cor_rel_error": _rms(err),
                           "cor_rel_error_max": float(np.abs(err).max()), "cor_rel_error_mean": float(err.mean()),
                           "contact_time": float(tc.mean()), "contact_time_ode": tc_ref,
                           "contact_time_rel_error": _rms(tc_err),
                           "contact_time_rel_error_max": float(np.abs(tc_err).max()),
                           "seconds_per_collision": sec}
                    out["two_body"].append(rec)
                    print(f"v={v:5.1f} {scheme:12s} {prec} dt={dt:.0e}: COR err rms {rec['cor_rel_error']:.2e} max "
                          f"{rec['cor_rel_error_max']:.2e} mean {rec['cor_rel_error_mean']:+.2e}, t_c err rms "
                          f"{rec['contact_time_rel_error']:.2e}, {sec:.2e} s/collision", flush=True)
                    write_whole(path, json.dumps(out, indent=1))
    if not args.skip_hopper:
        ref, ref_s = hopper_run(T_END / 40000, "float64", args.device, HOPPER_REFERENCE_SCHEME)
        check, check_s = hopper_run(T_END / 40000, "float64", args.device, "lammps")
        gap = np.linalg.norm(check - ref, axis=1)
        out["hopper_reference"] = {"dt": T_END / 40000, "precision": "float64",
                                   "contact_scheme": HOPPER_REFERENCE_SCHEME, "seconds": ref_s,
                                   "lammps_scheme_max_difference": float(gap.max()),
                                   "lammps_scheme_rms_difference": _rms(gap)}
        print(f"hopper reference: {HOPPER_REFERENCE_SCHEME} dt = {T_END / 40000:.3g}; the lammps-scheme run at that "
              f"dt differs by max {gap.max():.2e}, rms {_rms(gap):.2e}", flush=True)
        for scheme in args.schemes:
            for prec in args.precisions:
                for dt in HOPPER_DTS:
                    x, sec = hopper_run(dt, prec, args.device, scheme)
                    err = np.linalg.norm(x - ref, axis=1)
                    rec = {"contact_scheme": scheme, "precision": prec, "dt": dt,
                           "max_position_error": float(err.max()), "rms_position_error": _rms(err), "seconds": sec,
                           "finite": bool(np.isfinite(x).all())}
                    out["hopper"].append(rec)
                    print(f"hopper {scheme:12s} {prec} dt={dt:.1e}: max |dx| {rec['max_position_error']:.2e}, rms "
                          f"{rec['rms_position_error']:.2e}, {sec:.2f} s", flush=True)
                    write_whole(path, json.dumps(out, indent=1))
        out["cost_per_step"] = cost_records(args)
        write_whole(path, json.dumps(out, indent=1))
    elif args.cost_only:
        out["cost_per_step"] = cost_records(args)
    if not (args.skip_hopper or args.skip_energy):
        out["energy"] = []
        for prec in args.precisions:
            for dt in HOPPER_DTS:
                err, ke, sec = energy_run(dt, prec, args.device)
                rec = {"precision": prec, "dt": dt, "max_energy_error": float(err), "kinetic_energy_end": float(ke),
                       "relative_to_kinetic": float(err / ke), "seconds": sec}
                out["energy"].append(rec)
                print(f"energy {prec} dt={dt:.1e}: max |E - E0| {err:.2e} ({err / ke:.1e} of the final KE "
                      f"{ke:.0f}), {sec:.2f} s", flush=True)
                write_whole(path, json.dumps(out, indent=1))
    write_whole(path, json.dumps(out, indent=1))
    plot(out, ROOT / "docs" / "images" / f"work_precision_{tag}.png")
    print(f"wrote {path}")


def plot(out, png):
    """Top row: the two-body COR error (rms over the touch phases) against run time and against dt (with the
    phase mean, the systematic part, dotted), the contact-time error; bottom row: the hopper's largest position
    error against run time and against dt, the energy balance. Colour: contact scheme; line style: precision."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(16, 9.5))
    two = out["two_body"]
    for v, marker in ((0.1, "o"), (1.0, "s"), (10.0, "^")):
        for scheme, colour in COLOUR.items():
            for prec, ls in LINE.items():
                rows = [r for r in two
                        if r["v"] == v and r["precision"] == prec and r.get("contact_scheme", "lammps") == scheme]
                if not rows:
                    continue
                label = f"v = {v:g}, {scheme}, {prec}"
                axes[0, 0].loglog([r["seconds_per_collision"] for r in rows],
                                  [max(r["cor_rel_error"], 1e-16) for r in rows], ls, color=colour, marker=marker,
                                  ms=4, label=label)
                axes[0, 2].loglog([r["seconds_per_collision"] for r in rows],
                                  [max(r["contact_time_rel_error"], 1e-16) for r in rows], ls, color=colour,
                                  marker=marker, ms=4)
                if prec == "float64":
                    axes[0, 1].loglog([r["dt"] for r in rows], [max(r["cor_rel_error"], 1e-16) for r in rows], "-",
                                      color=colour, marker=marker, ms=4, label=f"v = {v:g}, {scheme}: rms")
                    axes[0, 1].loglog([r["dt"] for r in rows],
                                      [max(abs(r.get("cor_rel_error_mean", r["cor_rel_error"])), 1e-16) for r in rows],
                                      ":", color=colour, marker=marker, ms=3, mfc="none")
    axes[0, 0].set_xlabel("run time per collision (s)")
    axes[0, 0].set_ylabel(f"COR relative error, rms over {out.get('phases', 1)} touch phases")
    axes[0, 0].legend(fontsize=5, ncol=2)
    axes[0, 1].set_xlabel("dt")
    axes[0, 1].set_ylabel("COR relative error, float64 (solid: rms; dotted: |phase mean|)")
    axes[0, 1].legend(fontsize=6)
    axes[0, 2].set_xlabel("run time per collision (s)")
    axes[0, 2].set_ylabel("contact-time relative error (rms over phases)")
    for scheme, colour in COLOUR.items():
        for prec, ls in LINE.items():
            rows = [r for r in out["hopper"]
                    if r["precision"] == prec and r.get("contact_scheme", "lammps") == scheme]
            if not rows:
                continue
            axes[1, 0].loglog([r["seconds"] for r in rows], [max(r["max_position_error"], 1e-16) for r in rows], ls,
                              color=colour, marker="o", ms=4, label=f"{scheme}, {prec}")
            for r in rows:
                axes[1, 0].annotate(f"{r['dt']:.0e}", (r["seconds"], max(r["max_position_error"], 1e-16)), fontsize=5)
            axes[1, 1].loglog([r["dt"] for r in rows], [max(r["max_position_error"], 1e-16) for r in rows], ls,
                              color=colour, marker="o", ms=4, label=f"{scheme}, {prec}, max")
            axes[1, 1].loglog([r["dt"] for r in rows], [max(r["rms_position_error"], 1e-16) for r in rows], ls,
                              color=colour, marker=".", ms=3, alpha=0.5)
    ref = out.get("hopper_reference") or {}
    where = f"{ref.get('contact_scheme', 'lammps')} dt = {ref.get('dt', 1.25e-5):.3g}"
    axes[1, 0].set_xlabel("run time, 1600 grains x 5 periods (s)")
    axes[1, 0].set_ylabel(f"largest position error vs float64 {where} (d1)")
    axes[1, 0].legend(fontsize=6)
    axes[1, 1].set_xlabel("dt")
    axes[1, 1].set_ylabel("hopper position error (d1): max (large marks), rms (small)")
    axes[1, 1].legend(fontsize=6)
    ax = axes[1, 2]
    for prec, ls in LINE.items():
        rows = [r for r in out.get("energy", []) if r["precision"] == prec]
        if not rows:
            continue
        ax.loglog([r["seconds"] for r in rows], [max(r["relative_to_kinetic"], 1e-16) for r in rows], ls,
                  color="k", marker="o", ms=4, label=prec)
        for r in rows:
            ax.annotate(f"{r['dt']:.0e}", (r["seconds"], max(r["relative_to_kinetic"], 1e-16)), fontsize=5)
    ax.set_xlabel(f"run time, 1600 grains x {E_END:g} time unit (s)")
    ax.set_ylabel("max |E(t) - E(0)| / final kinetic energy")
    ax.set_title("energy balance, conservative contacts, outlet opened", fontsize=8)
    if out.get("energy"):
        ax.legend(fontsize=7)
    for a in axes.flat:
        a.grid(True, which="both", alpha=0.3)
    cost = [r for r in out.get("cost_per_step", []) if r.get("precision") == "float64" and r.get("pair_list") == "half"]
    extra = "; float64 cost per step (min) " + ", ".join(f"{d} {c * 1e3:.3f} ms" for d, c in cost[0]["min"].items()) \
        if cost else ""
    fig.suptitle(f"warpgran work-precision, {out['device']}, {out['date']} (colour: contact scheme, line: "
                 f"precision){extra}", fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=110)


if __name__ == "__main__":
    main()
