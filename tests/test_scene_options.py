"""The scene options for the paper's unstated choices (issue 18): ``readings.wall_mass`` (the m_eff of a
grain-wall-particle contact, warpgran.model.WallMass) and ``readings.outlet`` (how the outlet size L is measured,
warpgran.hopper). The LAMMPS fixtures of both wall-mass readings are in tests/test_lammps.py."""

import sys
from pathlib import Path

import numpy as np
import pytest

import warpgran as wg
from warpgran._reference import ReferenceSimulator, contact_ode
from warpgran.contact import compute_forces
from warpgran.hopper import HopperGeometry, inclined_wall_particles
from warpgran.model import WallMass
from warpgran.pool import build_slots
from warpgran.scene import build_fill, geometry_of, scene_from_text
from warpgran.timestep import _pair_cases, critical_time_step, impact_overlap

from conftest import assert_forces_match_twin, random_pile

ROOT = Path(__file__).parents[1]
PAPER = (ROOT / "scenes" / "hopper_paper.toml").read_text()
SMALL = (ROOT / "scenes" / "hopper_small.toml").read_text()


def with_readings(text: str, **readings) -> str:
    return text + "\n[readings]\n" + "".join(f'{k} = "{v}"\n' for k, v in readings.items())


def wall_batch(seed: int, precision: str, wall_mass: str, *, pair_list=None, gamma_t: float = 300.0,
               worlds: int = 2, grains: int = 12):
    """Per world a random pile (as conftest.random_batch) above a row of four grains pressed into a vibrating line
    of wall particles whose masses differ per particle (0.3 .. 3); side planes, a tangential dashpot."""
    rng = np.random.default_rng(seed)
    mats = wg.MaterialTable(2)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=gamma_t, mu=0.8))
    mats.set(0, 1, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=gamma_t, mu=0.5))
    mats.set(1, 1, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=worlds, gravity=(0.0, -1.0))
    for w in range(worlds):
        pos, rad = random_pile(rng, grains)
        row_r = rng.choice([0.5, 0.6], 4)
        row = np.stack([[0.8, 2.2, 3.6, 5.0], row_r + 0.48 - rng.uniform(0.001, 0.005, 4)], axis=1)
        pos = np.concatenate([row, pos + [0.0, 1.3]])  # the pile clears the row
        rad = np.concatenate([row_r, rad])
        n = len(rad)
        b.add_grains(world=w, positions=pos, radii=rad, velocities=rng.normal(0.0, 0.5, (n, 2)),
                     omega=rng.normal(0.0, 2.0, n), material=0)
        xs = np.arange(0.0, 6.01, 0.25)
        b.add_wall_particles(world=w, positions=np.stack([xs, np.full_like(xs, -0.02)], 1), radii=0.5,
                             masses=rng.uniform(0.3, 3.0, len(xs)), material=1, moving=True)
    b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0), material=1)
    b.add_plane(point=(6.0, 0.0), normal=(-1.0, 0.0), material=1)
    b.set_vibration(amplitude=rng.uniform(0.001, 0.01, worlds), frequency=10.0)
    return b.finalize("cpu", precision=precision, domain=(0.0, -1.0, 6.0, 8.0), pair_list=pair_list,
                      wall_mass=wall_mass)


def one_force_evaluation(model):
    state, control = model.state(), model.control()
    sim = wg.Simulator(model, dt=1e-4, skin=0.15, state=state, control=control)
    sim.request_rebuild()
    compute_forces(model, state, control, sim.neighbors, t=0.0, dt=1e-4, update_history=True)
    return state, control


def wall_touching(model) -> np.ndarray:
    """Whether each grain of the model's initial state overlaps a wall particle (at rest position)."""
    x = model._initial["x"]
    d = np.linalg.norm(x[:, None, :] - model.wall_position_np[None, :, :], axis=-1)
    same = model.grain_world_np[:, None] == model.wall_world_np[None, :]
    return ((d < model.grain_radius_np[:, None] + model.wall_radius_np[None, :] + 0.02) & same).any(axis=1)


# -- readings.wall_mass ------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(3))
def test_wall_particle_mass_in_the_force_matches_the_twin(seed, precision, pair_list):
    """One force evaluation (history from zero) with m_eff = m m_w / (m + m_w) against every wall particle, each
    of its own mass, against the numpy twin; grains away from the wall line get bitwise the force of the frozen
    reading, grains on it another."""
    model = wall_batch(seed, precision, "particle", pair_list=pair_list)
    assert model.features.wall_mass is WallMass.PARTICLE
    state, control = one_force_evaluation(model)
    assert_forces_match_twin(model, state, control, precision)
    frozen = wall_batch(seed, precision, "frozen", pair_list=pair_list)
    f_frozen = one_force_evaluation(frozen)[0].f.numpy()
    f = state.f.numpy()
    near = wall_touching(model)
    assert near.sum() >= 4 and (~near).sum() >= 4
    np.testing.assert_array_equal(f[~near], f_frozen[~near])
    assert (np.abs(f[near] - f_frozen[near]).max(axis=1) > 1e-3 * np.abs(f).max()).sum() >= 2


@pytest.mark.parametrize("seed", range(2))
def test_trajectory_with_the_wall_particle_mass_matches_the_twin(seed, pair_list):
    """200 steps (rebuilds, histories, vibrating walls of per-particle masses, planes), float64, against the
    numpy twin, as tests/test_twins.py does for the frozen reading."""
    model = wall_batch(seed, "float64", "particle", pair_list=pair_list)
    dt = 1e-4
    sim = wg.Simulator(model, dt=dt, skin=0.05)
    ref = ReferenceSimulator(model, model.state(), sim.control, dt)
    sim.run(200)
    for _ in range(200):
        ref.step()
    v_half_ref = ref.v[:, :2] - 0.5 * dt * ref.f[:, :2] / model.grain_mass_np[:, None]
    np.testing.assert_allclose(sim.state.x.numpy(), ref.x[:, :2], rtol=0, atol=1e-11)
    np.testing.assert_allclose(sim.state.v.numpy(), v_half_ref, rtol=0, atol=1e-9)
    assert sim.neighbors.rebuild_count > 2


def test_planes_and_grain_pairs_keep_their_mass():
    """Only grain-wall-particle contacts change: a grain on a flat plane (m_eff = m_grain, fix wall/gran) and a
    grain pair get bitwise the same force in both readings (a wall particle far away compiles the option)."""
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=250.0, mu=0.5))
    out = {}
    for reading in ("frozen", "particle"):
        b = wg.ModelBuilder(materials=mats)
        b.add_grains(world=0, positions=[[0.0, 0.499], [2.0, 3.0], [2.0, 4.098]], radii=[0.5, 0.5, 0.6],
                     velocities=[[0.3, -0.2], [0.1, 0.4], [-0.2, -0.5]], omega=[1.0, -2.0, 0.5])
        b.add_plane(point=(0.0, 0.0), normal=(0.0, 1.0))
        b.add_wall_particles(world=0, positions=[[6.0, 5.0]], radii=0.5)
        model = b.finalize("cpu", domain=(-2.0, -1.0, 7.0, 6.0), wall_mass=reading)
        assert model.features.wall_mass.value == reading
        state, _ = one_force_evaluation(model)
        out[reading] = (state.f.numpy(), state.torque.numpy())
    assert np.abs(out["frozen"][0]).max() > 1.0  # every grain is in contact
    np.testing.assert_array_equal(out["frozen"][0], out["particle"][0])
    np.testing.assert_array_equal(out["frozen"][1], out["particle"][1])


@pytest.mark.parametrize("d, m_w", [(1.0, 1.0), (1.2, 1.0), (1.0, 0.25)])
def test_wall_particle_restitution_against_the_ode(d, m_w):
    """A grain d (m = d^3) hitting a wall particle d_w = 1 head-on at speed 1: the rebound against the ODE
    m delta'' = -sqrt(delta R*)(kn delta + m* gamma_n delta'), inertia m (the wall particle is prescribed) and
    dashpot mass m* = m m_w / (m + m_w) (the frozen reading: m* = m), within velocity Verlet's 0.03 % at dt = 1e-4
    (SPEC §2). d = 1, m_w = 1 is the issue's case: LAMMPS 0.754 frozen, 0.867 with fix move alone."""
    m = d**3
    r_eff = 0.5 * d * 0.5 / (0.5 * d + 0.5)
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.5))
    cor = {}
    for reading in ("frozen", "particle"):
        b = wg.ModelBuilder(materials=mats, gravity=(0.0, 0.0))
        b.add_grains(world=0, positions=[[-(0.5 * d + 0.5 + 2.5e-4), 0.0]], radii=0.5 * d, masses=m,
                     velocities=[[1.0, 0.0]])
        b.add_wall_particles(world=0, positions=[[0.0, 0.0]], radii=0.5, masses=m_w)
        model = b.finalize("cpu", domain=(-3.0, -3.0, 3.0, 3.0), wall_mass=reading)
        sim = wg.Simulator(model, dt=1e-4, skin=0.1, neighbor_capacity=8)
        sim.run(600)
        cor[reading] = -float(sim.state.v.numpy()[0, 0])  # out of contact: v(n - 1/2) = v(n)
    assert cor["frozen"] == pytest.approx(contact_ode(m, r_eff, 1.0)[0], rel=3e-4)
    assert cor["particle"] == pytest.approx(contact_ode(m, r_eff, 1.0, m_damp=m * m_w / (m + m_w))[0], rel=3e-4)
    if (d, m_w) == (1.0, 1.0):
        assert round(cor["frozen"], 3) == 0.754 and round(cor["particle"], 3) == 0.867


def test_wall_mass_defaults_and_checks():
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.paper_wall_contact())
    b = wg.ModelBuilder(materials=mats)
    b.add_grains(world=0, positions=[[0.0, 2.0]], radii=0.5)
    b.add_wall_particles(world=0, positions=[[0.0, 0.0], [0.3, 0.0]], radii=[0.5, 0.6])
    model = b.finalize("cpu")
    assert model.features.wall_mass is WallMass.FROZEN and model.wall_mass is None and model.arrays.wall_mass is None
    np.testing.assert_array_equal(model.wall_mass_np, [1.0, 1.2**3])  # d^3 by default, as a grain's
    particle = b.finalize("cpu", wall_mass=WallMass.PARTICLE)
    np.testing.assert_array_equal(particle.wall_mass.numpy(), [1.0, 1.2**3])
    with pytest.raises(wg.ConfigError, match=r"^wall_mass = 'heavy': allowed values are 'frozen' and 'particle'$"):
        b.finalize("cpu", wall_mass="heavy")
    with pytest.raises(wg.ConfigError, match=r"^wall particle mass\[1\] = 0.0: must be finite and > 0$"):
        b.add_wall_particles(world=0, positions=[[0.0, 0.0], [1.0, 0.0]], radii=0.5, masses=[1.0, 0.0])
    alone = wg.ModelBuilder(materials=mats)
    alone.add_grains(world=0, positions=[[0.0, 2.0]], radii=0.5)
    assert alone.finalize("cpu", wall_mass="particle").features.wall_mass is WallMass.FROZEN  # nothing to compile


def test_the_scene_reading_reaches_the_fill_and_the_vibration_stage():
    scene = scene_from_text(with_readings(SMALL, wall_mass="particle"))
    model, _ = build_fill(scene, seeds=[1])
    slots = build_slots(scene, slots=2, capacity=300)
    for m in (model, slots):
        assert m.features.wall_mass is WallMass.PARTICLE
        np.testing.assert_array_equal(m.wall_mass.numpy(), np.ones(m.wall_particle_count))  # d_w^3 = 1
    default = scene_from_text(SMALL)
    assert default.readings.wall_mass == "frozen" and default.readings.outlet == "surface"
    assert build_slots(default, slots=1, capacity=10).features.wall_mass is WallMass.FROZEN
    thin = scene_from_text(with_readings(SMALL.replace("wall_diameter = 1.0", "wall_diameter = 0.8"),
                                         wall_mass="particle"))
    np.testing.assert_allclose(build_slots(thin, slots=1, capacity=10).wall_mass_np, 0.8**3, rtol=1e-15)


def test_the_critical_step_uses_the_wall_particles_mass():
    """Against a wall particle the dashpot's m* becomes m m_w / (m + m_w) (0.5 for d = 1, 0.633 for d = 1.2),
    the inertia stays the grain's: the impact overlaps are the same, the damping smaller, so the estimate can
    only grow; every other contact is unchanged."""
    frozen = scene_from_text(PAPER)
    particle = scene_from_text(with_readings(PAPER, wall_mass="particle"))
    a, b = list(_pair_cases(frozen)), list(_pair_cases(particle))
    for ca, cb in zip(a, b):
        if ca[7] == "wall":
            m = (2.0 * ca[5]) ** 3
            assert ca[8] == ca[2] == cb[2] == m and cb[8] == pytest.approx(m / (m + 1.0), rel=1e-15)
        else:
            assert ca == cb and ca[8] == ca[2]
    assert impact_overlap(frozen) == impact_overlap(particle)
    assert critical_time_step(particle).dt_crit >= critical_time_step(frozen).dt_crit


# -- readings.outlet ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("reading", ["surface", "centre"])
def test_outlet_free_width_measured_from_the_built_wall_particles(reading):
    """The two lowest inclined-wall particles of a built fill: their surfaces L apart ("surface"), or their centres
    L apart, a free width of L - d_w ("centre"); the lid closes whatever gap there is."""
    scene = scene_from_text(with_readings(SMALL, outlet=reading))
    model, lids = build_fill(scene, seeds=[1])
    L, W, d_w = scene.hopper.outlet, scene.hopper.width, scene.hopper.wall_diameter
    walls = np.setdiff1d(np.flatnonzero(model.wall_world_np == 0), lids)
    x, r = model.wall_position_np[walls], model.wall_radius_np[walls]
    low = x[:, 1] == 0.0
    left, right = x[low & (x[:, 0] < W / 2), 0].max(), x[low & (x[:, 0] > W / 2), 0].min()
    free = right - left - 2.0 * r[0]
    assert free == pytest.approx(L if reading == "surface" else L - d_w, abs=1e-12)
    assert geometry_of(scene).free_width == pytest.approx(free, abs=1e-12)
    if reading == "centre":
        assert right - left == pytest.approx(L, abs=1e-12)
    # the lid: a row of overlapping particles between the two lowest (centres about wall_spacing apart)
    row = np.sort(np.concatenate([[left, right], model.wall_position_np[lids[model.wall_world_np[lids] == 0], 0]]))
    assert np.diff(row).max() < 1.1 * scene.hopper.wall_spacing < d_w


def test_the_default_outlet_geometry_is_the_old_one():
    """"surface" builds the centres the code built before the option, by the same expressions (bitwise)."""
    for L in (2.6, 3.5, 4.2, 4.5):
        g = HopperGeometry(width=20.0, outlet=L)
        assert g.outlet_reading == "surface" and g.free_width == L
        c, h = 0.5 * 20.0, 0.5 * L + 0.5
        assert g.outlet_edges == (c - h, c + h)
        assert geometry_of(scene_from_text(PAPER.replace("outlet = 4.2", f"outlet = {L}"))) == g
    centre = HopperGeometry(width=20.0, outlet=4.2, outlet_reading="centre")
    assert centre.outlet_edges == (10.0 - 2.1, 10.0 + 2.1)
    lowest = inclined_wall_particles(centre)[:, 1] == 0.0
    np.testing.assert_array_equal(np.sort(inclined_wall_particles(centre)[lowest, 0]), [7.9, 12.1])


@pytest.mark.parametrize("readings, match", [
    ({"wall_mass": "heavy"}, r"readings.wall_mass = 'heavy': must be one of 'frozen' or 'particle'$"),
    ({"outlet": "middle"}, r"readings.outlet = 'middle': must be one of 'surface' or 'centre'$"),
    ({"wal_mass": "particle"}, r"readings.wal_mass: unknown key \(allowed: wall_mass, outlet\)$"),
])
def test_invalid_readings_name_the_key_the_value_and_the_allowed(readings, match):
    with pytest.raises(wg.ConfigError, match=match) as err:
        scene_from_text(with_readings(PAPER, **readings))
    assert "\n" not in str(err.value) and str(err.value).startswith("<text>: invalid scene: ")


def test_an_outlet_read_centre_to_centre_must_leave_a_free_width():
    text = with_readings(PAPER.replace("outlet = 4.2", "outlet = 1.0"), outlet="centre")
    with pytest.raises(wg.ConfigError, match=r"hopper.outlet = 1.0 with readings.outlet = 'centre' leaves no free "
                                             r"width: it must exceed hopper.wall_diameter = 1.0") as err:
        scene_from_text(text)
    assert "\n" not in str(err.value)
    assert scene_from_text(PAPER.replace("outlet = 4.2", "outlet = 1.0")).hopper.outlet == 1.0  # surface: fine
    with pytest.raises(wg.ConfigError, match=r"^hopper outlet_reading = 'middle': allowed values are 'surface' and "
                                             r"'centre'$"):
        HopperGeometry(outlet_reading="middle")
    with pytest.raises(wg.ConfigError, match=r"^hopper outlet = 0.9 with outlet_reading = 'centre'"):
        HopperGeometry(outlet=0.9, outlet_reading="centre")


# -- running a part with the other reading (tools/paper_run.py start --set) --------------------------------

def test_paper_run_set_writes_the_reading_into_the_scene():
    sys.path.insert(0, str(ROOT / "tools"))
    import paper_run

    text = paper_run.scene_with(PAPER, ["readings.wall_mass=particle", "readings.outlet=centre"],
                                "scenes/hopper_paper.toml")
    scene = scene_from_text(text)
    assert (scene.readings.wall_mass, scene.readings.outlet) == ("particle", "centre")
    base = scene_from_text(PAPER).model_dump(exclude={"text", "path", "readings"})
    assert scene.model_dump(exclude={"text", "path", "readings"}) == base
    assert text.startswith("# derived from scenes/hopper_paper.toml by tools/paper_run.py --set") and PAPER in text
    again = paper_run.scene_with(text, ["readings.wall_mass=frozen", "hopper.outlet=4.5"], "derived")
    assert scene_from_text(again).readings.wall_mass == "frozen" and scene_from_text(again).hopper.outlet == 4.5
    with pytest.raises(wg.ConfigError, match=r"readings.wall_mass = 'heavy': must be one of"):
        paper_run.scene_with(PAPER, ["readings.wall_mass=heavy"])
    with pytest.raises(ValueError, match=r"must be TABLE.KEY=VALUE"):
        paper_run.scene_with(PAPER, ["wall_mass"])


def test_paper_run_wait_exports_beside_the_start_record_without_replacing_it(tmp_path):
    """``wait --export DIR`` with DIR the run's own folder: its report has a name of its own (progress.json), so
    start's status.json stays readable and the next ``wait`` works (it once failed with KeyError 'started')."""
    import argparse
    import json
    import subprocess

    sys.path.insert(0, str(ROOT / "tools"))
    import paper_run

    ended = subprocess.Popen([sys.executable, "-c", "pass"])  # a run that has ended (and been reaped)
    ended.wait()
    start = {"pid": ended.pid, "command": ["warpgran", "run", "--out", str(tmp_path / "none.h5")], "started": 1.0}
    (tmp_path / paper_run.STATUS).write_text(json.dumps(start))
    (tmp_path / "run.log").write_text("wrote 0 replicas\n")
    for _ in range(2):
        assert paper_run.wait(argparse.Namespace(dir=str(tmp_path), seconds=0.0, export=str(tmp_path))) == 0
        assert json.loads((tmp_path / paper_run.STATUS).read_text()) == start
        progress = json.loads((tmp_path / paper_run.PROGRESS).read_text())
        assert progress["running"] is False and progress["pid"] == ended.pid and progress["results_bytes"] == 0
    assert (tmp_path / "run.log").read_text() == "wrote 0 replicas\n"
    other = tmp_path / "export"
    paper_run.wait(argparse.Namespace(dir=str(tmp_path), seconds=0.0, export=str(other)))
    assert sorted(p.name for p in other.iterdir()) == ["progress.json", "run.log"]
