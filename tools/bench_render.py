"""Time to render one 1600-grain hopper frame offscreen (warpgran.render.snapshot), median of repeats.

Uses the settled paper packing of tools/data (1600 grains, W = 20, inclined walls and lid of wall particles).
Writes docs/benchmarks/render.json (device, backend, size, grains, seconds per frame for each style, date) and
prints a table.

    python tools/bench_render.py [--size 1920x1080] [--repeats 5]
"""

import argparse
import datetime
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

from warpgran import hopper as hp
from warpgran.io import write_whole
from warpgran.render import Frame, offscreen_backend, snapshot
from packing import load_packing  # tools/, the script's own folder

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks" / "render.json"))
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    pack = load_packing()
    geom = pack.geometry
    walls = np.concatenate([hp.inclined_wall_particles(geom), hp.lid_wall_particles(geom)])
    rng = np.random.default_rng(0)
    frame = Frame(x=pack.x, radius=pack.radius, v=rng.normal(scale=0.1, size=(len(pack.radius), 2)),
                  walls=walls, wall_radius=np.full(len(walls), geom.wall_radius), width=geom.width,
                  outlet=geom.outlet_edges)
    backend = offscreen_backend()
    styles = {"species": dict(color_by="species"), "speed + colour bar": dict(color_by="speed"),
              "species + force chains": dict(color_by="species", force_chains=True)}
    snapshot(frame, size=(64, 64))  # warm-up: the OpenGL context
    rows = []
    for name, opts in styles.items():
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            snapshot(frame, ROOT / "docs" / "benchmarks" / "_render_tmp.png", size=size, **opts)
            times.append(time.perf_counter() - t0)
        rows.append({"style": name, "seconds_median": statistics.median(times), "seconds_all": times})
    (ROOT / "docs" / "benchmarks" / "_render_tmp.png").unlink()
    rec = {"device": f"CPU ({platform.processor() or platform.machine()}), VTK {backend}", "size": list(size),
           "grains": int(len(pack.radius)), "wall_particles": int(len(walls)), "repeats": args.repeats,
           "styles": rows, "date": datetime.date.today().isoformat(),
           "what": "snapshot() to a PNG file: build the meshes, render offscreen, read back, write"}
    write_whole(args.out, json.dumps(rec, indent=1))
    print(f"{rec['grains']} grains at {size[0]}x{size[1]} ({backend}):")
    for r in rows:
        print(f"  {r['style']:24s} {r['seconds_median']:.3f} s per frame (median of {args.repeats})")


if __name__ == "__main__":
    main()
