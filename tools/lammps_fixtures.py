#!/usr/bin/env python3
"""Generate LAMMPS reference fixtures for warpgran's contact-law tests.

Runs the installed LAMMPS (Debian ``lmp``, 29 Sep 2021, GRANULAR package) serially on small
quasi-2D cases (two-body collisions, a grain on a line of frozen wall particles, a grain on a flat
wall, grains against wall particles under ``fix freeze`` or ``fix move`` alone, the two readings of the
wall particles' mass) and writes one JSON file per case to ``tests/fixtures/lammps/<case>.json``.

    python tools/lammps_fixtures.py               # all cases
    python tools/lammps_fixtures.py --case NAME   # one case (repeatable)
    python tools/lammps_fixtures.py --list        # case names
    python tools/lammps_fixtures.py --verify      # replay stored fixtures in plain Python (no LAMMPS)

The LAMMPS binary is ``$LMP`` if set, else ``lmp`` on PATH, else ``/usr/bin/lmp``. Input templates live
in ``tools/lammps/*.in`` (placeholders ``{{name}}`` are filled here); the exact rendered input that was run
is stored in each fixture's ``"input"``. Standard library only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TEMPLATE_DIR = ROOT / "tools" / "lammps"
OUT_DIR = ROOT / "tests" / "fixtures" / "lammps"

DT = 1e-4
KN = 2e5
KT = 2.0 * KN / 7.0  # = 400000/7 correctly rounded = 57142.857142857145 (2/7*KN would round 1 ulp lower)
GAMMA_N = 500.0
LAMMPS_DATE = "29 Sep 2021"

COLLISION_SAMPLE_EVERY = 10
AFTER_SEPARATION = 20  # steps run after the last overlapping step in two-body cases
# Initial gap of the two-body cases, in steps of approach: 2.5 (not 2) puts the first overlap in the
# middle of a step (overlap ~ v*dt/2 at step 3) instead of exactly at a step boundary, where rounding
# alone decides whether contact (and, in frictional cases, the shear history) starts one step earlier.
GAP_STEPS = 2.5
VERIFY_TOL = 1e-9  # --verify: the replay agrees with LAMMPS to <= 1e-15 (most cases bit for bit)


def params(mu, gamma_t=0.0, dampflag=0):
    return {"kn": KN, "kt": KT, "gamma_n": GAMMA_N, "gamma_t": float(gamma_t), "mu": float(mu),
            "dampflag": int(dampflag)}


def num(x) -> str:
    """Shortest round-trip decimal text of a float (LAMMPS parses it back to the same double)."""
    return repr(float(x))


def gravity_vector(mag, gx, gy):
    """The acceleration LAMMPS fix gravity (vector style, 2d) applies: mag * (gx, gy) / |(gx, gy)|."""
    length = math.sqrt(gx * gx + gy * gy)
    return [mag * (gx / length), mag * (gy / length)]


# ----------------------------------------------------------------------------------------------
# case definitions


def atom(d, m, x, y, vx=0.0, vy=0.0, wz=0.0, frozen=False, wall=None):
    """``wall``: a wall particle (type 2, never integrated; by default exactly the ``frozen`` ones, which are
    also under fix freeze)."""
    return {"radius": 0.5 * d, "diameter": d, "mass": m, "x": x, "y": y, "vx": vx, "vy": vy,
            "wz": wz, "frozen": frozen, "wall": frozen if wall is None else wall}


def headon_pair(name, d1, m1, d2, m2, v):
    R = 0.5 * d1 + 0.5 * d2
    gap = GAP_STEPS * v * DT
    sep = R + gap
    atoms = [atom(d1, m1, -0.5 * sep, 0.0, vx=0.5 * v), atom(d2, m2, 0.5 * sep, 0.0, vx=-0.5 * v)]
    return {"case": name, "template": "collision.in", "kind": "pair", "atoms": atoms,
            "params": params(0.5), "gravity": None, "wall": None,
            "box": (-4.0, 4.0, -4.0, 4.0), "probe_steps": math.ceil((gap / v + 0.15) / DT),
            "v_impact": v,
            "description": f"head-on collision d={d1} (m={m1}) vs d={d2} (m={m2}), relative speed {v}, "
                           f"initial surface gap {GAP_STEPS}*v*dt, mu=0.5"}


def headon_wall(name, v):
    gap = GAP_STEPS * v * DT
    atoms = [atom(1.0, 1.0, 0.0, 0.5 + gap, vy=-v)]
    return {"case": name, "template": "collision.in", "kind": "wall", "atoms": atoms,
            "params": params(0.5), "gravity": None, "wall": {"params": params(0.5), "lo": 0.0},
            "box": (-4.0, 4.0, -1.0, 4.0), "probe_steps": math.ceil((gap / v + 0.15) / DT),
            "v_impact": v,
            "description": f"head-on collision of d=1 m=1 sphere with flat wall/gran yplane y=0, "
                           f"speed {v}, initial gap {GAP_STEPS}*v*dt, mu=0.5"}


def oblique(name, d1, m1, d2, m2, b, spin, gamma_t=0.0, dampflag=0):
    R = 0.5 * d1 + 0.5 * d2
    v = 1.0
    gap = GAP_STEPS * v * DT
    dx = R * math.sqrt(1.0 - b * b) + gap
    w1, w2 = (3.0, -2.0) if spin else (0.0, 0.0)
    atoms = [atom(d1, m1, -0.5 * dx, 0.0, vx=0.5 * v, wz=w1),
             atom(d2, m2, 0.5 * dx, b * R, vx=-0.5 * v, wz=w2)]
    return {"case": name, "template": "collision.in", "kind": "pair", "atoms": atoms,
            "params": params(0.8, gamma_t, dampflag), "gravity": None, "wall": None,
            "box": (-4.0, 4.0, -4.0, 4.0), "probe_steps": math.ceil((gap / v + 0.15) / DT),
            "v_impact": v,
            "description": f"oblique collision d={d1} (m={m1}) vs d={d2} (m={m2}), relative velocity "
                           f"1 along x, y offset b*(R1+R2) with b={b}, x gap {GAP_STEPS}*dt beyond touching, "
                           f"omega_z=({w1},{w2}), mu=0.8, "
                           f"gamma_t={gamma_t}, dampflag={dampflag}"}


def incline_particles(name, theta_deg):
    th = math.radians(theta_deg)
    gx, gy = math.sin(th), -math.cos(th)
    atoms = [atom(1.0, 1.0, 0.0, 1.0 + 1e-3)]  # 1e-3 above contact with the wall particle at x=0
    for k in range(181):
        atoms.append(atom(1.0, 1.0, -5.0 + 0.25 * k, 0.0, frozen=True))
    return {"case": name, "template": "incline_particles.in", "kind": "incline_particles",
            "atoms": atoms, "params": params(0.5), "gravity": (1.0, gx, gy), "wall": None,
            "box": (-6.0, 41.0, -2.0, 8.0), "steps": 20000, "sample_every": 500, "theta": theta_deg,
            "description": f"grain d=1 m=1 released 1e-3 above a line of 181 frozen wall particles "
                           f"(d=1, m=1, x=-5..40 step 0.25, y=0); gravity 1 tilted by {theta_deg} deg "
                           f"(vector sin(theta), -cos(theta)), mu=0.5"}


def plane_slide(name):
    atoms = [atom(1.0, 1.0, 0.0, 0.5 - 3.684e-4, vx=1.0)]
    return {"case": name, "template": "plane.in", "kind": "plane", "atoms": atoms,
            "params": params(0.5), "gravity": (1.0, 0.0, -1.0),
            "wall": {"params": params(0.5), "lo": 0.0},
            "box": (-5.0, 10.0, -1.0, 5.0), "steps": 30000, "sample_every": 500, "theta": 0.0,
            "description": "grain d=1 m=1 resting on flat wall/gran yplane y=0 (overlap 3.684e-4), "
                           "launched with vx=1, omega=0, gravity (0,-1), mu=0.5: slides, then rolls"}


def plane_incline(name, theta_deg):
    th = math.radians(theta_deg)
    atoms = [atom(1.0, 1.0, 0.0, 0.5 - 3.684e-4)]
    return {"case": name, "template": "plane.in", "kind": "plane", "atoms": atoms,
            "params": params(0.5), "gravity": (1.0, math.sin(th), -math.cos(th)),
            "wall": {"params": params(0.5), "lo": 0.0},
            "box": (-5.0, 10.0, -1.0, 5.0), "steps": 20000, "sample_every": 500, "theta": theta_deg,
            "description": f"grain d=1 m=1 at rest on flat wall/gran yplane y=0 (overlap 3.684e-4), "
                           f"gravity 1 tilted by {theta_deg} deg, mu=0.5"}


# Wall particles held by fix freeze and/or moved by fix move (template wall_particles.in). "freeze": the group is
# under fix freeze (m_eff = m_grain against it); "move": None, or the fix move style: "linear" with velocity
# (0, 0) (at rest), or "wiggle" with amplitude A along y and period P (y = y0 + A sin(2 pi t / P)).
GAMMA_VIB = 14.0
F_VIB = 10.0
A_VIB = GAMMA_VIB * math.sqrt(2.0) / (2.0 * math.pi * F_VIB) ** 2  # the scene's amplitude at Gamma = 14
P_VIB = 0.1  # 1 / F_VIB: 2 pi / P_VIB == 2 pi F_VIB bit for bit (LAMMPS's omega and warpgran's)


def wall_hold(freeze, move):
    return {"freeze": bool(freeze), "move": move}


def wall_particle_headon(name, d, m, v, freeze):
    """Grain d (mass m) moving at +v along x onto one wall particle d = 1 at the origin, initial gap 2.5 v dt."""
    gap = GAP_STEPS * v * DT
    x0 = -(0.5 * d + 0.5 + gap)
    atoms = [atom(d, m, x0, 0.0, vx=v), atom(1.0, 1.0, 0.0, 0.0, frozen=freeze, wall=True)]
    move = None if freeze else {"style": "linear", "velocity": [0.0, 0.0]}
    how = ("fix freeze (m_eff = m_grain)" if freeze
           else "fix move linear 0 0 without fix freeze (m_eff = m m_w / (m + m_w))")
    return {"case": name, "template": "wall_particles.in", "kind": "pair", "atoms": atoms,
            "params": params(0.5), "gravity": None, "wall": None, "wall_particles": wall_hold(freeze, move),
            "box": (-4.0, 4.0, -4.0, 4.0), "probe_steps": math.ceil((gap / v + 0.15) / DT),
            "v_impact": v, "sample_every": COLLISION_SAMPLE_EVERY, "dense_group": "all",
            "description": f"head-on impact of a grain d={d} (m={m}) at speed {v} along x on one wall particle "
                           f"d=1 (m=1) at the origin held by {how}, initial gap {GAP_STEPS}*v*dt, mu=0.5"}


def wall_particles_vibrated(name, freeze, gamma_t=0.0, dampflag=0):
    """Three grains (d = 1, 1.2, 1) with spin hitting a line of 41 wall particles (d = 1, x = -5..5 step 0.25,
    y = 0) obliquely under gravity, twice each in 2e4 steps, the line vibrating as the hopper's walls (fix move
    wiggle along y at f = 10, Gamma = 14)."""
    atoms = [atom(1.0, 1.0, -3.0, 1.02, vx=0.6, vy=-0.8, wz=2.0),
             atom(1.2, 1.728, 0.3, 1.13, vx=-0.4, vy=-1.2, wz=-3.0),
             atom(1.0, 1.0, 2.2, 1.05, vx=-0.9, vy=-0.3, wz=0.0)]
    for k in range(41):
        atoms.append(atom(1.0, 1.0, -5.0 + 0.25 * k, 0.0, frozen=freeze, wall=True))
    move = {"style": "wiggle", "amplitude": A_VIB, "period": P_VIB}
    how = ("fix move wiggle + fix freeze (m_eff = m_grain)" if freeze
           else "fix move wiggle alone (m_eff = m m_w / (m + m_w))")
    return {"case": name, "template": "wall_particles.in", "kind": "wall_particles", "atoms": atoms,
            "params": params(0.5, gamma_t, dampflag), "gravity": (1.0, 0.0, -1.0), "wall": None,
            "wall_particles": wall_hold(freeze, move), "box": (-6.0, 6.0, -2.0, 6.0), "steps": 20000,
            "sample_every": 500, "dense_group": "grains",
            "description": f"grains d=1 (m=1), d=1.2 (m=1.728), d=1 with spin (2, -3, 0) thrown obliquely onto a "
                           f"line of 41 wall particles d=1 m=1 (x=-5..5 step 0.25, y=0) held by {how}, "
                           f"vibrating along y with A={A_VIB!r} (Gamma=14), period {P_VIB}; gravity (0,-1), "
                           f"mu=0.5, gamma_t={gamma_t}, dampflag={dampflag}"}


def all_cases():
    cases = []
    speeds = [(0.01, "0.01"), (0.1, "0.1"), (1.0, "1"), (10.0, "10")]
    for v, tag in speeds:
        cases.append(headon_pair(f"headon_d1d1_v{tag}", 1.0, 1.0, 1.0, 1.0, v))
    for v, tag in speeds:
        cases.append(headon_pair(f"headon_d12d1_v{tag}", 1.2, 1.728, 1.0, 1.0, v))
    for v, tag in speeds:
        cases.append(headon_wall(f"headon_wall_v{tag}", v))
    pairs = {"d1d1": (1.0, 1.0, 1.0, 1.0), "d12d1": (1.2, 1.728, 1.0, 1.0)}
    for pname, (d1, m1, d2, m2) in pairs.items():
        for b in (0.0, 0.3, 0.6, 0.9):
            for spin in (False, True):
                tag = "spin" if spin else "nospin"
                cases.append(oblique(f"oblique_{pname}_b{b:.1f}_{tag}", d1, m1, d2, m2, b, spin))
    cases.append(oblique("oblique_d1d1_b0.6_spin_gt", 1.0, 1.0, 1.0, 1.0, 0.6, True, 250.0, 1))
    cases.append(oblique("oblique_d12d1_b0.3_spin_gt", 1.2, 1.728, 1.0, 1.0, 0.3, True, 250.0, 1))
    for th in (15, 30, 65):
        cases.append(incline_particles(f"incline_particles_theta{th}", th))
    cases.append(plane_slide("plane_slide"))
    for th in (20, 70):
        cases.append(plane_incline(f"plane_incline_theta{th}", th))
    for (d, m, tag) in ((1.0, 1.0, "d1"), (1.2, 1.728, "d12")):
        for freeze in (True, False):
            hold = "freeze" if freeze else "move"
            cases.append(wall_particle_headon(f"wallparticle_headon_{tag}_v1_{hold}", d, m, 1.0, freeze))
    cases.append(wall_particles_vibrated("wallparticle_vibrated_freeze", True))
    cases.append(wall_particles_vibrated("wallparticle_vibrated_move", False))
    cases.append(wall_particles_vibrated("wallparticle_vibrated_move_gt", False, 250.0, 1))
    return cases


# ----------------------------------------------------------------------------------------------
# rendering and running


def atoms_block(atoms):
    lines = []
    for a in atoms:
        t = 2 if a["wall"] else 1
        lines.append(f"create_atoms    {t} single {num(a['x'])} {num(a['y'])} 0.0 units box")
    nwall = sum(a["wall"] for a in atoms)
    if nwall:
        fr = [a for a in atoms if a["wall"]]
        assert len({(a["diameter"], a["mass"], a["frozen"]) for a in fr}) == 1
        lines.append(f"set             type 2 diameter {num(fr[0]['diameter'])}")
        lines.append(f"set             type 2 mass {num(fr[0]['mass'])}")
    for i, a in enumerate(atoms, start=1):
        if a["wall"]:
            continue
        # diameter first, then mass: set diameter would not rescale the mass anyway, and
        # set density in 2d would give a disc-based mass
        lines.append(f"set             atom {i} diameter {num(a['diameter'])}")
        lines.append(f"set             atom {i} mass {num(a['mass'])}")
        lines.append(f"set             atom {i} vx {num(a['vx'])} vy {num(a['vy'])}")
        lines.append(f"set             atom {i} omega 0.0 0.0 {num(a['wz'])}")
    return "\n".join(lines)


def render(case, steps):
    text = (TEMPLATE_DIR / case["template"]).read_text()
    p = case["params"]
    xlo, xhi, ylo, yhi = case["box"]
    sub = {
        "case": case["case"], "xlo": num(xlo), "xhi": num(xhi), "ylo": num(ylo), "yhi": num(yhi),
        "atoms": atoms_block(case["atoms"]),
        "kn": num(p["kn"]), "kt": num(p["kt"]), "gamma_n": num(p["gamma_n"]),
        "gamma_t": num(p["gamma_t"]), "mu": num(p["mu"]), "dampflag": str(p["dampflag"]),
        "dt": num(DT), "steps": str(steps), "sample_every": str(case.get("sample_every", 1)),
    }
    if case["gravity"] is not None:
        mag, gx, gy = case["gravity"]
        sub.update(g_mag=num(mag), g_x=num(gx), g_y=num(gy))
    if "{{wall_fix}}" in text:
        if case["wall"] is not None:
            w = case["wall"]["params"]
            sub["wall_fix"] = ("fix             wall grains wall/gran hertz/history "
                               f"{num(w['kn'])} {num(w['kt'])} {num(w['gamma_n'])} {num(w['gamma_t'])} "
                               f"{num(w['mu'])} {w['dampflag']} yplane {num(case['wall']['lo'])} NULL")
        else:
            sub["wall_fix"] = "# (no flat wall)"
    if "{{wall_hold}}" in text:
        hold = case["wall_particles"]
        lines = []
        if hold["freeze"]:
            lines.append("fix             frz wall freeze")
        move = hold["move"]
        if move is not None and move["style"] == "linear":
            vx, vy = move["velocity"]
            lines.append(f"fix             mv wall move linear {num(vx)} {num(vy)} NULL")
        elif move is not None:
            assert move["style"] == "wiggle"
            lines.append(f"fix             mv wall move wiggle 0.0 {num(move['amplitude'])} NULL {num(move['period'])}")
        sub["wall_hold"] = "\n".join(lines)
        sub["dense_group"] = case["dense_group"]
        if case["gravity"] is not None:
            sub["gravity_fix"] = (f"fix             grav grains gravity {sub['g_mag']} vector {sub['g_x']} "
                                  f"{sub['g_y']} 0.0")
        else:
            sub["gravity_fix"] = "# (no gravity)"

    def repl(m):
        key = m.group(1)
        if key not in sub:
            raise KeyError(f"template {case['template']}: no value for {{{{{key}}}}}")
        return sub[key]

    return re.sub(r"\{\{(\w+)\}\}", repl, text)


def find_lmp():
    cand = os.environ.get("LMP") or shutil.which("lmp") or "/usr/bin/lmp"
    if not (os.path.isfile(cand) and os.access(cand, os.X_OK)):
        sys.exit("error: LAMMPS binary not found (looked at $LMP, 'lmp' on PATH, /usr/bin/lmp). "
                 "Install it, e.g. 'apt-get install lammps' (Debian package, GRANULAR included), "
                 "or set LMP=/path/to/lmp.")
    return cand


def lammps_version(lmp):
    proc = subprocess.run([lmp, "-h"], capture_output=True, text=True)
    out = proc.stdout
    if proc.returncode != 0 or "Large-scale Atomic/Molecular" not in out:
        tail = "\n".join((out + proc.stderr).splitlines()[-10:])
        sys.exit(f"error: '{lmp} -h' did not run as LAMMPS (rc={proc.returncode}):\n{tail}")
    for style in ("gran/hertz/history", "wall/gran", "freeze", "enforce2d", "nve/sphere"):
        if not re.search(r"(^|\s)" + re.escape(style) + r"(\s|$)", out):
            sys.exit(f"error: {lmp} lacks the style '{style}' (GRANULAR package needed)")
    m = re.search(r"Simulator - (.+)", out)
    full = m.group(1).strip() if m else "unknown"
    d = re.match(r"\d+ \w+ \d{4}", full)
    return (d.group(0) if d else full), full


def parse_dump(path):
    """Custom dump 'id x y vx vy omegaz' (or a superset) -> list of (step, {column: [values]})."""
    frames = []
    with open(path) as fh:
        lines = fh.read().split("\n")
    i = 0
    n = len(lines)
    while i < n:
        if not lines[i].startswith("ITEM: TIMESTEP"):
            i += 1
            continue
        step = int(lines[i + 1])
        natoms = int(lines[i + 3])
        cols = lines[i + 8].split()[2:]
        rows = [lines[i + 9 + k].split() for k in range(natoms)]
        data = {c: [] for c in cols}
        for r in rows:
            for c, s in zip(cols, r):
                data[c].append(int(s) if c in ("id", "type") else float(s))
        ids = data["id"]
        if ids != sorted(ids):
            raise RuntimeError(f"{path}: atoms not sorted by id at step {step}")
        frames.append((step, data))
        i += 9 + natoms
    return frames


def run_lammps(lmp, text, workdir):
    Path(workdir, "in.lmp").write_text(text)
    for f in ("init.dump", "dense.dump", "sparse.dump", "log.lammps"):
        p = Path(workdir, f)
        if p.exists():
            p.unlink()
    proc = subprocess.run([lmp, "-in", "in.lmp", "-log", "log.lammps", "-screen", "none", "-nocite"],
                          cwd=workdir, capture_output=True, text=True)
    log = Path(workdir, "log.lammps").read_text() if Path(workdir, "log.lammps").exists() else ""
    if proc.returncode != 0 or "ERROR" in log:
        tail = "\n".join((log + proc.stdout + proc.stderr).splitlines()[-30:])
        raise RuntimeError(f"LAMMPS failed (rc={proc.returncode}):\n{tail}")
    warnings = sorted({ln.strip() for ln in log.splitlines() if ln.startswith("WARNING")})
    return warnings


def overlapping(case, data):
    """Whether the two bodies overlap, with LAMMPS's own test (pair: rsq < radsum^2; wall: rsq <= R^2)."""
    x, y = data["x"], data["y"]
    if case["kind"] == "pair":
        r1, r2 = case["atoms"][0]["radius"], case["atoms"][1]["radius"]
        dx, dy = x[0] - x[1], y[0] - y[1]
        radsum = r1 + r2
        return dx * dx + dy * dy < radsum * radsum
    r = case["atoms"][0]["radius"]
    dy = y[0] - case["wall"]["lo"]
    return dy * dy <= r * r


def contact_range(case, frames):
    steps = [s for s, d in frames if overlapping(case, d)]
    if not steps:
        return None
    first, last = steps[0], steps[-1]
    # must be one contiguous contact
    if len(steps) != last - first + 1:
        raise RuntimeError(f"{case['case']}: contact is not contiguous")
    return first, last


def to_json(obj):
    """JSON with one line per top-level key (and per key of nested dicts), values compact."""
    def c(v):
        return json.dumps(v, separators=(",", ":"))
    parts = []
    for k, v in obj.items():
        if isinstance(v, dict) and k in ("atoms", "samples"):
            inner = ",\n".join(f"  {c(k2)}: {c(v2)}" for k2, v2 in v.items())
            parts.append(f" {c(k)}: {{\n{inner}\n }}")
        else:
            parts.append(f" {c(k)}: {json.dumps(v)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def xy(d):
    return [[a, b] for a, b in zip(d["x"], d["y"])]


def vxy(d):
    return [[a, b] for a, b in zip(d["vx"], d["vy"])]


def check_initial(case, init_frames):
    (_, d), = init_frames
    for i, a in enumerate(case["atoms"]):
        got = (d["radius"][i], d["mass"][i], d["x"][i], d["y"][i], d["vx"][i], d["vy"][i],
               d["omegaz"][i], d["type"][i])
        want = (a["radius"], a["mass"], a["x"], a["y"], a["vx"], a["vy"], a["wz"], 2 if a["wall"] else 1)
        if got != want:
            raise RuntimeError(f"{case['case']}: LAMMPS initial state of atom {i + 1} is {got}, "
                               f"expected {want}")


def generate(case, lmp, version):
    name = case["case"]
    with tempfile.TemporaryDirectory(prefix=f"lmpfix_{name}_") as tmp:
        warnings = []
        if case["kind"] in ("pair", "wall"):
            # pass 1: probe run to find the end of contact; pass 2: run to 20 steps after it
            probe = case["probe_steps"]
            while True:
                warnings += run_lammps(lmp, render(case, probe), tmp)
                frames = parse_dump(Path(tmp, "dense.dump"))
                cr = contact_range(case, frames)
                if cr is None:
                    raise RuntimeError(f"{name}: no contact in {probe} steps")
                if cr[1] + AFTER_SEPARATION <= probe:
                    break
                probe *= 2
            probe_frames = frames
            steps = cr[1] + AFTER_SEPARATION
            sample_every = COLLISION_SAMPLE_EVERY
        else:
            steps = case["steps"]
            sample_every = case["sample_every"]
        text = render(case, steps)
        warnings += run_lammps(lmp, text, tmp)
        check_initial(case, parse_dump(Path(tmp, "init.dump")))
        dense = parse_dump(Path(tmp, "dense.dump"))
        if [s for s, _ in dense] != list(range(steps + 1)):
            raise RuntimeError(f"{name}: dense dump does not hold every step 0..{steps}")
        contact = None
        if case["kind"] in ("pair", "wall"):
            cr2 = contact_range(case, dense)
            if cr2 != cr:
                raise RuntimeError(f"{name}: contact range differs between probe and final run")
            for (s1, d1), (s2, d2) in zip(probe_frames, dense):
                if s1 != s2 or d1 != d2:
                    raise RuntimeError(f"{name}: probe and final runs differ at step {s2}")
            contact = {"first_step": cr[0], "last_step": cr[1]}
            sample_frames = [(s, d) for s, d in dense if s % sample_every == 0 or s == steps]
        elif case["kind"] == "plane":
            sample_frames = [(s, d) for s, d in dense if s % sample_every == 0 or s == steps]
        else:
            sample_frames = parse_dump(Path(tmp, "sparse.dump"))
            if sample_frames[-1][0] != steps:
                raise RuntimeError(f"{name}: final step missing from sparse dump")
            # the grain rows of the sparse dump must agree with the dense grain dump
            dmap = dict(dense)
            for s, d in sample_frames:
                if d["x"][0] != dmap[s]["x"][0] or d["vx"][0] != dmap[s]["vx"][0]:
                    raise RuntimeError(f"{name}: sparse and dense dumps disagree at step {s}")

    atoms = case["atoms"]
    fix = {
        "case": name,
        "description": case["description"],
        "lammps_version": version[0],
        "lammps_build": version[1],
        "dt": DT,
        "steps": steps,
        "sample_every": sample_every,
        "params": case["params"],
    }
    if case["wall"] is not None:
        fix["wall_params"] = case["wall"]["params"]
    fix["gravity"] = gravity_vector(*case["gravity"]) if case["gravity"] is not None else [0.0, 0.0]
    if "wall_particles" in case:
        fix["wall_particles"] = case["wall_particles"]
    fix["atoms"] = {
        "radius": [a["radius"] for a in atoms],
        "mass": [a["mass"] for a in atoms],
        "frozen": [a["frozen"] for a in atoms],
        **({"wall": [a["wall"] for a in atoms]} if "wall_particles" in case else {}),
        "x": [[a["x"], a["y"]] for a in atoms],
        "v": [[a["vx"], a["vy"]] for a in atoms],
        "omega_z": [a["wz"] for a in atoms],
    }
    fix["walls"] = [{"style": "yplane", "lo": case["wall"]["lo"]}] if case["wall"] is not None else []
    fix["samples"] = {
        "step": [s for s, _ in sample_frames],
        "x": [xy(d) for _, d in sample_frames],
        "v": [vxy(d) for _, d in sample_frames],
        "omega_z": [list(d["omegaz"]) for _, d in sample_frames],
    }
    if contact is not None:
        fix["contact"] = contact
    fix["input"] = text
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    out = OUT_DIR / f"{name}.json"
    out.write_text(to_json(fix))
    return fix, dense, out, sorted(set(warnings))


# ----------------------------------------------------------------------------------------------
# independent replay (--verify): a plain-Python transcription of SPEC section 2 (gran/hertz/history,
# fix wall/gran hertz/history yplane, fix gravity, fix freeze, fix move linear/wiggle, nve/sphere +
# enforce2d), run from a fixture's initial state and compared with its samples. Needs no LAMMPS.


def _contact(hist, key, dx, dy, radsum, reff, meff, vr, wsum, p, dt, update, wall):
    """One contact, LAMMPS operation order. Returns (F on i, torque arm term) or None if apart."""
    rsq = dx * dx + dy * dy
    apart = rsq > radsum * radsum if wall else rsq >= radsum * radsum
    if apart:
        hist.pop(key, None)
        return None
    r = math.sqrt(rsq)
    rinv = 1.0 / r
    rsqinv = 1.0 / rsq
    vnnr = vr[0] * dx + vr[1] * dy
    vt0 = vr[0] - dx * vnnr * rsqinv
    vt1 = vr[1] - dy * vnnr * rsqinv
    wr3 = wsum * rinv
    gt = p["gamma_t"] if p["dampflag"] else 0.0
    damp = meff * p["gamma_n"] * vnnr * rsqinv
    ccel = p["kn"] * (radsum - r) * rinv - damp
    polyhertz = math.sqrt((radsum - r) * reff)
    ccel *= polyhertz
    vtr0 = vt0 + dy * wr3
    vtr1 = vt1 - dx * wr3
    sh = hist.setdefault(key, [0.0, 0.0])
    if update:
        sh[0] += vtr0 * dt
        sh[1] += vtr1 * dt
    shrmag = math.sqrt(sh[0] * sh[0] + sh[1] * sh[1])
    rsht = (sh[0] * dx + sh[1] * dy) * rsqinv
    if update:
        sh[0] -= rsht * dx
        sh[1] -= rsht * dy
    kt = p["kt"]
    fs0 = -polyhertz * (kt * sh[0] + meff * gt * vtr0)
    fs1 = -polyhertz * (kt * sh[1] + meff * gt * vtr1)
    fs = math.sqrt(fs0 * fs0 + fs1 * fs1)
    fn = p["mu"] * abs(ccel * r)
    if fs > fn:
        if shrmag != 0.0:
            sh[0] = (fn / fs) * (sh[0] + meff * gt * vtr0 / kt) - meff * gt * vtr0 / kt
            sh[1] = (fn / fs) * (sh[1] + meff * gt * vtr1 / kt) - meff * gt * vtr1 / kt
            fs0 *= fn / fs
            fs1 *= fn / fs
        else:
            fs0 = fs1 = 0.0
    return dx * ccel + fs0, dy * ccel + fs1, rinv * (dx * fs1 - dy * fs0)


def replay(fix):
    """Re-integrate a fixture from its initial state; return max |diff| of x, v, omega_z over samples."""
    dt, p, wp = fix["dt"], fix["params"], fix.get("wall_params")
    a = fix["atoms"]
    n = len(a["radius"])
    R, M, frozen = a["radius"], a["mass"], a["frozen"]
    is_wall = a.get("wall", frozen)  # wall particles: never integrated (frozen ones also under fix freeze)
    x = [list(q) for q in a["x"]]
    v = [list(q) for q in a["v"]]
    w = list(a["omega_z"])
    g = fix["gravity"]
    moving = [i for i in range(n) if not is_wall[i]]
    hold = fix.get("wall_particles")
    move = hold["move"] if hold else None
    x_rest = [list(q) for q in a["x"]]
    hist = {}

    def place_walls(step):
        """fix move at the start of step ``step`` (before the forces): wiggle sets x = x0 + A sin(w t) and
        v = A w cos(w t), t = step dt, w = 2 pi / period; linear with velocity (0, 0) leaves them at rest."""
        if move is None or move["style"] != "wiggle":
            return
        om = 2.0 * math.pi / move["period"]
        arg = om * (step * dt)
        sine, cosine = math.sin(arg), math.cos(arg)
        amp = move["amplitude"]
        for j in range(n):
            if is_wall[j]:
                v[j][0], v[j][1] = 0.0 * om * cosine, amp * om * cosine
                x[j][0], x[j][1] = x_rest[j][0] + 0.0 * sine, x_rest[j][1] + amp * sine

    def forces(update):
        f = [[0.0, 0.0] for _ in range(n)]
        t = [0.0] * n
        for i in moving:
            for j in range(n):
                if j == i or (not is_wall[j] and j < i):
                    continue  # each moving-moving pair once, moving-wall pairs from the moving side
                radsum = R[i] + R[j]
                dx = x[i][0] - x[j][0]
                if abs(dx) >= radsum and (i, j) not in hist:
                    continue
                meff = M[i] if frozen[j] else M[i] * M[j] / (M[i] + M[j])
                c = _contact(hist, (i, j), dx, x[i][1] - x[j][1], radsum, R[i] * R[j] / radsum, meff,
                             (v[i][0] - v[j][0], v[i][1] - v[j][1]), R[i] * w[i] + R[j] * w[j], p, dt,
                             update, False)
                if c:
                    f[i][0] += c[0]
                    f[i][1] += c[1]
                    t[i] -= R[i] * c[2]
                    if not is_wall[j]:
                        f[j][0] -= c[0]
                        f[j][1] -= c[1]
                        t[j] -= R[j] * c[2]
        for i in moving:
            for k, wall in enumerate(fix["walls"]):
                c = _contact(hist, ("wall", i, k), 0.0, x[i][1] - wall["lo"], R[i], R[i], M[i], v[i],
                             R[i] * w[i], wp, dt, update, True)
                if c:
                    f[i][0] += c[0]
                    f[i][1] += c[1]
                    t[i] -= R[i] * c[2]
            f[i][0] += M[i] * g[0]
            f[i][1] += M[i] * g[1]
        return f, t

    s = fix["samples"]
    want = {st: k for k, st in enumerate(s["step"])}
    err = [0.0, 0.0, 0.0]

    def compare(step):
        k = want[step]
        for i in range(n):
            err[0] = max(err[0], abs(x[i][0] - s["x"][k][i][0]), abs(x[i][1] - s["x"][k][i][1]))
            err[1] = max(err[1], abs(v[i][0] - s["v"][k][i][0]), abs(v[i][1] - s["v"][k][i][1]))
            err[2] = max(err[2], abs(w[i] - s["omega_z"][k][i]))

    f, t = forces(False)  # LAMMPS setup: no history update
    compare(0)
    for step in range(1, fix["steps"] + 1):
        for i in moving:
            dtf = 0.5 * dt / M[i]
            v[i][0] += dtf * f[i][0]
            v[i][1] += dtf * f[i][1]
            x[i][0] += dt * v[i][0]
            x[i][1] += dt * v[i][1]
            w[i] += 0.5 * dt / 0.4 * t[i] / (R[i] * R[i] * M[i])
        place_walls(step)
        f, t = forces(True)
        for i in moving:
            dtf = 0.5 * dt / M[i]
            v[i][0] += dtf * f[i][0]
            v[i][1] += dtf * f[i][1]
            w[i] += 0.5 * dt / 0.4 * t[i] / (R[i] * R[i] * M[i])
        if step in want:
            compare(step)
    return err


# ----------------------------------------------------------------------------------------------
# sanity summaries


def wall_particles_summary(case, fix, dense):
    """Per grain: its impacts on the wall line (runs of steps touching a wall particle, which sits at y0 + A
    sin(2 pi n dt / P) at step n), grain-grain contact steps, and the final velocity and spin."""
    atoms = case["atoms"]
    grains = [k for k, a in enumerate(atoms) if not a["wall"]]
    walls = [a for a in atoms if a["wall"]]
    move = case["wall_particles"]["move"]
    om = 2.0 * math.pi / move["period"]
    impacts = [0] * len(grains)
    touching = [False] * len(grains)
    pair_steps = 0
    for st, d in dense:
        wy = move["amplitude"] * math.sin(om * (st * DT))
        for k, i in enumerate(grains):
            xi, yi, r = d["x"][k], d["y"][k], atoms[i]["radius"]
            now = any((xi - a["x"]) ** 2 + (yi - a["y"] - wy) ** 2 < (r + a["radius"]) ** 2 for a in walls
                      if abs(xi - a["x"]) < r + a["radius"])
            impacts[k] += now and not touching[k]
            touching[k] = now
        for k in range(len(grains)):
            for q in range(k + 1, len(grains)):
                rs = atoms[grains[k]]["radius"] + atoms[grains[q]]["radius"]
                pair_steps += (d["x"][k] - d["x"][q]) ** 2 + (d["y"][k] - d["y"][q]) ** 2 < rs * rs
    v1, w1 = fix["samples"]["v"][-1], fix["samples"]["omega_z"][-1]
    final = " ".join(f"({v1[i][0]:+.4f},{v1[i][1]:+.4f};{w1[i]:+.3f})" for i in grains)
    return f"wall impacts per grain {impacts}, grain-grain contact steps {pair_steps}; final (vx,vy;w) {final}"


def summary(case, fix, dense):
    name = case["case"]
    s = fix["samples"]
    v0, v1 = s["v"][0], s["v"][-1]
    w1 = s["omega_z"][-1]
    if case["kind"] == "pair":
        c = fix["contact"]
        tc = (c["last_step"] - c["first_step"] + 1) * DT
        if name.startswith("wallparticle_headon"):
            e = -v1[0][0] / v0[0][0]
            return f"COR {e:.6f}  contact steps {c['first_step']}..{c['last_step']} (t_c ~ {tc:.4e})"
        if name.startswith("headon"):
            e = -(v1[1][0] - v1[0][0]) / (v0[1][0] - v0[0][0])
            return f"COR {e:.6f}  contact steps {c['first_step']}..{c['last_step']} (t_c ~ {tc:.4e})"
        return (f"contact {c['first_step']}..{c['last_step']} (t_c ~ {tc:.4e}); final v1=({v1[0][0]:+.5f},"
                f"{v1[0][1]:+.5f}) v2=({v1[1][0]:+.5f},{v1[1][1]:+.5f}) w=({w1[0]:+.4f},{w1[1]:+.4f})")
    if case["kind"] == "wall":
        c = fix["contact"]
        tc = (c["last_step"] - c["first_step"] + 1) * DT
        e = -v1[0][1] / v0[0][1]
        return f"COR {e:.6f}  contact steps {c['first_step']}..{c['last_step']} (t_c ~ {tc:.4e})"
    if case["kind"] == "wall_particles":
        return wall_particles_summary(case, fix, dense)
    R = case["atoms"][0]["radius"]
    g = fix["gravity"]
    if name == "plane_slide":
        later = [d for st, d in dense if st * DT >= 1.0]
        vx = sum(d["vx"][0] for d in later) / len(later)
        wz = sum(d["omegaz"][0] for d in later) / len(later)
        return (f"<vx>(t>=1) = {vx:.6f} = {vx / 1.0:.5f} v0 (5/7 = {5 / 7:.5f}); <-omega R>/<vx> = "
                f"{-wz * R / vx:.5f}; final y = {s['x'][-1][0][1]:.7f}")
    T = fix["steps"] * DT
    x0 = dense[0][1]["x"][0]
    # fit of x(t) = x0 + a t^2/2 over the second half (rolling phase)
    pts = [(st * DT, d["vx"][0]) for st, d in dense if st * DT >= 0.5 * T]
    n = len(pts)
    mt = sum(p[0] for p in pts) / n
    mv = sum(p[1] for p in pts) / n
    a = sum((p[0] - mt) * (p[1] - mv) for p in pts) / sum((p[0] - mt) ** 2 for p in pts)
    gs = g[0]
    gc = -g[1]
    roll = 5.0 / 7.0 * gs
    slip = gs - case["params"]["mu"] * gc
    xf = s["x"][-1][0][0]
    vxf = v1[0][0]
    return (f"final x={xf:.5f} vx={vxf:.5f} -omega R/vx={-w1[0] * R / vxf:.4f}; accel (t>T/2) {a:.5f} "
            f"[rolling 5/7 g sin = {roll:.5f}, sliding g(sin - mu cos) = {slip:.5f}]; moved {xf - x0:.4f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", action="append", help="generate only this case (repeatable)")
    ap.add_argument("--list", action="store_true", help="list case names and exit")
    ap.add_argument("--verify", action="store_true",
                    help="do not run LAMMPS: replay the stored fixtures with the plain-Python transcription "
                         "of SPEC section 2 in this file and report the largest deviations")
    args = ap.parse_args(argv)
    cases = all_cases()
    if args.list:
        for c in cases:
            print(c["case"])
        return 0
    if args.case:
        by_name = {c["case"]: c for c in cases}
        unknown = [n for n in args.case if n not in by_name]
        if unknown:
            sys.exit(f"error: unknown case(s) {unknown}; use --list")
        cases = [by_name[n] for n in args.case]
    if args.verify:
        worst = 0.0
        for case in cases:
            path = OUT_DIR / f"{case['case']}.json"
            if not path.exists():
                print(f"{case['case']:<34s} missing ({path})")
                worst = math.inf
                continue
            ex, ev, ew = replay(json.loads(path.read_text()))
            worst = max(worst, ex, ev, ew)
            print(f"{case['case']:<34s} replay vs LAMMPS: max|dx| {ex:.1e}  max|dv| {ev:.1e}  "
                  f"max|domega| {ew:.1e}", flush=True)
        ok = worst < VERIFY_TOL
        print(f"verify: largest deviation {worst:.1e} ({'OK' if ok else 'FAIL'}, tolerance {VERIFY_TOL:g})")
        return 0 if ok else 1
    lmp = find_lmp()
    version = lammps_version(lmp)
    if version[0] != LAMMPS_DATE:
        print(f"note: LAMMPS is '{version[1]}', fixtures were designed with {LAMMPS_DATE}", file=sys.stderr)
    for case in cases:
        fix, dense, out, warnings = generate(case, lmp, version)
        size = out.stat().st_size / 1024
        line = f"{case['case']:<34s} steps {fix['steps']:>6d}  {size:6.1f} kB  {summary(case, fix, dense)}"
        if warnings:
            line += "  LAMMPS warnings: " + "; ".join(warnings)
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
