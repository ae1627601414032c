"""Validation of the direct waiting-time measurement (warpgran.waiting_times) on synthetic arches with known answers.

For each alpha and each jitter / jump_size ratio, seeded synthetic arch series (warpgran.waiting_times.
synthetic_series: Pareto CTRW waits w = t0 U^(-1/alpha), t0 = 1 frame, every angle jumping by N(0, jump_size^2) at
each renewal, white jitter per frame; N_phi drawn from 2..4 per series) go through detect_jumps with its default
penalty rule, and the tool reports

* recall and precision of the jump times (a true jump matched one-to-one by a detected one within +-tolerance
  frames, pooled over the series), recall of the "isolated" true jumps (both neighbouring waits >= 10 frames)
  and the fraction matched exactly (tolerance 0);
* alpha by pareto_tail_mle (t_min, whole-period correction) on the true waits (what the discretisation alone
  leaves) and on the detected ones, with their 95 % intervals, the first wait of each series dropped (left
  truncation) and, for comparison, right-censored (waiting_times' default);
* the EB of the event counts n(T = frames) from the true and the detected jumps beside its T -> infinity limit;
* on pure jitter (no jump at all) the false jumps per series.

Writes docs/benchmarks/waiting_times.json (date, machine, sizes, the penalty rule) and prints a table. The default
run (2 alphas x 5 ratios x 250 series of 3000 frames, plus 200 pure-jitter series) takes about 2-3 minutes on one
core; --quick (40 series of 2000 frames) about 15 s and writes nothing unless --out is given.

    nice python tools/waiting_time_validation.py [--quick] [--series 250] [--frames 3000] [--out PATH]
"""

import argparse
import datetime
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from warpgran import waiting_times as wt
from warpgran.io import write_whole

ISOLATED = 10
"""A true jump is "isolated" when both waits around it are at least this many frames long."""


def finite_or_none(value):
    """The record with every NaN or infinity as null (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def pooled_waits(jumps_list, frames, first):
    parts = [wt.waiting_times(j, frames, first=first) for j in jumps_list]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def isolated(true_frames, frames):
    edges = np.concatenate([[0], true_frames, [frames]])
    gaps = np.diff(edges)
    return true_frames[(gaps[:-1] >= ISOLATED) & (gaps[1:] >= ISOLATED)]


def one_config(alpha, ratio, args, seed):
    rng = np.random.default_rng(seed)
    jump_size = 1.0
    true_j, det_j, jitters = [], [], []
    counts = {"matched": 0, "true": 0, "detected": 0, "exact": 0, "iso_matched": 0, "iso_true": 0}
    t_detect = 0.0
    for _ in range(args.series):
        n_phi = int(rng.integers(args.n_phi[0], args.n_phi[1] + 1))
        x, tj = wt.synthetic_series(rng, args.frames, n_phi, alpha, jitter=ratio * jump_size, jump_size=jump_size)
        t = time.perf_counter()
        dj = wt.detect_jumps(x)
        t_detect += time.perf_counter() - t
        m, _, _ = wt.match_jumps(tj, dj, tolerance=args.tolerance)
        counts["matched"] += m
        counts["exact"] += wt.match_jumps(tj, dj, tolerance=0)[0]
        counts["true"] += tj.size
        counts["detected"] += dj.size
        iso = isolated(tj, args.frames)
        counts["iso_true"] += iso.size
        counts["iso_matched"] += wt.match_jumps(iso, dj, tolerance=args.tolerance)[0]
        true_j.append(tj)
        det_j.append(dj)
        jitters.append(float(np.median(wt.noise_scale(x))))

    def fit(jumps, first):
        w, c = pooled_waits(jumps, args.frames, first)
        a, lo, hi = wt.pareto_tail_mle(w, c, t_min=args.t_min)
        r = int(((w >= args.t_min) & ~c).sum())
        return {"alpha": a, "ci": [lo, hi], "tail_waits": r}

    ev_true = wt.event_counts(true_j, args.frames, alpha=alpha)
    ev_det = wt.event_counts(det_j, args.frames, alpha=alpha)
    return {
        "alpha_true": alpha, "jitter_over_jump": ratio, "series": args.series,
        "true_jumps": counts["true"], "detected_jumps": counts["detected"],
        "recall": counts["matched"] / counts["true"],
        "precision": counts["matched"] / counts["detected"] if counts["detected"] else math.nan,
        "recall_isolated": counts["iso_matched"] / counts["iso_true"] if counts["iso_true"] else math.nan,
        "exact_fraction": counts["exact"] / counts["true"],
        "jitter_measured_over_true": float(np.median(jitters)) / (ratio * jump_size),
        "alpha_from_true_waits": fit(true_j, "drop"),
        "alpha_from_detected": fit(det_j, "drop"),
        "alpha_from_detected_first_censored": fit(det_j, "censored"),
        "eb_counts_true": ev_true.eb, "eb_counts_detected": ev_det.eb, "eb_limit": ev_true.eb_limit,
        "detect_seconds_per_series": t_detect / args.series,
    }


def noise_rows(args, seed):
    rng = np.random.default_rng(seed)
    rows = []
    for n_phi in range(args.n_phi[0], args.n_phi[1] + 1):
        false = 0
        for _ in range(args.noise_series):
            scale = rng.uniform(0.1, 3.0, n_phi)  # a different jitter per angle
            false += wt.detect_jumps(150.0 + rng.normal(size=(args.frames, n_phi)) * scale).size
        rows.append({"n_phi": n_phi, "series": args.noise_series, "false_jumps": false,
                         "false_per_series": false / args.noise_series})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.3, 0.6])
    ap.add_argument("--ratios", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.4, 0.8],
                    help="jitter / jump_size")
    ap.add_argument("--series", type=int, default=250, help="series per (alpha, ratio)")
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--n-phi", type=int, nargs=2, default=[2, 4], metavar=("LO", "HI"))
    ap.add_argument("--noise-series", type=int, default=None, help="pure-jitter series per N_phi")
    ap.add_argument("--t-min", type=float, default=20.0, help="tail threshold of the alpha fit (frames)")
    ap.add_argument("--tolerance", type=int, default=2, help="frames within which a detected jump matches")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="40 series of 2000 frames, no JSON unless --out")
    ap.add_argument("--out", default=None, help="JSON path (default docs/benchmarks/waiting_times.json)")
    args = ap.parse_args()
    if args.quick:
        args.series, args.frames = 40, 2000
    if args.noise_series is None:
        args.noise_series = 20 if args.quick else 67
    out = args.out or (None if args.quick else str(ROOT / "docs" / "benchmarks" / "waiting_times.json"))

    t_start = time.perf_counter()
    rows = []
    for ia, alpha in enumerate(args.alphas):
        for ir, ratio in enumerate(args.ratios):
            rows.append(one_config(alpha, ratio, args, np.random.SeedSequence([args.seed, ia, ir])))
    noise = noise_rows(args, np.random.SeedSequence([args.seed, 999]))
    wall = time.perf_counter() - t_start

    print(f"{args.series} series x {args.frames} frames per row, N_phi {args.n_phi[0]}..{args.n_phi[1]}, "
          f"tolerance +-{args.tolerance} frames, t_min {args.t_min:g}, first wait dropped ({wall:.0f} s)")
    print(" alpha  jit/jump  jumps  recall  rec_iso  exact  precis  alpha(true waits)      alpha(detected)"
          "        a(det,1st cens)  EB_n true/det/limit")
    def a(fit):
        return f"{fit['alpha']:.3f} [{fit['ci'][0]:.3f},{fit['ci'][1]:.3f}]"

    for r in rows:
        print(f" {r['alpha_true']:.2f}   {r['jitter_over_jump']:5.2f}   {r['true_jumps']:6d}  {r['recall']:.3f}   "
              f"{r['recall_isolated']:.3f}   {r['exact_fraction']:.3f}  {r['precision']:.3f}   "
              f"{a(r['alpha_from_true_waits'])}  {a(r['alpha_from_detected'])}  "
              f"{r['alpha_from_detected_first_censored']['alpha']:.3f}            "
              f"{r['eb_counts_true']:.3f}/{r['eb_counts_detected']:.3f}/{r['eb_limit']:.3f}")
    for n in noise:
        print(f" pure jitter, N_phi = {n['n_phi']}: {n['false_jumps']} false jumps in {n['series']} series")

    if out:
        import ruptures

        record = {
            "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores (numpy {np.__version__}, "
                       f"ruptures {ruptures.__version__})",
            "tool": "tools/waiting_time_validation.py", "quick": args.quick, "seconds": round(wall, 1),
            "series_per_row": args.series, "frames": args.frames, "n_phi": args.n_phi, "t0_frames": 1.0,
            "jump_size": 1.0,
            "seed": args.seed, "tolerance_frames": args.tolerance, "t_min": args.t_min, "isolated_min_wait": ISOLATED,
            "detector": "ruptures.KernelCPD(kernel='linear') = PELT on the l2 cost, min_size 2",
            "penalty_rule": wt.PENALTY_RULE,
            "alpha_fit": "pareto_tail_mle, whole-period correction tau = ceil(t_min) - 1/2, gamma(r) 95 % interval",
            "eb_limit_formula": "2 Gamma(1+alpha)^2 / Gamma(1+2 alpha) - 1 = warpgran.stats.eb_limit",
            "rows": rows, "pure_jitter": noise,
        }
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        write_whole(out, json.dumps(finite_or_none(record), indent=1, allow_nan=False) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
