"""A sampled profile of the CPU step's kernels, instruction by instruction (docs/performance.md, CPU section).

Warp compiles each CPU kernel into an object file in its kernel cache and links it into memory, where a profiler
sees anonymous code. This tool runs the step under ``perf record -e cpu-clock`` (a software clock: no hardware
counters needed), records where the contact-force and step kernels' entry points were loaded, and maps every
sample inside them back onto ``objdump``'s disassembly of their object files. It prints each kernel's share of
the run's samples and its hottest instructions; ``--listing`` writes the whole annotated disassembly. With
``--lines`` the kernels are compiled (into a temporary kernel cache) with Warp's line information and a line
table, so that each instruction maps to the Python line of warpgran it came from (the innermost Python frame of
its inline chain), and the hottest lines are printed too: the instructions are the same (a line table does not
change the compiled code; checked on the contact kernel, 859 instructions identical). The mapping is as good as
the optimiser leaves it: code it merged or moved keeps one of its lines, and a call's own line stands for the
callee's lines it could not tell apart.

A sample lands on the instruction that was waiting to retire, usually the one after a long-latency load, square
root or division, so read a hot instruction together with the few before it.

    python tools/profile_cpu.py [--packing pile] [--precision float64] [--steps 5000] [--top 25] [--lines]
                                [--listing FILE]

Needs ``perf`` (linux-tools) and ``objdump`` (binutils); a kernel_cache compiled on this machine.
"""

import argparse
import collections
import ctypes
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from arguments import require_at_least  # tools/, the script's own folder

ROOT = Path(__file__).resolve().parents[1]


LINE_TABLE = " -debug-info-kind=line-tables-only -dwarf-version=4"
"""Clang (cc1) options for a line table in the CPU object files (Warp passes its CPU flags to cc1, where -g is
unknown)."""


def child(packing_name, precision, steps, addresses, line_cache=None):
    """Run ``steps`` steps of the packing after the benchmark's warm-up; write the kernels' load addresses and
    object files to ``addresses`` first. ``line_cache``: compile into this kernel cache with line information."""
    sys.path[:0] = [str(ROOT), str(ROOT / "tools")]
    import warp as wp

    wp.config.quiet = True
    if line_cache:
        wp.config.lineinfo = True
        wp.config.cpu_compiler_flags = (wp.config.cpu_compiler_flags or "") + LINE_TABLE
        wp.config.kernel_cache_dir = line_cache
    import bench_cpu_lammps as bench
    from warpgran.contact import make_contact_force_kernel
    from warpgran.integrate import make_step_kernel

    sim = bench.warpgran_sim(packing_name, bench.packing_named(packing_name), precision)
    device = sim.model.device
    kernels = {"contact_force": make_contact_force_kernel(sim.model.features),
               "step": make_step_kernel(sim.model.features)}
    out = {}
    for tag, kernel in kernels.items():
        module_exec = next(e for key, e in kernel.module.execs.items() if key[0] == device.context)
        hooks = module_exec.get_kernel_hooks(kernel)
        objects = sorted(Path(wp.config.kernel_cache_dir).glob(f"wp_{kernel.module.name}*/*.o"),
                         key=lambda p: p.stat().st_mtime)
        out[tag] = {"address": ctypes.cast(hooks.forward, ctypes.c_void_p).value,
                    "objects": [str(p) for p in objects]}
    Path(addresses).write_text(json.dumps(out))
    sim.run(steps)
    wp.synchronize_device(device)


def disassembly(obj):
    """({offset: instruction text}, start offset, {offset: (source file, line)}) of the object file's
    ``*_cpu_forward`` function; the last is empty without a line table."""
    text = subprocess.run(["objdump", "-d", "-l", "--inlines", "--no-show-raw-insn", obj], capture_output=True,
                          text=True, check=True).stdout
    # before an instruction whose location changed, objdump prints its inline chain innermost first ("file:line",
    # then "inlined by file:line (function)" lines); an instruction takes the chain's innermost Python frame
    lines, start, inside, source, where, fresh = {}, None, False, {}, None, True
    for line in text.splitlines():
        loc = re.match(r"^(?:inlined by )?(/\S+?):(\d+)", line)
        if loc:
            if fresh and loc.group(1).endswith(".py"):
                where, fresh = (loc.group(1), int(loc.group(2))), False
            continue
        head = re.match(r"^([0-9a-f]+) <(.*)>:", line)
        if head:
            inside = head.group(2).endswith("_cpu_forward")
            if inside:
                start = int(head.group(1), 16)
            continue
        ins = re.match(r"^\s+([0-9a-f]+):\s+(.*)", line)
        if ins and inside:
            lines[int(ins.group(1), 16)] = ins.group(2)
            if where is not None:
                source[int(ins.group(1), 16)] = where
            fresh = True
    return lines, start, source


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--packing", default="pile", choices=["pile", "hopper"])
    ap.add_argument("--precision", default="float64", choices=["float64", "float32"])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--frequency", type=int, default=4000, help="samples per second (default 4000)")
    ap.add_argument("--top", type=int, default=25, help="hottest instructions to print per kernel")
    ap.add_argument("--lines", action="store_true", help="also the hottest Python lines (kernels compiled with a "
                    "line table into a temporary cache: about 15 s more)")
    ap.add_argument("--listing", help="write the annotated disassembly of both kernels to this file")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--line-cache", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.packing, args.precision, args.steps, args.child, args.line_cache)
        return
    require_at_least(args, "profile_cpu", ("steps",))
    for tool in ("perf", "objdump"):
        if shutil.which(tool) is None:
            sys.exit(f"profile_cpu: no {tool} on PATH")

    with tempfile.TemporaryDirectory(prefix="warpgran-profile-") as tmp:
        data, addresses = Path(tmp, "perf.data"), Path(tmp, "kernels.json")
        cmd = ["perf", "record", "-q", "-e", "cpu-clock", "-F", str(args.frequency), "-o", str(data), "--",
               sys.executable, str(Path(__file__).resolve()), "--packing", args.packing, "--precision",
               args.precision, "--steps", str(args.steps), "--child", str(addresses)]
        if args.lines:
            cmd += ["--line-cache", str(Path(tmp, "kernels"))]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            sys.exit(f"profile_cpu: the profiled run failed:\n{proc.stderr[-2000:]}")
        ips = [int(w, 16) for w in subprocess.run(["perf", "script", "-i", str(data), "-F", "ip"],
                                                  capture_output=True, text=True, check=True).stdout.split()]
        kernels = json.loads(addresses.read_text())
        report(args, ips, kernels)


def report(args, ips, kernels):
    """Print each kernel's samples by instruction (and by source line with ``--lines``); write the listing."""
    print(f"{args.packing}, {args.precision}, {args.steps} steps: {len(ips)} samples in the whole run "
          "(start-up and warm-up included)")
    listing = []
    for tag, info in kernels.items():
        # the kernel's object file: of those in its cache folder (one per CPU feature set it was compiled for),
        # the one on whose instruction boundaries the samples fall
        best = None
        for obj in info["objects"]:
            lines, start, source = disassembly(obj)
            base = info["address"] - start
            end = max(lines) + 16
            hist = collections.Counter(ip - base for ip in ips if 0 <= ip - base < end)
            fit = sum(c if off in lines else -c for off, c in hist.items())
            if best is None or fit > best[0]:
                best = (fit, obj, lines, hist, source)
        _, obj, lines, hist, source = best
        n = sum(hist.values())
        print(f"\n== {tag} kernel: {n} samples, {100 * n / max(len(ips), 1):.1f} % of the run")
        for off, count in sorted(hist.items(), key=lambda kv: -kv[1])[:args.top]:
            print(f"{count:6d} {100 * count / max(n, 1):5.1f} %  {off:6x}: {lines.get(off, '?')}")
        if args.lines:
            by_line = collections.Counter()
            for off, count in hist.items():
                by_line[source.get(off, ("?", 0))] += count
            print(f"-- by source line ({'no line table found' if not source else 'Python lines of warpgran'})")
            for (path, number), count in by_line.most_common(args.top):
                text = Path(path).read_text().splitlines()[number - 1].strip() if Path(path).exists() else ""
                print(f"{count:6d} {100 * count / max(n, 1):5.1f} %  {Path(path).name}:{number}: {text[:80]}")
        listing.append(f"== {tag} kernel ({obj})")
        listing += [f"{hist.get(off, 0):6d} {off:6x}: {ins}"
                    + (f"    [{Path(source[off][0]).name}:{source[off][1]}]" if off in source else "")
                    for off, ins in sorted(lines.items())]
    if args.listing:
        Path(args.listing).write_text("\n".join(listing) + "\n")
        print(f"\nwrote {args.listing}")


if __name__ == "__main__":
    main()
