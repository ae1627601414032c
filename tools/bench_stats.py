"""Statistics benchmark: TAMSD and EB for an ensemble of arch-angle series on the paper's lag x T grid.

Default: 1000 arches x 1e5 frames x 5 angles (CTRW series, alpha = 0.3, held in memory: 4 GB in float64),
the paper's ten lags (Fig. 3e-f: 24 .. 5484) and twelve measurement times
T from 1500 to 1e5 - 100, Delta < T/2, margin 100. Times the grid (warpgran.stats.tamsd_grid inside
ensemble_tamsd) and the pooled EB, reports the peak memory, and extrapolates the direct O(T)-per-(lag, T)
twin from timing it on a few arches. Appends a record to docs/benchmarks/stats.json.

    python tools/bench_stats.py [--arches 1000] [--frames 100000]
"""

import argparse
import datetime
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from warpgran import stats  # noqa: E402
from records import append_records  # noqa: E402

PAPER_LAGS = [24, 44, 81, 149, 272, 496, 904, 1649, 3007, 5484]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arches", type=int, default=1000)
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--angles", type=int, default=5)
    ap.add_argument("--direct-arches", type=int, default=2, help="arches timed with the direct twin")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "stats.json"))
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    T_max = args.frames - 1 - 100
    Ts = np.unique(np.round(np.geomspace(1500, T_max, 12)).astype(np.int64))
    lags = np.array(PAPER_LAGS)

    t0 = time.perf_counter()
    series = [150.0 + 2.0 * stats.ctrw(1, args.frames - 1, 0.3, rng, dims=args.angles)[0] for _ in range(args.arches)]
    gen = time.perf_counter() - t0
    life = np.full(args.arches, float(args.frames + 100))
    t0 = time.perf_counter()
    ens = stats.ensemble_tamsd(series, life, Ts, lags, margin=100)
    t_grid = time.perf_counter() - t0
    t0 = time.perf_counter()
    centres, eb, _ = stats.eb_by_ratio(ens, np.geomspace(1e-3, 0.5, 13))
    t_eb = time.perf_counter() - t0
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6

    # the direct twin: one O(T) sum per (lag, T) pair with Delta < T/2
    pairs = [(int(lag), int(T)) for T in Ts for lag in lags if lag < 0.5 * T]
    t0 = time.perf_counter()
    for x in series[: args.direct_arches]:
        for lag, T in pairs:
            stats.tamsd_direct(x, [lag], T)
    t_direct = (time.perf_counter() - t0) / args.direct_arches * args.arches

    rec = {"date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, 2 cores (numpy)",
           "arches": args.arches, "frames": args.frames, "angles": args.angles, "lags": lags.tolist(),
           "T": Ts.tolist(), "grid_pairs": len(pairs), "generate_s": gen, "tamsd_grid_s": t_grid,
           "eb_s": t_eb, "direct_twin_extrapolated_s": t_direct, "peak_rss_GB": peak_gb,
           "series_GB": args.arches * args.frames * args.angles * 8 / 1e9,
           "eb_at_ratio": {f"{c:.3g}": (None if not np.isfinite(e) else float(e)) for c, e in zip(centres, eb)}}
    append_records(args.out, rec)
    print(f"{args.arches} arches x {args.frames} frames x {args.angles} angles, {len(pairs)} (lag, T) pairs")
    print(f"  TAMSD grid {t_grid:.1f} s, EB {t_eb:.2f} s, peak memory {peak_gb:.1f} GB "
          f"(series {rec['series_GB']:.1f} GB), direct twin extrapolated {t_direct:.0f} s")


if __name__ == "__main__":
    main()
