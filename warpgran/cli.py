"""Command line: ``warpgran run`` (the clog-unclog protocol of a scene; the README's main job), ``warpgran
sweep`` (the same over Gamma x L), ``warpgran analyze`` (the paper's figures and numbers from a results file)
and ``warpgran settle`` (a batched fill and settle of small hoppers).

Run ``warpgran --help`` or ``warpgran run --help``.
"""

import argparse
import math
import sys
import time

import numpy as np

__all__ = ["main"]

PRECISIONS = ("float32", "float64", "mixed")
"""The values of :class:`warpgran.model.Precision`, spelled out so that ``--help`` does not import warp."""


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be an integer >= 1")
    return value


def _positive_float(text):
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{value}: must be a finite number > 0")
    return value


def _parser():
    ap = argparse.ArgumentParser(prog="warpgran", description="Batched quasi-2D granular dynamics on NVIDIA Warp.")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser(
        "settle", help="fill hoppers with random grains and let them settle (outlet closed)",
        description="Fill WORLDS hoppers (one seed each) with bidisperse grains on a loose lattice, let them "
                    "settle under gravity with the outlet closed until the kinetic energy per grain is below "
                    "--ke-per-grain (or --max-time), and write the result to an HDF5 file.")
    s.add_argument("--worlds", type=_positive_int, default=4, help="number of hopper replicas (default 4)")
    s.add_argument("--grains", type=_positive_int, default=200, help="grains per hopper (default 200)")
    s.add_argument("--width", type=_positive_float, default=12.0, help="hopper width W in d1 (default 12)")
    s.add_argument("--outlet", type=_positive_float, default=4.2, help="outlet width L in d1 (default 4.2)")
    s.add_argument("--seed", type=int, default=0, help="seed of world 0; world k uses seed + k")
    s.add_argument("--device", default="cpu", help="Warp device: cpu or cuda[:N] (default cpu)")
    s.add_argument("--precision", choices=PRECISIONS, default="float32",
                   help="real type: float32, float64, or mixed (float64 positions, float32 the rest; default float32)")
    s.add_argument("--dt", type=_positive_float, default=1e-4, help="time step in sqrt(d1/g) (default 1e-4)")
    s.add_argument("--ke-per-grain", type=_positive_float, default=1e-4,
                   help="stop when every world's kinetic energy per grain is below this (default 1e-4)")
    s.add_argument("--max-time", type=_positive_float, default=40.0, help="time limit in sqrt(d1/g) (default 40)")
    s.add_argument("--out", default="settle.h5", help="HDF5 output file (default settle.h5)")
    for name in ("run", "sweep"):
        sweep = name == "sweep"
        r = sub.add_parser(
            name,
            help=("the protocol over Gamma x outlet width L, one clogged-state pool per L" if sweep else
                  "the clog-unclog protocol for a batch of replicas of a scene"),
            description=(
                "Make a pool of REPLICAS clogged states of SCENE (fill seeds --seed, --seed + 1, ...; rejected "
                "clogs are skipped and listed), then vibrate every state at every --gamma until it unclogs or "
                "the scene's t_max_periods passes (censored), --slots worlds at a time: a finished slot takes "
                "the next replica, so the batch stays full. The pool, every finished replica and, with "
                "--record-angles, the arch angles once per period are appended to --out as they come "
                "(schema: docs/results.md), so a killed run keeps what finished. Progress (replicas done, "
                "censored, rate, ETA) on stderr."
                + (" sweep repeats this for each --outlet L (a pool per L, reused for every Gamma)." if sweep else
                   " With --pool, the clogged states come from an earlier results file instead.")))
        r.add_argument("scene", help="scene file (scenes/*.toml)")
        r.add_argument("--device", default="cpu", help="Warp device: cpu or cuda[:N] (default cpu)")
        size = r.add_mutually_exclusive_group()
        size.add_argument("--replicas", type=_positive_int, default=None,
                          help="accepted clogged states in the pool, each vibrated at every Gamma (default 4)")
        size.add_argument("--fill-seeds", type=_positive_int, default=None,
                          help="instead of --replicas: fill exactly this many hoppers (seeds --seed ...) and keep "
                               "every accepted clog (the paper's way; with --fill-seeds <= --slots the pool is one "
                               "batch)")
        r.add_argument("--gamma", type=_positive_float, nargs="+", help="vibration strengths (default: the scene's)")
        if sweep:
            r.add_argument("--outlet", type=_positive_float, nargs="+",
                           help="outlet widths L in d1 (default: the scene's)")
        else:
            r.add_argument("--pool", help="take the clogged states from this results file (its pool group)")
        r.add_argument("--seed", type=int, default=1, help="fill seed of the first pool state (default 1)")
        r.add_argument("--slots", type=_positive_int, default=64,
                       help="worlds per batch, for the pool and for the vibration (default 64)")
        r.add_argument("--record-angles", action="store_true",
                       help="record the arch's opening angles once per vibration period (for TAMSD)")
        r.add_argument("--check-steps", type=_positive_int, default=1000,
                       help="steps between the host's looks at the worlds while making the pool (default 1000); "
                            "the vibration is looked at once per period")
        r.add_argument("--t-max", type=_positive_float, help="censoring time in periods (default: the scene's)")
        r.add_argument("--precision", choices=PRECISIONS,
                       help="real type of the run (default: the scene's numerics.precision; the one used is stored "
                            "in the results file's precision attribute)")
        r.add_argument("--out", default="results.h5", help="HDF5 results file (default results.h5)")
        r.add_argument("--time-limit", type=float, default=None,
                       help="stop cleanly after this many seconds (between pool batches, or at a vibration check, "
                            "saving the running replicas); --resume continues")
        r.add_argument("--resume", action="store_true",
                       help="continue --out if it exists (same scene): keep its pool and finished replicas, make "
                            "the missing states and run the missing replicas")
    c = sub.add_parser(
        "check", help="validate a scene and estimate its critical time step",
        description="Load and validate SCENE, estimate the critical time step of its contacts (warpgran.guards: "
                    "the stiffest linearised Hertz contact at the largest impact speed the scene can produce), and "
                    "print it beside the scene's dt with the margin and the steps per contact. Exit status 1 "
                    "when dt is within a factor --margin of the estimate (unsafe), 2 for an invalid scene.")
    c.add_argument("scene", help="scene file (scenes/*.toml)")
    c.add_argument("--margin", type=_positive_float, default=2.0,
                   help="required factor between the critical step and dt (default 2)")
    v = sub.add_parser(
        "render", help="offscreen snapshots, a time-lapse GIF and ParaView files of a replica",
        description="Draw replica --replica of RESULTS.h5 (its row in the replicas group): its clogged state at "
                    "the start of vibration, or at the --frame times (periods; several frames go side by side), "
                    "into --out (PNG), and with --gif a time-lapse of --frames frames from the start of "
                    "vibration to its collapse (or censoring). Frames after the start are recomputed from the "
                    "replica's clogged state in the file's pool (bitwise the original run on the same kind of "
                    "device and precision). --vtp DIR also writes the frames as .vtp files and a .pvd index for "
                    "ParaView. Rendering is offscreen (EGL, else OSMesa): no display needed.")
    v.add_argument("results", help="HDF5 results file with a pool (warpgran run / sweep)")
    v.add_argument("--replica", type=int, default=0, help="row of the replica in replicas/ (default 0)")
    v.add_argument("--frame", type=float, nargs="+", default=[0.0],
                   help="times in periods since the start of vibration (default 0: the clogged state)")
    v.add_argument("--out", default="snapshot.png", help="PNG file (default snapshot.png)")
    v.add_argument("--gif", help="also write a time-lapse GIF here")
    v.add_argument("--frames", type=_positive_int, default=20, help="frames of the GIF (default 20)")
    v.add_argument("--vtp", help="also export the frames (or the GIF's frames) as VTK PolyData into this folder")
    v.add_argument("--color-by", choices=["species", "speed", "force"], default="species")
    v.add_argument("--size", default="1920x1080", help="PNG size WIDTHxHEIGHT in pixels (default 1920x1080)")
    v.add_argument("--gif-size", default="640x480", help="GIF size (default 640x480)")
    v.add_argument("--force-chains", action="store_true", help="draw force chains")
    v.add_argument("--angles", action="store_true", help="label the arch's opening angles")
    v.add_argument("--device", default="cpu", help="Warp device for recomputed frames (default cpu)")
    a = sub.add_parser(
        "analyze", help="the paper's figures and numbers from a results file",
        description="Read RESULTS.h5 (schema: docs/results.md) and write into --out the unclogging-time CCDF "
                    "and PDF per (Gamma, L), and for arches with angle series the TAMSD, <delta^2> against T, "
                    "phi(xi) and EB against Delta/T beside a CTRW of the same alpha and T, and the ensemble MSD "
                    "(PNG), plus summary.json and summary.txt. Several files (one ensemble made in parts with "
                    "disjoint fill seeds) are analysed as one; replicas a run left running at its --time-limit "
                    "count as right-censored at the periods they had run.")
    a.add_argument("results", nargs="+", help="HDF5 results file(s)")
    a.add_argument("--out", default="analysis", help="output folder (default ./analysis)")
    a.add_argument("--margin", type=_positive_int, default=100,
                   help="periods between the end of a TAMSD window and the arch's unclogging (default 100)")
    a.add_argument("--walkers", type=_positive_int, default=2000,
                   help="CTRW walkers simulated for the model EB beside the data (default 2000)")
    return ap


def settle(args) -> int:
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    from . import hopper as hp
    from .io import SettleWriter
    from .model import ModelBuilder
    from .simulate import Simulator

    geom = hp.HopperGeometry(width=args.width, outlet=args.outlet)
    b = ModelBuilder(materials=hp.paper_materials(), world_count=args.worlds)
    top = 0.0
    for w in range(args.worlds):
        pos, rad = hp.lattice_fill(geom, args.grains, np.random.default_rng(args.seed + w))
        b.add_grains(world=w, positions=pos, radii=rad, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=True, moving=False)
        top = max(top, float(pos[:, 1].max()))
    hp.add_side_planes(b, geom)
    model = b.finalize(args.device, precision=args.precision, domain=(0.0, -2.0, geom.width, top + 2.0))
    sim = Simulator(model, dt=args.dt, skin=0.2, neighbor_capacity=40)
    mass = model.grain_mass_np[:, None]
    world = model.grain_world_np
    chunk = max(2, int(round(0.5 / args.dt / 2)) * 2)  # report every 0.5 time units
    print(f"settling {args.worlds} hoppers x {args.grains} grains (W = {geom.width}, L = {geom.outlet}) on "
          f"{model.device} in {args.precision}, dt = {args.dt}", flush=True)
    t0 = time.perf_counter()
    with SettleWriter(args.out, model=model, dt=args.dt) as out:
        while True:
            sim.run(chunk)
            v = sim.state.v.numpy().astype(np.float64)
            ke = np.bincount(world, weights=0.5 * (mass * v * v).sum(axis=1), minlength=args.worlds)
            out.append(sim.time, ke)
            worst = float(ke.max()) / args.grains
            rate = model.grain_count * sim.steps / (time.perf_counter() - t0)
            print(f"  t = {sim.time:6.1f}  max KE/grain = {worst:.2e}  ({rate:.2e} grain-steps/s)", flush=True)
            if worst < args.ke_per_grain or sim.time >= args.max_time:
                break
        x = sim.state.x.numpy().astype(np.float64)
        out.finish(x)
    y_top = np.array([x[world == w, 1].max() for w in range(args.worlds)])
    settled = ke / args.grains < args.ke_per_grain
    print("\n world  grains  KE/grain   top (d1)  settled")
    for w in range(args.worlds):
        print(f" {w:5d}  {args.grains:6d}  {ke[w] / args.grains:.2e}  {y_top[w]:8.2f}  {'yes' if settled[w] else 'no'}")
    print(f"\nwrote {args.out}: {sim.steps} steps, {time.perf_counter() - t0:.1f} s wall")
    return 0 if settled.all() else 1


def analyze(args) -> int:
    from pathlib import Path

    from .analyze import analyze as run

    for path in args.results:
        if not Path(path).is_file():
            print(f"warpgran analyze: {path}: no such file", file=sys.stderr)
            return 2
    res = run(args.results, args.out, margin=args.margin, walkers=args.walkers)
    print(res["table"], end="")
    print(f"wrote {len(res['summary']['figures'])} figures, summary.json and summary.txt to {args.out}")
    return 0


def _rejected_seeds(file, outlet_width: float) -> list[int]:
    if "pool_rejected/seed" not in file:
        return []
    g = file["pool_rejected"]
    return [int(s) for s, L in zip(g["seed"][()], g["outlet_width"][()]) if np.isclose(L, outlet_width)]


def run(args) -> int:
    """``warpgran run`` and ``warpgran sweep``."""
    from pathlib import Path

    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    from .errors import ConfigError
    from .io import ResultsWriter
    from .pool import read_pool
    from .protocol import make_pool, replicas_for, run_vibration
    from .scene import load_scene, with_outlet

    name = f"warpgran {args.command}"
    try:
        scene = load_scene(args.scene)
        if args.t_max is not None:
            scene = scene.model_copy(update={"protocol": scene.protocol.model_copy(
                update={"t_max_periods": args.t_max})})
        if args.precision is not None:
            scene = scene.model_copy(update={"numerics": scene.numerics.model_copy(
                update={"precision": args.precision})})
        outlets = getattr(args, "outlet", None) or [scene.hopper.outlet]
        scenes = [with_outlet(scene, L) for L in outlets]
        pool_from = read_pool(args.pool, outlet_width=scene.hopper.outlet) if getattr(args, "pool", None) else None
    except (ConfigError, OSError) as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    if args.fill_seeds is not None and pool_from is not None:
        print(f"{name}: --fill-seeds makes a pool; it cannot be combined with --pool", file=sys.stderr)
        return 2
    if args.fill_seeds is None and args.replicas is None:
        args.replicas = 4
    if pool_from is not None and len(pool_from) < args.replicas:
        print(f"{name}: {args.pool} holds {len(pool_from)} clogged states of L = {scene.hopper.outlet:g}, "
              f"fewer than --replicas {args.replicas}", file=sys.stderr)
        return 2
    gammas = args.gamma or scene.vibration.gamma
    t0 = time.perf_counter()
    attrs = {"scene": scene.text, "scene_path": scene.path, "device": args.device, "dt": scene.numerics.dt,
             "precision": scene.numerics.precision, "first_seed": args.seed, "command": " ".join(sys.argv)}
    resume = bool(getattr(args, "resume", False)) and Path(args.out).exists()
    rows = []
    limit = args.time_limit

    def stop():
        return limit is not None and time.perf_counter() - t0 > limit

    try:
        writer = ResultsWriter(args.out, attrs=attrs, resume=resume,
                               pool_dtype="f4" if scene.numerics.precision == "float32" else "f8")
    except (ValueError, OSError) as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    with writer:
        if resume and writer.file.attrs.get("scene") != scene.text:
            print(f"{name}: {args.out} was written for another scene text; cannot resume it with {args.scene}",
                  file=sys.stderr)
            return 2
        if resume and writer.file.attrs.get("precision", scene.numerics.precision) != scene.numerics.precision:
            print(f"{name}: {args.out} was written in precision {writer.file.attrs['precision']}; cannot resume it "
                  f"in {scene.numerics.precision} (pass --precision {writer.file.attrs['precision']})", file=sys.stderr)
            return 2
        for sc in scenes:
            L = sc.hopper.outlet
            have = read_pool(writer.file, outlet_width=L, with_rows=True) if writer.pool_size else []
            if args.fill_seeds is None:
                have = have[: args.replicas]
            if pool_from is not None and not have:
                states = pool_from[: args.replicas]
                first = writer.add_pool(states)
                have = list(zip(range(first, first + len(states)), states))
                print(f"L = {L:g}: {len(states)} clogged states from {args.pool}", file=sys.stderr)
            tried = [s.seed for _, s in have] + _rejected_seeds(writer.file, L)
            seed = max(tried) + 1 if tried else args.seed
            if args.fill_seeds is not None:  # the seeds --seed .. --seed + K - 1 not tried yet
                size = {"seed_count": args.seed + args.fill_seeds - seed}
                what = f"filling {size['seed_count']} hoppers (seeds {seed} .. {args.seed + args.fill_seeds - 1})"
            else:
                size = {"count": args.replicas - len(have)}
                what = f"making {size['count']} clogged states (fill seeds from {seed})"
            if next(iter(size.values())) > 0:
                print(f"L = {L:g}: {what} of {sc.name} on {args.device}"
                      + (f"; {len(have)} states already in {args.out}" if have else ""), file=sys.stderr)

                def save(got, rej, L=L):
                    first = writer.add_pool(got, rej, outlet_width=L)
                    have.extend(zip(range(first, first + len(got)), got))

                make_pool(sc, first_seed=seed, slots=args.slots, device=args.device, check_steps=args.check_steps,
                          on_batch=save, on_failure=lambda seed, f: writer.add_failure(f, seed=seed, stage="pool"),
                          should_stop=stop, **size)
                print(f"L = {L:g}: pool of {len(have)} states, {len(_rejected_seeds(writer.file, L))} clogs "
                      f"rejected (fewer than {sc.protocol.min_grains} grains left)", file=sys.stderr)
            pool_rows = [r for r, _ in have]
            states = [s for _, s in have]
            done = writer.done()
            reps = [r for r in replicas_for(sc, len(states), gammas) if (pool_rows[r.state], r.gamma) not in done]
            saved = writer.checkpoints()
            resume_from = {k: saved[(pool_rows[r.state], r.gamma)] for k, r in enumerate(reps)
                           if (pool_rows[r.state], r.gamma) in saved}
            if resume_from:
                print(f"L = {L:g}: {len(resume_from)} replicas continue from the checkpoint", file=sys.stderr)
            if len(reps) < len(states) * len(gammas):
                print(f"L = {L:g}: {len(states) * len(gammas) - len(reps)} replicas already in {args.out}",
                      file=sys.stderr)
            print(f"L = {L:g}: vibrating {len(reps)} replicas (Gamma = {', '.join(f'{g:g}' for g in gammas)}) "
                  f"in {min(args.slots, max(1, len(reps)))} slots", file=sys.stderr)
            pending = []
            rows += [r for r in run_vibration(
                sc, states, reps, slots=args.slots, device=args.device, writer=writer,
                record_angles=args.record_angles, pool_rows=pool_rows, resume_from=resume_from, should_stop=stop,
                on_checkpoint=lambda k, st, n, ser, reps=reps, rows_=pool_rows: pending.append(
                    (rows_[reps[k].state], reps[k].gamma, st, n, ser))) if r is not None]
            writer.save_checkpoints(pending)
            if pending:
                print(f"stopped after --time-limit {args.time_limit:g} s: {len(pending)} running replicas saved "
                      f"in {args.out}; continue with --resume", file=sys.stderr)
                break
    for L in sorted({r["outlet_width"] for r in rows}):
        for g in gammas:
            sel = [r for r in rows if r["outlet_width"] == L and r["gamma"] == g]
            times = [r["unclog_time"] for r in sel if not (r["censored"] or r["failed"])]
            failed = sum(r["failed"] for r in sel)
            mean = f"{np.mean(times):.4g}" if times else "-"
            print(f"L = {L:g}  Gamma = {g:g}: {len(sel)} replicas, {sum(r['censored'] for r in sel)} censored"
                  + (f", {failed} FAILED (numerically unstable, see the failures group)" if failed else "")
                  + f", mean unclogging time of the unclogged {mean} periods")
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s)")
    return 0


def check(args) -> int:
    """``warpgran check``."""
    from .errors import ConfigError
    from .guards import contact_duration, critical_time_step
    from .scene import load_scene

    try:
        scene = load_scene(args.scene)
    except (ConfigError, OSError) as e:
        print(f"warpgran check: {e}", file=sys.stderr)
        return 2
    crit = critical_time_step(scene)
    dt = scene.numerics.dt
    gg = scene.materials.grain_grain
    r = 0.5 * min(scene.grains.diameters)
    m = (2 * r) ** 3
    t_c1 = contact_duration(gg.kn, m / 2, r / 2, 1.0)
    t_cmax = contact_duration(gg.kn, m / 2, r / 2, crit.v_max)
    print(f"scene {scene.name} ({args.scene}): valid")
    print(f"  critical time step  {crit.dt_crit:.3g} sqrt(d1/g)  ({crit.pair} hit at {crit.v_max:.3g} sqrt(g d1), "
          f"the largest speed of the scene: free fall from the fill's top plus the wall speed)")
    print(f"  dt                  {dt:.3g}  (margin dt_crit / dt = {crit.dt_crit / dt:.3g}, required {args.margin:g})")
    print(f"  steps per contact   {t_c1 / dt:.0f} at impact speed 1, {t_cmax / dt:.0f} at {crit.v_max:.3g} "
          f"(small-grain pair, elastic Hertz duration)")
    if dt * args.margin > crit.dt_crit:
        print(f"  UNSAFE: use numerics.dt <= {crit.dt_crit / args.margin:.3g}", file=sys.stderr)
        return 1
    print("  dt is safe")
    return 0


def _size(text: str, key: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{key} = {text!r}: must be WIDTHxHEIGHT in pixels, e.g. 1920x1080") from None
    if w < 16 or h < 16:
        raise ValueError(f"{key} = {text!r}: each side must be >= 16 pixels")
    return w, h


def render(args) -> int:
    """``warpgran render``."""
    from pathlib import Path

    import warp as wp

    wp.config.quiet = True
    from .errors import ConfigError
    from .io import read_results
    from .pool import read_pool

    name = "warpgran render"
    try:
        size, gif_size = _size(args.size, "--size"), _size(args.gif_size, "--gif-size")
        if not Path(args.results).is_file():
            raise ConfigError(f"{args.results}: no such file")
        res = read_results(args.results)
        rep = res["replicas"]
        n = len(rep["gamma"])
        if not (0 <= args.replica < n):
            raise ConfigError(f"--replica = {args.replica}: the file has replicas 0 .. {n - 1}")
        if "pool_state" not in rep:
            raise ConfigError(f"{args.results}: no pool_state column (written before the pool existed)")
        pool = read_pool(args.results)
        from .scene import geometry_of, scene_from_text, with_outlet

        scene = with_outlet(scene_from_text(str(res["attrs"]["scene"])), float(rep["outlet_width"][args.replica]))
        if any(t < 0 for t in args.frame):
            raise ConfigError(f"--frame = {args.frame}: times must be >= 0 periods")
    except (ConfigError, ValueError, OSError) as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    from .protocol import replay
    from .render import Frame, export_vtp, snapshot, timelapse

    k = args.replica
    state = pool[int(rep["pool_state"][k])]
    gamma = float(rep["gamma"][k])
    end = float(rep["t_max"][k]) if rep["censored"][k] else float(rep["unclog_time"][k])
    geom = geometry_of(scene)
    kn = scene.materials.grain_grain.kn

    def frames_at(times):
        times = sorted(float(t) for t in times)
        out = []
        if times and times[0] == 0.0:
            out.append(Frame.from_state(state, geometry=geom, kn=kn))
            times = times[1:]
        for t, sim in replay(scene, state, gamma, times, device=args.device):
            fr = Frame.from_sim(sim, 0, geometry=geom, arch=state.arch_grains, time=t)
            out.append(fr)
            print(f" frame at t = {t:g} periods", file=sys.stderr)
        return out

    opts = dict(color_by=args.color_by, force_chains=args.force_chains, angle_labels=args.angles)
    frames = frames_at(args.frame)
    t0 = time.perf_counter()
    snapshot(frames, args.out, size=size, **opts)
    print(f"wrote {args.out} ({len(frames)} frame(s) of replica {k}: Gamma = {gamma:g}, L = "
          f"{rep['outlet_width'][k]:g}, {'censored at' if rep['censored'][k] else 'unclogged at'} {end:g} periods; "
          f"{time.perf_counter() - t0:.1f} s to render)")
    if args.gif:
        lapse = frames_at(np.linspace(0.0, end, args.frames))
        count = timelapse(lapse, args.gif, size=gif_size, **opts)
        print(f"wrote {args.gif} ({count} frames from 0 to {end:g} periods)")
        frames = lapse
    if args.vtp:
        print(f"wrote {export_vtp(frames, args.vtp)}")
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "settle":
        return settle(args)
    if args.command in ("run", "sweep"):
        return run(args)
    if args.command == "analyze":
        return analyze(args)
    if args.command == "render":
        return render(args)
    if args.command == "check":
        return check(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
