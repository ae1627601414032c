"""Registers and spills of the CUDA step kernel per precision and register cap, without a GPU.

The fused step kernel of the benchmark scene (tools/bench_engine.py: every feature of the paper scene, the
CUDA layout: full neighbour list, slot-major) is compiled ahead of time by Warp (NVRTC) to PTX for sm_90, and
ptxas reports its registers per thread and spill bytes; on an H100 the registers decide how many blocks fit on
an SM (65536 registers each), which is what limits this latency-bound kernel (docs/performance.md). The PTX's
version line is lowered to the one the local ptxas names when NVRTC is newer. The force evaluation alone, as a
kernel of its own (``warpgran.contact``'s, full list), is compiled beside it: the registers that splitting the
step into a force and an integration kernel would leave the heavier half.

Writes docs/benchmarks/kernel_registers.json (one record per precision and cap, and one per precision for the
forces alone) and prints a table.

    python tools/kernel_registers.py [--caps 0 96 80 72 64] [--ptxas ptxas]
"""

import argparse
import dataclasses
import datetime
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import warp as wp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import bench_engine as be  # noqa: E402
from packing import load_packing  # noqa: E402

from warpgran.contact import make_contact_force_kernel  # noqa: E402
from warpgran.integrate import make_step_kernel  # noqa: E402
from warpgran.io import write_whole  # noqa: E402

SM_REGISTERS = 65536  # per SM on sm_90
ALLOCATION_UNIT = 8  # registers are allocated per thread in multiples of 8


def ptxas_version(ptxas):
    out = subprocess.run([ptxas, "--version"], capture_output=True, text=True).stdout
    m = re.search(r"release (\d+)\.(\d+)", out)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _ptxas(ptx_text, ptxas, arch):
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "k.ptx")
        src.write_text(ptx_text.replace("\0", ""))  # NVRTC's PTX ends in a NUL
        out = subprocess.run([ptxas, "--gpu-name", f"sm_{arch}", "-v", str(src), "-o", str(Path(tmp, "k.cubin"))],
                             capture_output=True, text=True)
    return out.returncode, out.stdout + out.stderr


def resource_usage(ptx_text, ptxas, arch):
    """(registers, spill store bytes, spill load bytes) that ptxas reports for the kernel in ``ptx_text``. A
    ptxas older than NVRTC refuses the PTX's ``.version`` and names the one it supports: the PTX is given that
    version and assembled again."""
    code, text = _ptxas(ptx_text, ptxas, arch)
    older = re.search(r"Unsupported \.version \S+; current version is '([\d.]+)'", text)
    if code != 0 and older:
        ptx_text = re.sub(r"^\.version \S+", f".version {older.group(1)}", ptx_text, count=1, flags=re.M)
        code, text = _ptxas(ptx_text, ptxas, arch)
    if code != 0:
        raise RuntimeError(text)
    regs = int(re.search(r"Used (\d+) registers", text).group(1))
    stores = int(re.search(r"(\d+) bytes spill stores", text).group(1))
    loads = int(re.search(r"(\d+) bytes spill loads", text).group(1))
    return regs, stores, loads


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--precisions", nargs="+", default=["float32", "float64", "mixed"])
    ap.add_argument("--caps", type=int, nargs="+", default=[0, 96, 80, 72, 64], help="0: no cap")
    ap.add_argument("--block-dim", type=int, default=128)
    ap.add_argument("--arch", type=int, default=90)
    ap.add_argument("--ptxas", default=shutil.which("ptxas") or "ptxas")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "kernel_registers.json"))
    args = ap.parse_args()
    wp.config.quiet = True
    packing = load_packing(be.PACKING)
    records = []
    for prec in args.precisions:
        model = be.build(packing, 1, "cpu", prec, pair_list="full")
        features = dataclasses.replace(model.features, slot_major=True)  # the CUDA layout
        # the fused step under each cap, then (uncapped) the force evaluation alone as a kernel of its own: what
        # splitting the step into a force and an integration kernel would leave the heavier half
        for kind, cap in [("fused step", c) for c in args.caps] + [("forces only", 0)]:
            kernel = (make_step_kernel(features, cap or None) if kind == "fused step"
                      else make_contact_force_kernel(features))
            with tempfile.TemporaryDirectory() as tmp:
                wp.compile_aot_module(kernel.module, arch=args.arch, use_ptx=True, module_dir=tmp)
                ptx = next(Path(tmp).glob("*.ptx")).read_text()
            regs, stores, loads = resource_usage(ptx, args.ptxas, args.arch)
            per_thread = -(-regs // ALLOCATION_UNIT) * ALLOCATION_UNIT
            blocks = SM_REGISTERS // (per_thread * args.block_dim)
            records.append({"kernel": kind, "precision": prec, "max_registers": cap or None, "registers": regs,
                            "spill_store_bytes": stores, "spill_load_bytes": loads, "block_dim": args.block_dim,
                            "blocks_per_sm_by_registers": blocks,
                            "threads_per_sm_by_registers": blocks * args.block_dim})
            print(f"{prec:8s} {kind:11s} cap {cap or '-':>3}: {regs:4d} registers, spills {stores:4d} B stored / "
                  f"{loads:4d} B loaded, {blocks} blocks of {args.block_dim} per SM", flush=True)
    out = {"what": "fused CUDA step kernel of tools/bench_engine.py's scene (full list, slot-major) under each "
                   "register cap, and its force evaluation alone as a kernel (forces only, uncapped), "
                   "Warp NVRTC PTX -> ptxas -v",
           "warp_version": wp.config.version, "ptxas": ".".join(map(str, ptxas_version(args.ptxas) or ())),
           "arch": f"sm_{args.arch}", "date": datetime.date.today().isoformat(), "records": records}
    write_whole(args.out, json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
