"""Build warpgran runs from the LAMMPS fixtures in tests/fixtures/lammps (see its README)."""

import json
from pathlib import Path

import numpy as np

import warpgran as wg
from warpgran.integrate import full_step

FIXTURES = Path(__file__).parent / "fixtures" / "lammps"


def load(case: str) -> dict:
    return json.loads((FIXTURES / f"{case}.json").read_text())


def cases(prefix: str) -> list[str]:
    return sorted(p.stem for p in FIXTURES.glob(f"{prefix}*.json"))


def _params(p: dict) -> wg.ContactParameters:
    gamma_t = p["gamma_t"] if p["dampflag"] else 0.0
    return wg.ContactParameters(kn=p["kn"], kt=p["kt"], gamma_n=p["gamma_n"], gamma_t=gamma_t, mu=p["mu"])


def wall_reading(fx: dict) -> str:
    """warpgran's ``wall_mass`` reading of a fixture's wall particles: "frozen" under LAMMPS ``fix freeze`` (every
    case without a ``wall_particles`` entry), "particle" under ``fix move`` alone."""
    hold = fx.get("wall_particles")
    return "frozen" if hold is None or hold["freeze"] else "particle"


def build(fx: dict, precision: str = "float64", device: str = "cpu"):
    """Model of a fixture: free atoms are grains (material 0), wall atoms (``atoms.wall``, by default the frozen
    ones) wall particles (material 1) with the fixture's masses and reading (:func:`wall_reading`), vibrating as
    ``fix move wiggle`` moves them (y0 + A sin(2 pi t / P): amplitude A, frequency 1/P), a ``yplane`` wall/gran a
    flat wall (material 2 with the wall's own parameters)."""
    mats = wg.MaterialTable(3)
    pair = _params(fx["params"])
    wall = _params(fx["wall_params"]) if "wall_params" in fx else pair
    mats.set(0, 0, pair)
    mats.set(0, 1, pair)
    mats.set(1, 1, pair)
    mats.set(0, 2, wall)
    mats.set(1, 2, wall)
    mats.set(2, 2, wall)
    a = fx["atoms"]
    wall = np.array(a.get("wall", a["frozen"]), dtype=bool)
    x = np.array(a["x"])
    b = wg.ModelBuilder(materials=mats, gravity=tuple(fx["gravity"]))
    free = np.flatnonzero(~wall)
    b.add_grains(world=0, positions=x[free], radii=np.array(a["radius"])[free], masses=np.array(a["mass"])[free],
                 velocities=np.array(a["v"])[free], omega=np.array(a["omega_z"])[free], material=0)
    move = (fx.get("wall_particles") or {}).get("move")
    moving = move is not None and move["style"] == "wiggle"
    if move is not None and not moving:
        assert move["style"] == "linear" and move["velocity"] == [0.0, 0.0]  # at rest
    if wall.any():
        b.add_wall_particles(world=0, positions=x[wall], radii=np.array(a["radius"])[wall],
                             masses=np.array(a["mass"])[wall], material=1, moving=moving)
    if moving:
        b.set_vibration(amplitude=move["amplitude"], frequency=1.0 / move["period"])
    for w in fx["walls"]:
        assert w["style"] == "yplane"
        b.add_plane(point=(0.0, w["lo"]), normal=(0.0, 1.0), material=2)
    lo = x.min(axis=0) - 3.0
    hi = x.max(axis=0) + 3.0
    return b.finalize(device, precision=precision, domain=(lo[0], lo[1], hi[0], hi[1]),
                      wall_mass=wall_reading(fx)), free


def run_samples(fx: dict, precision: str = "float64", skin: float = 0.1):
    """Run the fixture's steps; return the samples of the free atoms at the fixture's sample steps
    (x, v, omega_z at full steps, as LAMMPS dumps them) and the steps at which any grain touched."""
    model, free = build(fx, precision)
    dt = fx["dt"]
    sim = wg.Simulator(model, dt=dt, skin=skin, neighbor_capacity=48)
    out = {"x": [], "v": [], "omega_z": []}
    for n in fx["samples"]["step"]:
        # full-step values at step n need the force of step n, computed by the launch after x(n)
        sim.run(n + 1 - sim.steps)
        snap = full_step(model, sim.state, dt)
        for k in out:
            out[k].append(snap["x" if k == "x" else ("v" if k == "v" else "omega")])
    return {k: np.array(v) for k, v in out.items()}, free


def lammps_samples(fx: dict, free) -> dict:
    s = fx["samples"]
    return {"x": np.array(s["x"])[:, free], "v": np.array(s["v"])[:, free], "omega_z": np.array(s["omega_z"])[:, free]}
