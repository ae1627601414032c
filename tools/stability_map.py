"""Stability map of the time integration: which (stiffness, dt, impact speed, damping, size ratio, overlap,
friction, precision) combinations stay stable, and whether the critical-step estimate of warpgran.timestep
predicts the boundary.

Each case is one two-grain collision in its own run (no gravity): grains of radii R and R * ratio (mass
(2R)^3) approach at speed v, head-on (mu = 0) or with an impact parameter of half the radius sum (mu = 10),
or start at rest overlapping by half the smaller radius ("deep overlap", v = 0). The time step is
dt = s * dt_crit with dt_crit the estimate (timestep.contact_step at the impact speed; for the deep overlap at
the speed the stored elastic energy would give). A case is unstable when any value becomes non-finite, the
kinetic energy after the contact exceeds 1.5 times the energy put in, or (head-on) the grains pass through
each other.
The boundary of a combination is the smallest s that is unstable. Combinations whose elastic Hertz overlap
delta_max would exceed the smaller radius (a soft contact hit so fast that the grains pass through each other
in exact arithmetic too: kn = 2e3 at v = 100) are kept in the file but left out of the boundary statistics.

Writes docs/benchmarks/stability_map.json (every case, and the boundaries) and prints a summary.

    python tools/stability_map.py [--quick]
"""

import argparse
import datetime
import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import warp as wp

import warpgran as wg
from warpgran.timestep import contact_duration, contact_step
from warpgran.materials import ContactParameters, MaterialTable

ROOT = Path(__file__).resolve().parents[1]


def collide(kn, gamma_n, mu, v, ratio, deep, precision, s):
    r1, r2 = 0.5, 0.5 * ratio
    m1, m2 = (2 * r1) ** 3, (2 * r2) ** 3
    m_eff, r_eff = m1 * m2 / (m1 + m2), r1 * r2 / (r1 + r2)
    if deep:
        delta0 = 0.5 * min(r1, r2)
        energy = 0.4 * kn * math.sqrt(r_eff) * delta0**2.5  # elastic energy of the overlap
        v_eff = math.sqrt(2 * energy / m_eff)
    else:
        delta0, v_eff = 0.0, v
    dt_crit, _, _, delta_max = contact_step(kn, gamma_n, m_eff, r_eff, v_eff)
    dt = s * dt_crit
    t_c = contact_duration(kn, m_eff, r_eff, v_eff)
    steps = int(math.ceil(4.0 * t_c / dt)) + 4
    mats = MaterialTable(1)
    mats.set(0, 0, ContactParameters(kn=kn, kt=2.0 * kn / 7.0, gamma_n=gamma_n, gamma_t=0.0, mu=mu))
    b = wg.ModelBuilder(materials=mats, world_count=1, gravity=(0.0, 0.0))
    gap = r1 + r2 - delta0
    offset = 0.5 * (r1 + r2) if mu > 0 else 0.0
    along = math.sqrt(max(gap**2 - offset**2, 1e-12))
    vel = [[0.0, 0.0], [0.0, 0.0]] if deep else [[m2 / (m1 + m2) * v, 0.0], [-m1 / (m1 + m2) * v, 0.0]]
    b.add_grains(world=0, positions=[[0.0, 0.0], [along, offset]], radii=[r1, r2], masses=[m1, m2], velocities=vel)
    span = 4.0 + v * steps * dt
    model = b.finalize("cpu", precision=precision, domain=(-span, -span, span, span))
    sim = wg.Simulator(model, dt=dt, skin=0.5 * (r1 + r2), neighbor_capacity=4, graph=False)
    e_in = 0.5 * m_eff * v_eff**2
    sim.run(steps)
    x, vv = sim.state.x.numpy().astype(np.float64), sim.state.v.numpy().astype(np.float64)
    w = sim.state.omega.numpy().astype(np.float64)
    finite = np.isfinite(x).all() and np.isfinite(vv).all() and np.isfinite(w).all()
    e_out = float(0.5 * (m1 * (vv[0] ** 2).sum() + m2 * (vv[1] ** 2).sum())
                  + 0.2 * (m1 * r1**2 * w[0] ** 2 + m2 * r2**2 * w[1] ** 2)) if finite else math.inf
    passed = finite and offset == 0.0 and (x[1, 0] - x[0, 0]) < 0.0  # head-on only: oblique grains may slide past
    stable = finite and not passed and e_out <= 1.5 * e_in + 1e-300
    return {"kn": kn, "gamma_n": gamma_n, "mu": mu, "v": v, "ratio": ratio, "deep_overlap": deep,
            "precision": precision, "s": s, "dt": dt, "dt_crit": dt_crit, "steps": steps,
            "energy_ratio": (e_out / e_in) if e_in > 0 and math.isfinite(e_out) else None, "finite": bool(finite),
            "passed_through": bool(passed), "stable": bool(stable), "delta_max": delta_max,
            "valid": bool(delta_max < min(r1, r2))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a coarse grid (for a first look)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "stability_map.json"))
    args = ap.parse_args()
    wp.config.quiet = True
    kns = [2e3, 2e5, 2e7, 2e9]
    speeds = [0.1, 1.0, 10.0, 100.0]
    gammas = [0.0, 500.0, 5e4]  # none, the paper's, strongly overdamped
    ratios = [1.0, 5.0]
    mus = [0.0, 10.0]
    precisions = ["float64", "float32", "mixed"]
    factors = [0.5, 0.8, 1.0, 1.25, 1.6, 2.0]
    if args.quick:
        kns, speeds, gammas, ratios, mus, precisions = [2e5], [1.0, 100.0], [0.0, 500.0], [1.0], [0.0], ["float64"]
    cases = []
    combos = [(kn, g, mu, v, r, False, p) for kn, g, mu, v, r, p in itertools.product(kns, gammas, mus, speeds, ratios, precisions)]
    combos += [(kn, g, 0.0, 0.0, r, True, p) for kn, g, r, p in itertools.product(kns, gammas, ratios, precisions)]
    t0 = time.perf_counter()
    boundaries = []
    for k, combo in enumerate(combos):
        rows = [collide(*combo, s) for s in factors]
        cases += rows
        unstable = [r["s"] for r in rows if not r["stable"]]
        boundaries.append({"valid": rows[0]["valid"], "delta_max": rows[0]["delta_max"], "kn": combo[0], "gamma_n": combo[1], "mu": combo[2], "v": combo[3], "ratio": combo[4],
                           "deep_overlap": combo[5], "precision": combo[6],
                           "first_unstable_s": min(unstable) if unstable else None,
                           "stable_above_first_unstable": [r["s"] for r in rows if r["stable"] and unstable
                                                           and r["s"] > min(unstable)]})
        if k % 20 == 0:
            print(f"{k}/{len(combos)} combinations ({time.perf_counter() - t0:.0f} s)", flush=True)
    rec = {"date": datetime.date.today().isoformat(), "device": "CPU (1 thread)", "factors": factors,
           "criterion": "unstable: non-finite, or KE after > 1.5 x energy in, or passed through",
           "boundaries": boundaries, "cases": cases, "seconds": time.perf_counter() - t0}
    Path(args.out).write_text(json.dumps(rec, separators=(",", ":")))  # 2592 cases: kept compact
    valid = [b for b in boundaries if b["valid"]]
    first = [b["first_unstable_s"] for b in valid]
    below = [b for b in valid if b["first_unstable_s"] is not None and b["first_unstable_s"] < 1.0]
    never = sum(f is None for f in first)
    print(f"{len(boundaries)} combinations x {len(factors)} steps in {rec['seconds']:.0f} s; "
          f"{len(boundaries) - len(valid)} left out (delta_max > smaller radius)")
    for s in factors:
        print(f"  first unstable at dt = {s:4.2f} dt_crit: {sum(f == s for f in first):4d}")
    print(f"  stable up to {factors[-1]} dt_crit: {never}")
    print(f"  unstable below the estimate (s < 1): {len(below)}")
    for b in below[:10]:
        print("   ", {k: b[k] for k in ("kn", "gamma_n", "mu", "v", "ratio", "deep_overlap", "precision",
                                       "first_unstable_s")})


if __name__ == "__main__":
    main()
