"""Hopper-level effect of the time step, the precision and the contact scheme: the same fill seeds clogged and
vibrated at several dt (and precisions, contact schemes), the distributions of grains left, arch sizes and
unclogging times compared by a two-sample statistic, with its sampling noise beside it (docs/accuracy.md).

For each dt (the scene's, and multiples), each precision and each contact scheme (by default the scene's): a
pool of ``--count`` clogged states from fill seeds 1, 2, ..., then each state vibrated at ``--gamma``. Every
distribution is compared with the one of the reference run (the first run: the smallest dt, the first precision
and scheme; or with ``--reference FILE`` the reference run stored in an earlier record of the same scene, seeds,
gamma and censoring, which is then not run again) by the two-sample Kolmogorov-Smirnov statistic D and its
p-value (scipy), and D is set beside its sampling noise: the median D between two random halves of the reference
sample, scaled to the full sample sizes (D ~ 1/sqrt(n)). Writes docs/benchmarks/dt_hopper_<scene>.json (or
--out) and prints a table. A run without a ``contact_scheme`` key (records before 2026-12-17) is LAMMPS's.

    python tools/dt_hopper_stats.py [--scene scenes/hopper_small.toml] [--dts 5e-5 1e-4 2e-4] [--count 24]
    python tools/dt_hopper_stats.py --dts 1e-4 --precisions float64 mixed --count 48 \
        --out docs/benchmarks/precision_hopper_hopper_small.json
    python tools/dt_hopper_stats.py --dts 2e-4 --schemes second_order \
        --reference docs/benchmarks/dt_hopper_hopper_small.json \
        --out docs/benchmarks/dt_hopper_hopper_small_second_order.json
"""

import argparse
import datetime
import json
import math
import time
from pathlib import Path

import numpy as np
import warp as wp
from scipy import stats

from warpgran.io import write_whole
from warpgran.materials import CONTACT_SCHEMES
from warpgran.protocol import Replica, make_pool, run_vibration
from warpgran.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def noise_d(sample, rng, repeats=200):
    """The KS D expected between two samples of size n from one distribution: the median D between two random
    halves of ``sample`` (size n/2 each, D ~ sqrt(4/n)), divided by sqrt(2) (two samples of n: D ~ sqrt(2/n))."""
    x = np.asarray(sample, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) < 4:
        return math.nan
    ds = []
    for _ in range(repeats):
        p = rng.permutation(len(x))
        a, b = x[p[: len(x) // 2]], x[p[len(x) // 2:]]
        ds.append(stats.ks_2samp(a, b).statistic)
    return float(np.median(ds)) / math.sqrt(2.0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "hopper_small.toml"))
    ap.add_argument("--dts", type=float, nargs="+", default=[5e-5, 1e-4, 2e-4])
    ap.add_argument("--count", type=int, default=24)
    ap.add_argument("--gamma", type=float, default=14.0)
    ap.add_argument("--t-max", type=float, default=300.0, help="censoring, periods")
    ap.add_argument("--precisions", nargs="+", help="default: the scene's")
    ap.add_argument("--schemes", nargs="+", choices=CONTACT_SCHEMES, help="contact schemes, default: the scene's")
    ap.add_argument("--reference", help="compare with the reference run of this earlier record instead of running one")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", help="default docs/benchmarks/dt_hopper_<scene>.json")
    args = ap.parse_args()
    wp.config.quiet = True
    base = load_scene(args.scene)
    rng = np.random.default_rng(0)
    runs = []
    precisions = args.precisions or [base.numerics.precision]
    schemes = args.schemes or [base.numerics.contact_scheme]
    stored = None
    if args.reference:
        old = json.loads(Path(args.reference).read_text())
        same = {"scene": Path(args.scene).name, "gamma": args.gamma, "t_max_periods": args.t_max, "count": args.count}
        differ = {k: (old.get(k), v) for k, v in same.items() if old.get(k) != v}
        if differ:
            raise SystemExit(f"--reference {args.reference}: another experiment ({differ})")
        ref_key = old.get("reference") or {"dt": old["runs"][0]["dt"], "precision": old["runs"][0].get("precision")}
        stored = next(r for r in old["runs"] if r["dt"] == ref_key["dt"]
                      and r.get("precision", base.numerics.precision)
                      == (ref_key["precision"] or base.numerics.precision))
        stored = {"precision": base.numerics.precision, "contact_scheme": "lammps", **stored,
                  "stored_in": args.reference}
        runs.append(stored)
    for dt, precision, scheme in [(dt, p, c) for dt in sorted(args.dts) for p in precisions for c in schemes]:
        numerics = base.numerics.model_copy(update={"dt": dt, "precision": precision, "contact_scheme": scheme})
        scene = base.model_copy(update={"numerics": numerics})
        t0 = time.perf_counter()
        states, rejected = make_pool(scene, count=args.count, first_seed=1, slots=args.count + 4, device=args.device,
                                     check_steps=int(round(0.1 / dt)) // 2 * 2, progress=None)
        t_pool = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = run_vibration(scene, states, [Replica(k, args.gamma, args.t_max) for k in range(len(states))],
                            slots=len(states), device=args.device, progress=None)
        t_vib = time.perf_counter() - t0
        runs.append({"dt": dt, "precision": precision, "contact_scheme": scheme, "seeds": [s.seed for s in states],
                     "rejected": len(rejected),
                     "grains_left": [s.grain_count for s in states], "arch_size": [len(s.arch_grains) for s in states],
                     "unclog_time": [r["unclog_time"] for r in res], "censored": [bool(r["censored"]) for r in res],
                     "pool_seconds": t_pool, "vibration_seconds": t_vib})
        print(f"dt = {dt:.1e} {precision} {scheme}: pool {t_pool:.0f} s ({len(rejected)} rejected), "
              f"vibration {t_vib:.0f} s", flush=True)
    ref = runs[0]
    if stored is not None and any(r["seeds"] != ref["seeds"] for r in runs[1:]):
        raise SystemExit("the stored reference pool has other fill seeds than this run's")
    rows = []
    for run in runs:
        for key in ("grains_left", "arch_size", "unclog_time"):
            a = np.asarray(ref[key], dtype=float)
            b = np.asarray(run[key], dtype=float)
            a, b = a[np.isfinite(a)], b[np.isfinite(b)]
            ks = stats.ks_2samp(a, b)
            rows.append({"dt": run["dt"], "precision": run["precision"], "contact_scheme": run["contact_scheme"],
                         "quantity": key, "mean": float(b.mean()), "mean_ref": float(a.mean()),
                         "ks_d": float(ks.statistic), "p_value": float(ks.pvalue),
                         "noise_d": noise_d(ref[key], rng), "n": int(b.size), "n_ref": int(a.size)})
    out = {"scene": Path(args.scene).name, "device": args.device,
           "reference": {"dt": ref["dt"], "precision": ref["precision"], "contact_scheme": ref["contact_scheme"],
                         **({"stored_in": args.reference} if stored is not None else {})},
           "date": datetime.date.today().isoformat(),
           "gamma": args.gamma, "t_max_periods": args.t_max, "count": args.count, "runs": runs, "comparison": rows}
    path = Path(args.out) if args.out else ROOT / "docs" / "benchmarks" / f"dt_hopper_{Path(args.scene).stem}.json"
    write_whole(path, json.dumps(out, indent=1))
    print(f"{'dt':>8} {'precision':>9} {'scheme':>12} {'quantity':>12} {'mean':>8} {'ref':>8} {'KS D':>6} "
          f"{'noise D':>8} {'p':>6}")
    for r in rows:
        print(f"{r['dt']:8.1e} {r['precision']:>9} {r['contact_scheme']:>12} {r['quantity']:>12} {r['mean']:8.2f} "
              f"{r['mean_ref']:8.2f} {r['ks_d']:6.2f} {r['noise_d']:8.2f} {r['p_value']:6.2f}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
