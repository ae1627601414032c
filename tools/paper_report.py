"""Report a paper-scale hopper run (issue: the hopper study end to end, its GPU part).

Reads what ``tools/paper_run.py wait`` brought back from the GPU machine (``results_light.h5`` and ``run.log``
of each run; several runs with disjoint fill seeds are pooled, replicas being independent) and writes

* a JSON record (default ``docs/benchmarks/paper_gamma14.json``): fill seeds tried, clogs accepted and rejected,
  failures, wall time of the pool and of the vibration (from the run's progress lines), replicas unclogged,
  censored at t_max and still running when the run stopped (right-censored at the periods they had run, from
  the checkpoint rows), the Kaplan-Meier median and quartiles, the mean over the unclogged replicas, the
  restricted mean (area under the Kaplan-Meier curve up to the longest time followed), the paper's mean
  (1.58e3 periods at Gamma = 14), the measured cost per replica and the projected time for the paper's 1469;
* the unclogging-time CCDF P(t >= tau) (Kaplan-Meier, with its 95 % band) as a PNG.

    python tools/paper_report.py RUN_DIR [RUN_DIR ...] --device "NVIDIA H100 80GB HBM3"
"""

import argparse
import datetime
import json
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from warpgran.analyze import rmst_horizon  # noqa: E402
from warpgran.io import (observations, read_ensemble, read_failures, read_pool_rows, read_rejected,  # noqa: E402
                         write_whole)
from warpgran.scene import scene_from_text  # noqa: E402
from warpgran.stats import kaplan_meier, restricted_mean  # noqa: E402

PAPER_MEAN = 1.58e3  # periods, Gamma = 14, L = 4.2 (SPEC §6)
PAPER_N = 1469


def wall_times(log: str) -> dict:
    """Wall seconds of the pool and of the vibration from the progress lines ``... [123 s]``."""
    out = {"pool_s": 0.0, "vibration_s": 0.0}
    for what, key in (("pool", "pool_s"), ("unclog", "vibration_s")):
        secs = [float(m) for m in re.findall(rf"^ {what} L=\S+: .*\[(\d+) s\]$", log, flags=re.M)]
        out[key] = max(secs) if secs else 0.0
    m = re.search(r"wrote .* \((\d+) s\)", log)
    out["total_s"] = float(m.group(1)) if m else None
    return out


def read_run(d: Path) -> dict:
    path = d / "results_light.h5"  # a light copy (warpgran.io.write_light_copy): the pool's rows, not its states
    # finished replicas, and those still running at the run's stop as right-censored at the periods they had run
    ens = read_ensemble([path])
    rep, attrs = ens["replicas"], ens["attrs"]
    scene = scene_from_text(str(attrs["scene"]))
    seeds = read_pool_rows(path)["seed"]
    rejected = read_rejected(path)["seed"]
    failed_pool = int((read_failures(path)["stage"] == "pool").sum())
    log = (d / "run.log").read_text(errors="replace") if (d / "run.log").exists() else ""
    return {"scene": scene, "rep": rep, "seeds": seeds, "rejected": rejected, "failed_pool": failed_pool,
            "attrs": attrs, "wall": wall_times(log), "dir": str(d)}


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def refuse_mixed_runs(runs) -> None:
    """Runs pool into one ensemble only if they ran one scene in one precision: parts made with another reading
    (``--set readings.wall_mass=particle``, docs/paper_run.md), another dt or another precision are other
    ensembles, to be reported apart. Exits with one line naming the first run that differs and the keys."""
    def values(r):
        v = _flat(r["scene"].model_dump(exclude={"text", "path"}))
        v["precision"] = str(r["attrs"].get("precision", r["scene"].numerics.precision))
        return v

    ref = values(runs[0])
    for r in runs[1:]:
        v = values(r)
        diff = sorted(k for k in set(ref) | set(v) if ref.get(k) != v.get(k))
        if diff:
            sys.exit(f"paper_report: {r['dir']} ran {', '.join(diff[:5])}{', ...' if len(diff) > 5 else ''} unlike "
                     f"{runs[0]['dir']}: runs of other readings, dt or precision are other ensembles; report them "
                     "apart")


def _finite(obj):
    """NaN (an undefined quantile) as null, so the record is strict JSON."""
    if isinstance(obj, float) and obj != obj:
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="folders with results_light.h5 and run.log")
    ap.add_argument("--device", required=True, help="the GPU the runs ran on (for the record)")
    ap.add_argument("--gamma", type=float, default=14.0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "paper_gamma14.json"))
    ap.add_argument("--figure", default=str(ROOT / "docs" / "images" / "ccdf_paper_gamma14.png"))
    args = ap.parse_args()
    runs = [read_run(Path(d)) for d in args.runs]
    refuse_mixed_runs(runs)
    # the runs read together as well: warpgran.io refuses a fill seed in two runs (a state counted twice)
    read_ensemble([Path(d) / "results_light.h5" for d in args.runs])
    times, cens, kinds, grains, planned = [], [], [], [], []
    per_run = []
    for r in runs:
        sc = r["scene"]
        rep = r["rep"]
        g = np.isclose(rep["gamma"], args.gamma)
        failed = rep["failed"].astype(bool)
        obs = observations(rep)  # failed replicas censored at their last sound look; older files' left out
        sel = g & obs["usable"]
        cen = ~obs["event"][sel]
        times += obs["time"][sel].tolist()
        cens += cen.tolist()
        kinds += np.where(rep["running"][sel], "running", np.where(failed[sel], "failed", np.where(
            cen, "censored", "unclogged"))).tolist()
        grains += rep["grains_left"][sel].tolist()
        planned += np.where(rep["running"][sel], np.nan, rep["t_max"][sel]).tolist()
        running = int(rep["running"][sel].sum())
        tried = len(r["seeds"]) + len(r["rejected"]) + r["failed_pool"]
        per_run.append({"dir": r["dir"], "fill_seeds": tried, "accepted": int(len(r["seeds"])),
                        "rejected": int(len(r["rejected"])), "failed_in_pool": r["failed_pool"],
                        "replicas_finished": int(sel.sum()) - running, "replicas_running_at_stop": running,
                        "failed_in_vibration": int((g & failed).sum()),
                        "dt": float(sc.numerics.dt),
                        "precision": str(r["attrs"].get("precision", sc.numerics.precision)),
                        "command": str(r["attrs"].get("command", "")), **r["wall"]})
    times, cens, kinds = np.asarray(times, float), np.asarray(cens, bool), np.asarray(kinds)
    km = kaplan_meier(times, cens)
    unclogged = times[kinds == "unclogged"]
    # the restricted mean up to analyze's horizon (the smallest t_max of the replicas run to their end), with its
    # standard error (warpgran.stats)
    planned = np.asarray(planned, float)
    horizon, horizon_rule = rmst_horizon(km, np.nan_to_num(planned, nan=np.inf), np.isnan(planned))
    restricted, restricted_se = restricted_mean(km, horizon)
    accepted = sum(p["accepted"] for p in per_run)
    tried = sum(p["fill_seeds"] for p in per_run)
    pool_s = sum(p["pool_s"] for p in per_run)
    vib_s = sum(p["vibration_s"] for p in per_run)
    n_rep = len(times)
    rec = {
        "what": "paper-scale hopper protocol, Gamma = %g, L = %g" % (args.gamma, runs[0]["scene"].hopper.outlet),
        "device": args.device, "date": datetime.date.today().isoformat(), "runs": per_run,
        "fill_seeds": tried, "accepted": accepted, "rejected_fraction": 1.0 - accepted / tried if tried else None,
        "replicas": n_rep, "unclogged": int((kinds == "unclogged").sum()),
        "censored_at_t_max": int((kinds == "censored").sum()), "running_at_stop": int((kinds == "running").sum()),
        "failed_censored_at_last_sound_look": int((kinds == "failed").sum()),
        "grains_left_mean": float(np.mean(grains)),
        "km_median_periods": km.median(), "km_median_ci95_periods": list(km.median_ci()),
        "km_median_ci95_note": (f"upper limit undefined: no replica left at risk after t = {km.last_time:g}, where S "
                                "falls to 0 before the upper band falls to 0.5" if km.median_ci_undefined()[1]
                                else None),
        "km_quartiles_periods": [km.quantile(0.25), km.quantile(0.75)],
        "mean_unclogged_periods": float(unclogged.mean()) if unclogged.size else None,
        "restricted_mean_periods": restricted, "restricted_mean_se_periods": restricted_se,
        "restricted_horizon_periods": horizon, "restricted_horizon_rule": horizon_rule,
        "paper_mean_periods": PAPER_MEAN,
        "pool_wall_s": pool_s, "vibration_wall_s": vib_s,
        "pool_s_per_accepted_clog": pool_s / accepted if accepted else None,
        "seconds_per_replica": (pool_s + vib_s) / n_rep if n_rep else None,
        "projected_s_for_paper_ensemble": (pool_s + vib_s) / n_rep * PAPER_N if n_rep else None,
        "paper_ensemble": PAPER_N,
        "ccdf": {"time_periods": km.time.tolist(), "ccdf": km.ccdf(km.time).tolist(),
                 "lower": np.concatenate([[1.0], km.lower])[:-1].tolist(),
                 "upper": np.concatenate([[1.0], km.upper])[:-1].tolist()},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_whole(args.out, json.dumps(_finite(rec), indent=1))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=150)
    t = km.time
    ax.step(t, rec["ccdf"]["ccdf"], where="post", color="C0", label=f"warpgran, {n_rep} replicas")
    ax.fill_between(t, rec["ccdf"]["lower"], rec["ccdf"]["upper"], step="post", color="C0", alpha=0.25, lw=0)
    ax.axvline(PAPER_MEAN, color="k", ls="--", lw=1, label="paper's mean, 1.58e3")
    if rec["mean_unclogged_periods"]:
        ax.axvline(rec["mean_unclogged_periods"], color="C1", ls=":", lw=1.2, label="mean of the unclogged")
    if km.time.size:
        ax.set_xscale("log")
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no unclogged replica yet", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("unclogging time t (periods)")
    ax.set_ylabel("P(t >= tau)")
    ax.set_title(f"Gamma = {args.gamma:g}, L = {runs[0]['scene'].hopper.outlet:g} ({args.device})", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure)
    print(json.dumps({k: v for k, v in rec.items() if k not in ("ccdf", "runs")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
