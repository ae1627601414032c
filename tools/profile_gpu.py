"""Where the step's time goes on a GPU, and which resource binds it (the engine benchmark's scene).

For each precision, on R worlds of tools/bench_engine.py's scene (the settled paper hopper, every feature on),
in one run on one device:

1. **The kernel as loaded**: the step kernel's registers and local memory per thread
   (``wp.get_cuda_kernel_properties``), and what fits on an SM by registers: on sm_90 an SM holds 65536
   registers, 64 warps and 32 blocks, a warp's registers are allocated in units of 256 (the CUDA occupancy
   calculator's rule), so ``warps = min(64, (65536 // (ceil(32 regs / 256) 256)) // wpb * wpb, 32 wpb)`` with
   wpb warps per block; occupancy = warps / 64.
2. **Each kernel's GPU time per launch** over eager steps (``wp.timing_begin``: CUDA events around every
   launch, so the host's gaps between launches are not counted): the step kernel apart from the wall-motion
   table, the rebuild check and, timed on its own after a forced rebuild of every world, the rebuild's kernels.
3. **Achieved bandwidth** of the step kernel under bench_engine's traffic model (bytes per grain-step x grains /
   kernel time; a lower bound on its real DRAM traffic, since it counts every neighbour read as a cache hit),
   as a fraction of the device-to-device copy bandwidth measured in the same run.
4. **The occupancy scan**: the step kernel's time under each launch variant (block size, register cap). If its
   time follows the resident warps while the achieved bandwidth stays well under the copy rate, memory
   latency binds (too few loads in flight); if the time stays as warps rise, with bandwidth near the copy
   rate, bandwidth binds; spills that grow with a lower cap show where registers start to cost traffic.
5. **The locality probe**: the same packing with its grains shuffled within each world (the same physics, a
   different memory order), timed beside the original. The ratio says what the partner gathers' memory order
   is worth; with it, the partner cache lines a block of 128 grains touches in either order (computed on the
   host). The paper's grains are made sorted by height (``warpgran.hopper``), close to a cell order already.
6. At **R = 1** (``--one-world``): one step inside the captured graph (the rebuild check's conditional node
   included), the same steps captured without that node (``bench_engine.step_only_graph_rate``, not a valid
   simulation), and the step kernel's own GPU time: the one-world cost split into the kernel, the graph's
   launches and the conditional node.
7. **Nsight Compute** (``--ncu``, where ``ncu`` is on PATH): a child process of this script runs eager steps
   under ``ncu`` for one step-kernel launch (speed of light, occupancy, warp stall reasons, memory workload); its
   report goes beside the JSON. A machine that denies the performance counters says so in the record.

On the CPU (tests/test_gpu_tools.py) the same code runs with each eager step's host time in place of the CUDA
events and without kernel properties; its figures are not the GPU's and say so (``"device"``).

    python tools/profile_gpu.py --device cuda --worlds 1000 --precision float32 float64 mixed --one-world
    python tools/profile_gpu.py --device cuda --worlds 1000 --precision mixed --ncu --out $OUT/gpu_profile.json

Appends one record per precision to --out (default docs/benchmarks/gpu_profile.json) as each is measured, and
prints a table last.
"""

import argparse
import dataclasses
import datetime
import math
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT))
import bench_engine as be  # noqa: E402
from arguments import require_at_least  # noqa: E402
from packing import load_packing  # noqa: E402
from records import append_records, read_records  # noqa: E402

import warpgran as wg  # noqa: E402
from warpgran.integrate import make_step_kernel  # noqa: E402
from warpgran.precision import PRECISIONS  # noqa: E402

SM_REGISTERS, SM_WARPS, SM_BLOCKS, WARP_ALLOCATION = 65536, 64, 32, 256  # sm_90 (CUDA occupancy calculator)
# the launch variants of the occupancy scan: (block size, register cap; 0 = none), per precision, chosen around
# the registers of tools/kernel_registers.py (float32 72, float64 122, mixed 79 uncapped)
VARIANTS = {"float32": [(128, 0), (128, 64), (256, 0)], "float64": [(128, 0), (128, 96), (128, 80)],
            "mixed": [(128, 0), (128, 80), (128, 64)]}


def resident_warps(registers: int, block_dim: int) -> int:
    """Warps of one kernel resident on an sm_90 SM, limited by registers, warps and blocks (module docstring)."""
    per_warp = math.ceil(32 * max(registers, 1) / WARP_ALLOCATION) * WARP_ALLOCATION
    wpb = math.ceil(block_dim / 32)
    blocks = min(SM_BLOCKS, (SM_REGISTERS // per_warp) // wpb, SM_WARPS // wpb)
    return blocks * wpb


def partner_lines(packing, block_dim=128, line_bytes=128, position_bytes=16) -> float:
    """Mean number of distinct cache lines of partner positions that one block of ``block_dim`` consecutive
    grains reads (partners within the bench's cut-off, radius_i + radius_j + skin 0.2; float64 positions)."""
    x, r = packing.x, packing.radius
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1)
    near = (d < r[:, None] + r[None, :] + 0.2) & ~np.eye(len(r), dtype=bool)
    i, j = np.nonzero(near)
    per_line = line_bytes // position_bytes
    blocks = [np.unique(j[(i >= b) & (i < b + block_dim)] // per_line).size for b in range(0, len(r), block_dim)]
    return float(np.mean(blocks))


def shuffled(packing, seed=0):
    """The packing with its grains in a random order (the same grains; only their memory order changes)."""
    order = np.random.default_rng(seed).permutation(len(packing.radius))
    return dataclasses.replace(packing, x=packing.x[order], radius=packing.radius[order])


def kernel_name(raw: str) -> str:
    """A timing record's kernel name without Warp's decorations: ``forward kernel
    make_step_kernel__locals__step_kernel_06bdf6d6`` -> ``step_kernel`` (a unique module's kernel carries its
    hash, a kernel made in a function its maker's name)."""
    name = raw.removeprefix("forward kernel ")
    base, _, tail = name.rpartition("_")
    if base and len(tail) >= 7 and all(c in "0123456789abcdef" for c in tail):
        name = base
    return name.rpartition("__locals__")[2]


def kernel_times(sim, steps, rebuild=False):
    """Mean GPU milliseconds per launch of each kernel over ``steps`` eager steps (CUDA events), keyed by
    :func:`kernel_name`, most time first; on the CPU the mean host time of a whole step under ``"step (host)"``.
    ``rebuild``: a forced rebuild of every world instead of the steps, in total milliseconds per kernel."""
    dev = sim.model.device
    if not dev.is_cuda:
        t0 = time.perf_counter()
        if rebuild:
            sim.request_rebuild()
        else:
            sim.run(steps)
        wp.synchronize_device(dev)
        return {("rebuild (host)" if rebuild else "step (host)"): 1e3 * (time.perf_counter() - t0) / max(steps, 1)}
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMSET)
    if rebuild:
        sim.request_rebuild()
    else:
        sim.run(steps)
    total, count = {}, {}
    for r in wp.timing_end():
        name = kernel_name(r.name)
        total[name] = total.get(name, 0.0) + r.elapsed
        count[name] = count.get(name, 0) + 1
    order = sorted(total, key=lambda k: -total[k])
    if rebuild:
        return {"rebuild, all kernels": sum(total.values()), **{k: total[k] for k in order}}
    return {k: total[k] / count[k] for k in order}


def step_kernel_ms(times):
    """The step kernel's time in ``kernel_times``' answer; NaN, said on stderr, if no kernel of that name was
    timed (the other kernels' times are still recorded)."""
    found = [v for k, v in times.items() if k.endswith("step_kernel") or k == "step (host)"]
    if not found:
        print(f"profile_gpu: no step kernel among the timed kernels {sorted(times)}", file=sys.stderr)
        return float("nan")
    return found[0]


def kernel_properties(model, block_dim, max_registers):
    """Registers and local memory of the loaded step kernel (CUDA), with the warps that fit on an SM."""
    if not model.device.is_cuda:
        return {}
    kernel = make_step_kernel(model.features, max_registers or None)
    try:
        props = wp.get_cuda_kernel_properties(kernel, model.device, block_dim)
    except RuntimeError as e:  # a diagnostic: the timings still count without it
        return {"properties_error": str(e)}
    warps = resident_warps(props["register_count"], block_dim)
    return {"registers": props["register_count"], "local_bytes_per_thread": props["local_memory_size"],
            "resident_warps_per_sm": warps, "occupancy": warps / SM_WARPS}


def profile_variant(model, block_dim, max_registers, steps, contacts):
    """The step kernel of ``model`` (a bench_engine scene) under one launch variant: its kernel times over
    ``steps`` eager steps after a warm-up, properties, rate and achieved model bandwidth; and the simulator."""
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100, block_dim=block_dim,
                       max_registers=max_registers, graph=False)
    sim.run(201)  # compile, first rebuild, warm-up
    times = kernel_times(sim, steps)
    rec = {"block_dim": block_dim, "max_registers": max_registers or None, "kernel_ms": times,
           "step_kernel_ms": step_kernel_ms(times), **kernel_properties(model, block_dim, max_registers)}
    per, slots = be.traffic_model(sim, contacts)
    rec["bytes_per_grain_step"], rec["mean_neighbor_slots"] = per, slots
    rec["grain_steps_per_s_kernel"] = model.grain_count / (rec["step_kernel_ms"] * 1e-3)
    rec["achieved_GBps_model"] = per * rec["grain_steps_per_s_kernel"] / 1e9
    return rec, sim


def one_world(packing, device, precision, block_dim, max_registers, steps=2000, repeats=3):
    """Seconds per step of one world inside the captured graph, beside its step kernel's own GPU time."""
    model = be.build(packing, 1, device, precision)
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100, block_dim=block_dim,
                       max_registers=max_registers)
    sim.run(201)
    med, _ = be.time_run(sim, steps, repeats)
    # the same step kernels captured without the rebuild check's conditional node (not a valid simulation)
    no_check_us = 1e6 * model.grain_count / be.step_only_graph_rate(sim, steps=steps, repeats=repeats)
    eager = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100, block_dim=block_dim,
                         max_registers=max_registers, graph=False)
    eager.run(201)
    times = kernel_times(eager, 200)
    graph_us = 1e6 * med / steps
    kernel_us = 1e3 * step_kernel_ms(times)
    return {"graph_step_us": graph_us, "graph_step_without_check_us": no_check_us, "step_kernel_us": kernel_us,
            "kernel_share_of_graph_step": kernel_us / graph_us, "kernel_us": {k: 1e3 * v for k, v in times.items()}}


def run_ncu(args, precision, block_dim, max_registers, out_dir):
    """One step-kernel launch, of the launch variant given, under Nsight Compute; returns (report path or None,
    note)."""
    ncu = shutil.which("ncu")
    if ncu is None:
        return None, "ncu is not on PATH"
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")  # a new file each run: an earlier report is kept
    report = out_dir / f"ncu_{precision}_R{args.worlds}_{stamp}.txt"
    cmd = [ncu, "--kernel-name", "regex:step_kernel", "--launch-skip", "50", "--launch-count", "1",
           "--section", "SpeedOfLight", "--section", "Occupancy", "--section", "LaunchStats",
           "--section", "WarpStateStats", "--section", "MemoryWorkloadAnalysis", "--section", "SchedulerStats",
           sys.executable, __file__, "--child", "--device", args.device, "--worlds", str(args.worlds),
           "--precision", precision, "--block-dim", str(block_dim), "--max-registers", str(max_registers)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=240)
    except subprocess.TimeoutExpired as e:
        # the captured output of a stopped child is bytes whatever text= said
        report.write_text("".join(p if isinstance(p, str) else p.decode(errors="replace") for p in (e.stdout, e.stderr)
                                  if p))
        return str(report), "ncu ran past 240 s and was stopped"
    text = proc.stdout + proc.stderr
    report.write_text(text)
    denied = "ERR_NVGPUCTRPERM" in text or "permission" in text.lower()
    note = ("the performance counters are denied on this machine" if denied
            else f"ncu exit {proc.returncode}")
    return str(report), note


def child(args):
    """The process ncu watches: 200 eager steps of the first precision under the launch variant given
    (``--child``)."""
    model = be.build(load_packing(be.PACKING), args.worlds, args.device, args.precision[0])
    sim = wg.Simulator(model, dt=1e-4, skin=0.2, neighbor_capacity=32, graph_steps=100, graph=False,
                       block_dim=args.block_dim, max_registers=args.max_registers)
    sim.run(200)
    wp.synchronize_device(model.device)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--worlds", type=int, default=1000)
    ap.add_argument("--precision", nargs="+", default=list(PRECISIONS), choices=PRECISIONS)
    ap.add_argument("--steps", type=int, default=100, help="eager steps timed per variant")
    ap.add_argument("--variants", choices=["scan", "first"], default="scan",
                    help="scan: every launch variant of the precision; first: the first only")
    ap.add_argument("--one-world", action="store_true", help="also split one world's step into kernel and graph")
    ap.add_argument("--ncu", action="store_true", help="also run Nsight Compute on one step-kernel launch")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--block-dim", type=int, default=128, help=argparse.SUPPRESS)  # the child's launch variant
    ap.add_argument("--max-registers", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "gpu_profile.json"))
    args = ap.parse_args()
    require_at_least(args, "profile_gpu", ("worlds", "steps"))
    read_records(args.out)  # a bad --out refused now, not after the first precision is measured
    wp.config.quiet = True
    wp.init()
    try:
        dev = wp.get_device(args.device)
    except (ValueError, RuntimeError) as e:
        sys.exit(f"profile_gpu: --device {args.device}: {e}")
    if args.child:
        return child(args)
    packing = load_packing(be.PACKING)
    name = dev.name if dev.is_cuda else f"CPU ({platform.processor() or platform.machine()}, 1 thread)"
    bw = be.copy_bandwidth(args.device) if dev.is_cuda else be.copy_bandwidth(args.device, nbytes=1 << 26, repeats=3)
    contacts = float(np.load(be.CPU_REFERENCE)["contacts_per_grain"])
    lines = {"paper order": partner_lines(packing), "shuffled": partner_lines(shuffled(packing))}
    print(f"{name}: copy bandwidth {bw:.0f} GB/s; partner cache lines per block of 128 grains: "
          f"{lines['paper order']:.1f} in the paper's order, {lines['shuffled']:.1f} shuffled", flush=True)
    rows = []
    for prec in args.precision:
        variants = VARIANTS[prec] if args.variants == "scan" else VARIANTS[prec][:1]
        rec = {"device": name, "precision": prec, "worlds": args.worlds, "grains_per_world": len(packing.radius),
               "copy_bandwidth_GBps": bw, "partner_lines_per_block": lines, "eager_steps": args.steps,
               "date": datetime.date.today().isoformat(), "variants": []}
        model = be.build(packing, args.worlds, args.device, prec)  # one build for every variant (~10 s at R = 1000)
        for bd, cap in variants:
            v, _ = profile_variant(model, bd, cap, args.steps, contacts)
            v["fraction_of_copy_bandwidth"] = v["achieved_GBps_model"] / bw
            rec["variants"].append(v)
            print(f"{prec:8s} R={args.worlds} block={bd} cap={cap or '-':>3} regs={v.get('registers', '-')} "
                  f"local={v.get('local_bytes_per_thread', '-')} B warps/SM={v.get('resident_warps_per_sm', '-')} "
                  f"step kernel {v['step_kernel_ms']:.3f} ms = {v['grain_steps_per_s_kernel']:.3e} grain-steps/s, "
                  f"{v['achieved_GBps_model']:.0f} GB/s model ({v['fraction_of_copy_bandwidth']:.2f} of copy)",
                  flush=True)
        best = min(rec["variants"], key=lambda v: v["step_kernel_ms"])
        bd, cap = best["block_dim"], best["max_registers"] or 0
        del model
        shuf, sim = profile_variant(be.build(shuffled(packing), args.worlds, args.device, prec), bd, cap, args.steps,
                                    contacts)
        rec["shuffled"] = {"step_kernel_ms": shuf["step_kernel_ms"],
                           "ratio_to_paper_order": shuf["step_kernel_ms"] / best["step_kernel_ms"]}
        rec["rebuild_ms"] = kernel_times(sim, 0, rebuild=True)
        print(f"{prec:8s} shuffled grains: step kernel x{rec['shuffled']['ratio_to_paper_order']:.2f}; "
              f"a rebuild of every world {next(iter(rec['rebuild_ms'].values())):.3f} ms", flush=True)
        if args.one_world:
            rec["one_world"] = one_world(packing, args.device, prec, bd, cap)
            ow = rec["one_world"]
            print(f"{prec:8s} R=1: {ow['graph_step_us']:.1f} us per step in the graph, "
                  f"{ow['graph_step_without_check_us']:.1f} us without the rebuild check's node, step kernel "
                  f"{ow['step_kernel_us']:.1f} us ({ow['kernel_share_of_graph_step']:.2f})", flush=True)
        if args.ncu:
            rec["ncu_report"], rec["ncu_note"] = run_ncu(args, prec, bd, cap, Path(args.out).resolve().parent)
            print(f"{prec:8s} ncu: {rec['ncu_note']} ({rec['ncu_report']})", flush=True)
        append_records(args.out, rec)  # each as it comes: a lease taken back keeps what was measured
        rows.append(rec)
    print("\nprecision  block  cap  regs  warps/SM  step kernel ms  grain-steps/s  of copy bw  shuffled x")
    for rec in rows:
        for v in rec["variants"]:
            print(f"{rec['precision']:9s} {v['block_dim']:6d} {v['max_registers'] or '-':>4} "
                  f"{v.get('registers', '-'):>5} {v.get('resident_warps_per_sm', '-'):>9} {v['step_kernel_ms']:15.3f} "
                  f"{v['grain_steps_per_s_kernel']:14.3e} {v['fraction_of_copy_bandwidth']:11.2f} "
                  f"{rec['shuffled']['ratio_to_paper_order']:10.2f}")


if __name__ == "__main__":
    main()
