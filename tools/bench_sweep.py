"""Replicas per hour of a sweep in shards (warpgran sweep --workers N), for several N side by side in one run.

    python tools/bench_sweep.py [--scene scenes/hopper_small.toml] [--workers 1 2] [--fill-seeds 8]
        [--shard-seeds 2] [--gamma 14] [--repeats 1] [--device cpu] [--out docs/benchmarks/sweep.json]
    python tools/bench_sweep.py --scene scenes/hopper_paper.toml --device cuda --workers 1 2 4 8 --weak \
        --fill-seeds 256 --shard-seeds 128 --slots 128 --t-max 200      # one worker per GPU, weak scaling

Each configuration runs a sweep from an empty folder with the command line a user types, timed from start to
exit (the cluster's start and the workers' kernel loading included: a user pays them); configurations alternate
within each repeat so that a change of the machine's load hits them alike. Strong scaling (the default): every
configuration runs the same sweep (``--fill-seeds`` in shards of ``--shard-seeds``). Weak scaling (``--weak``):
``--fill-seeds`` per worker, so N workers run seeds 1 .. N x fill-seeds, and the shards of the first
M x fill-seeds seeds are the M-worker configuration's own. Replicas per hour = the replicas in the parts / the
wall time; the efficiency of N workers is their replicas per hour per worker over the first configuration's
(speed-up / N for strong scaling, the per-worker rate kept for weak).

Every part (one shard's results file) is digested (every field of its replica table); a part that several runs
made must have the same digest in all of them, as sharding promises (docs/scaling.md): on a GPU this is the check
that workers sharing a device, or on other devices, do not change a result. Each part also names the device and
the CUDA_VISIBLE_DEVICES its worker saw. The record names the host, its cores, the device, the sizes and the
date, and appends to ``--out`` (a JSON list).
"""

import argparse
import datetime
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from arguments import require_at_least, require_positive  # noqa: E402  (tools/, the script's own folder)
from records import append_records, read_records  # noqa: E402
from warpgran.precision import PRECISIONS  # noqa: E402


def replica_digest(rep) -> str:
    """SHA-256 over every field of a replica table (name, dtype, shape, bytes), fields in name order."""
    h = hashlib.sha256()
    for key in sorted(rep):
        a = rep[key]
        h.update(f"{key}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def sweep_parts(out: Path) -> list:
    """The parts in the sweep folder ``out``, as warpgran analyze and merge read a folder (warpgran.io.result_paths;
    the parts' names are warpgran.sweep's); a folder without any is refused in one line, where a count of 0 would be
    recorded as 0 replicas per hour."""
    from warpgran.errors import ConfigError
    from warpgran.io import result_paths

    try:
        return result_paths(out)
    except ConfigError as err:
        sys.exit(f"bench_sweep: the sweep made no parts: {err}")


def run_once(scene, workers, args, folder: Path) -> dict:
    out = folder / f"w{workers}"
    shutil.rmtree(out, ignore_errors=True)
    seeds = args.fill_seeds * workers if args.weak else args.fill_seeds
    cmd = [sys.executable, "-m", "warpgran.cli", "sweep", str(scene), "--fill-seeds", str(seeds),
           "--shard-seeds", str(args.shard_seeds), "--gamma", *[str(g) for g in args.gamma], "--device", args.device,
           "--workers", str(workers), "--out", str(out)]
    for flag, value in (("--slots", args.slots), ("--t-max", args.t_max), ("--precision", args.precision)):
        if value is not None:
            cmd += [flag, str(value)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=folder)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        sys.exit(f"bench_sweep: {' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    from warpgran.io import read_ensemble

    parts = sweep_parts(out)
    digests, where, n, censored = {}, set(), 0, 0
    for p in parts:
        part = read_ensemble([str(p)], running_as_censored=False)
        rep = part["replicas"]
        digests[p.name] = replica_digest(rep)
        n += int(len(rep["gamma"]))
        censored += int(rep["censored"].sum())
        # the device the part ran on, as its worker saw it
        name, visible = (part["attrs"].get(k, "") for k in ("device_name", "cuda_visible_devices"))
        where.add(f"{name or '?'} (CUDA_VISIBLE_DEVICES={visible})")
    return {"workers": workers, "fill_seeds": seeds, "wall_s": wall, "replicas": n, "censored": censored,
            "replicas_per_hour": n / wall * 3600.0, "parts": len(parts), "part_digests": digests,
            "parts_ran_on": sorted(where)}


def same_parts(runs) -> bool:
    """Whether every part made by several runs has the same digest in each."""
    seen = {}
    for r in runs:
        for name, digest in r["part_digests"].items():
            seen.setdefault(name, set()).add(digest)
    return all(len(d) == 1 for d in seen.values())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "hopper_small.toml"))
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--fill-seeds", type=int, default=8)
    ap.add_argument("--shard-seeds", type=int, default=2)
    ap.add_argument("--gamma", type=float, nargs="+", default=[14.0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--weak", action="store_true", help="--fill-seeds per worker (weak scaling)")
    ap.add_argument("--slots", type=int, help="worlds per batch (warpgran sweep's default if not given)")
    ap.add_argument("--t-max", type=float, help="censoring time in periods (default: the scene's)")
    ap.add_argument("--precision", choices=PRECISIONS, help="the sweep's --precision (default: the scene's)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "sweep.json"))
    args = ap.parse_args(argv)
    require_at_least(args, "bench_sweep", ("workers", "fill_seeds", "shard_seeds", "repeats"))
    if args.slots is not None:
        require_at_least(args, "bench_sweep", ("slots",))
    if args.t_max is not None:
        require_positive(args, "bench_sweep", ("t_max",))
    if not Path(args.scene).is_file():
        sys.exit(f"bench_sweep: {args.scene}: no such file")
    read_records(args.out)  # a bad --out refused now, not after every sweep has run
    args.scene = str(Path(args.scene).resolve())  # each run starts in a folder of its own
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for r in range(args.repeats):
            for w in args.workers:
                res = run_once(args.scene, w, args, Path(tmp))
                res["repeat"] = r
                runs.append(res)
                print(f"repeat {r}  workers {w}: {res['replicas']} replicas in {res['wall_s']:.1f} s = "
                      f"{res['replicas_per_hour']:.0f} replicas/h; parts ran on {', '.join(res['parts_ran_on'])}",
                      flush=True)
    best = {w: max(x["replicas_per_hour"] for x in runs if x["workers"] == w) for w in args.workers}
    w0 = args.workers[0]
    record = {"date": datetime.date.today().isoformat(), "host": platform.node(), "cpu_count": os.cpu_count(),
              "machine": platform.processor() or platform.machine(), "device": args.device,
              "scene": os.path.relpath(args.scene, ROOT), "scaling": "weak" if args.weak else "strong",
              "fill_seeds": args.fill_seeds, "fill_seeds_per": "worker" if args.weak else "sweep",
              "shard_seeds": args.shard_seeds, "gammas": args.gamma, "slots": args.slots, "t_max": args.t_max,
              "precision": args.precision, "runs": runs,
              "best_replicas_per_hour": {str(k): v for k, v in best.items()},
              "speedup_vs_first": {str(w): best[w] / best[w0] for w in args.workers},
              "efficiency_vs_first": {str(w): (best[w] / w) / (best[w0] / w0) for w in args.workers},
              "same_parts_in_every_run": same_parts(runs)}
    out = Path(args.out)
    append_records(out, record)
    print(f"\n{record['scaling']} scaling\nworkers  replicas/h  speedup  efficiency")
    for w in args.workers:
        print(f"{w:7d}  {best[w]:10.0f}  {record['speedup_vs_first'][str(w)]:7.2f}  "
              f"{record['efficiency_vs_first'][str(w)]:10.2f}")
    print("every part made by several runs has the same replicas bit for bit in each"
          if record["same_parts_in_every_run"] else "THE RUNS' PARTS DIFFER (see part_digests in the record)")
    print(f"appended to {out}")


if __name__ == "__main__":
    main()
