"""Two versions of warpgran's CPU path side by side in one run: a base commit against the working tree.

A change to a CPU kernel is measured here before its speed is claimed. The base commit is checked out into a
temporary git worktree; each side runs in its own process (its own compiled kernels), the sides alternate
``--rounds`` times, and each process times ``--repeats`` runs of ``--steps`` steps of the packings of
tools/bench_cpu_lammps.py (the settled paper hopper and the dense pile, its ``warpgran_sim``: compiled, recorded,
warmed up) in each precision. Shared machines have slow spells of up to 1.8x lasting seconds, which only ever add
time, so the figure to compare is each side's fastest run (``ratio_of_fastest``); the medians are kept beside it.

    python tools/bench_cpu_ab.py --base HEAD~1 [--rounds 5] [--packings pile hopper] [--precision float64 float32]

Results are appended to --out (default docs/benchmarks/cpu_ab.json); the last lines print the table.
"""

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from arguments import require_at_least  # tools/, the script's own folder

ROOT = Path(__file__).resolve().parents[1]


def worker(root, packings, precisions, steps, repeats):
    """In a process of its own: ns per grain-step of every timed run, {packing: {precision: [ns, ...]}}, for the
    warpgran checked out at ``root`` (its tools/bench_cpu_lammps.py builds the packings)."""
    sys.path[:0] = [str(root), str(Path(root) / "tools")]
    import numpy as np
    import warp as wp

    wp.config.quiet = True
    import bench_cpu_lammps as bench
    import bench_engine

    out = {}
    for name in packings:
        if hasattr(bench, "packing_named"):  # tools/packing.py reads the file, with its stored geometry
            packing = bench.packing_named(name)
        else:  # a base commit from before tools/packing.py: its builders took the npz file itself
            packing = np.load(bench.PILE if name == "pile" else bench_engine.PACKING)
        for prec in precisions:
            sim = bench.warpgran_sim(name, packing, prec)
            runs = [bench.warpgran_seconds(sim, steps) for _ in range(repeats)]
            out.setdefault(name, {})[prec] = [s / (steps * sim.model.grain_count) * 1e9 for s in runs]
    return out


def git(*args, cwd=ROOT):
    proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:  # e.g. a --base that names no commit
        sys.exit(f"bench_cpu_ab: git {' '.join(args)}: {proc.stderr.strip().splitlines()[-1]}")
    return proc.stdout.strip()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="HEAD~1", help="the commit to compare against (default HEAD~1)")
    ap.add_argument("--packings", nargs="+", default=["pile", "hopper"], choices=["hopper", "pile"])
    ap.add_argument("--precision", nargs="+", default=["float64", "float32"], choices=["float64", "float32"])
    ap.add_argument("--rounds", type=int, default=5, help="alternations of the two sides (default 5)")
    ap.add_argument("--steps", type=int, default=500, help="steps per timed run (default 500)")
    ap.add_argument("--repeats", type=int, default=12, help="timed runs per process (default 12)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "cpu_ab.json"))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    require_at_least(args, "bench_cpu_ab", ("rounds", "steps", "repeats"))
    if args.worker:
        print(json.dumps(worker(args.worker, args.packings, args.precision, args.steps, args.repeats)))
        return

    base = git("rev-parse", "--short", args.base)
    head = git("rev-parse", "--short", "HEAD") + ("+changes" if git("status", "--porcelain", "--untracked-files=no")
                                                 else "")
    runs = {"base": {}, "head": {}}
    with tempfile.TemporaryDirectory(prefix="warpgran-ab-") as tmp:
        tree = Path(tmp) / "base"
        git("worktree", "add", "--detach", str(tree), base)
        try:
            sides = {"base": tree, "head": ROOT}
            cmd = [sys.executable, str(Path(__file__).resolve()), "--packings", *args.packings, "--precision",
                   *args.precision, "--steps", str(args.steps), "--repeats", str(args.repeats)]
            t0 = time.perf_counter()
            for r in range(args.rounds):
                for side, root in sides.items():
                    proc = subprocess.run([*cmd, "--worker", str(root)], capture_output=True, text=True)
                    if proc.returncode != 0:
                        sys.exit(f"bench_cpu_ab: the {side} side failed:\n{proc.stderr[-2000:]}")
                    got = json.loads(proc.stdout.strip().splitlines()[-1])
                    for name, by_prec in got.items():
                        for prec, ns in by_prec.items():
                            runs[side].setdefault(name, {}).setdefault(prec, []).extend(ns)
                print(f"round {r + 1}/{args.rounds} done ({time.perf_counter() - t0:.0f} s)", flush=True)
        finally:
            git("worktree", "remove", "--force", str(tree))

    machine = f"CPU ({platform.processor() or platform.machine()}, {os.cpu_count()} cores; 1 thread)"
    rows = []
    for name in args.packings:
        for prec in args.precision:
            b, h = runs["base"][name][prec], runs["head"][name][prec]
            rec = {"machine": machine, "date": datetime.date.today().isoformat(), "base": base, "head": head,
                   "packing": name, "precision": prec, "steps_per_run": args.steps, "rounds": args.rounds,
                   "base_ns_per_grain_step": b, "head_ns_per_grain_step": h,
                   "base_fastest": min(b), "head_fastest": min(h),
                   "base_median": statistics.median(b), "head_median": statistics.median(h),
                   "ratio_of_fastest": min(b) / min(h), "ratio_of_medians": statistics.median(b) / statistics.median(h)}
            rows.append(rec)
    sys.path.insert(0, str(ROOT))
    from records import append_records

    append_records(args.out, *rows)
    print(f"\n{machine}: {base} (base) against {head} (head), {args.rounds} alternating rounds of "
          f"{args.repeats} runs of {args.steps} steps; speed-up = base time / head time")
    print("packing precision   ns/grain-step fastest: base  head  speed-up   medians: base  head  speed-up")
    for r in rows:
        print(f"{r['packing']:7s} {r['precision']:9s} {r['base_fastest']:27.1f} {r['head_fastest']:5.1f} "
              f"{r['ratio_of_fastest']:9.2f} {r['base_median']:15.1f} {r['head_median']:5.1f} "
              f"{r['ratio_of_medians']:9.2f}")


if __name__ == "__main__":
    main()
