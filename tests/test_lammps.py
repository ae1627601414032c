"""warpgran against LAMMPS gran/hertz/history trajectories (fixtures from tools/lammps_fixtures.py)."""

import numpy as np
import pytest

import warpgran as wg

from lammps_cases import build, cases, lammps_samples, load, run_samples, wall_reading

# float64 runs the same algorithm operation by operation in LAMMPS's order: measured agreement is bitwise or
# within a few ulps (<= 5e-16 relative) on every case, so 1e-12 relative is asserted (the bound is
# 1e-6). float32 keeps ~7 digits of positions, of which the overlap cancels ~2-3; mixed forms the overlap from
# float64 positions but computes the force in float32, whose ~7 digits the overlap still cancels ~2-3 of.
TOL = {"float64": 1e-12, "float32": 3e-3, "mixed": 3e-3}


def assert_final_state_matches(fx, got, ref, precision):
    """The collision tests' check: final velocities and spins within TOL, positions within TOL integrated over
    the run."""
    speed = max(np.abs(np.array(fx["atoms"]["v"])).max(), 1e-2)
    spin = max(np.abs(ref["omega_z"]).max(), speed)
    tol = TOL[precision]
    np.testing.assert_allclose(got["v"][-1], ref["v"][-1], rtol=tol, atol=tol * speed)
    np.testing.assert_allclose(got["omega_z"][-1], ref["omega_z"][-1], rtol=tol, atol=tol * spin)
    # positions: the velocity tolerance integrated over the run, plus half an ulp of rounding per drift
    eps = np.finfo(wg.Precision.parse(precision).position_numpy).eps / 2
    x_tol = tol * speed * fx["dt"] * fx["steps"] + fx["steps"] * eps * np.abs(ref["x"]).max()
    np.testing.assert_allclose(got["x"], ref["x"], rtol=0, atol=x_tol)


@pytest.mark.parametrize("case", cases("headon_") + cases("oblique_"))
def test_collision_final_state_matches_lammps(case, precision):
    fx = load(case)
    got, free = run_samples(fx, precision)
    assert_final_state_matches(fx, got, lammps_samples(fx, free), precision)


@pytest.mark.parametrize("case", cases("wallparticle_headon_"))
def test_wall_particle_impact_matches_lammps_in_both_readings(case, precision):
    """A grain (d = 1 or 1.2) hitting one wall particle head-on at speed 1: under ``fix freeze`` (warpgran's
    readings.wall_mass = "frozen") and under ``fix move`` alone ("particle", m_eff = m m_w / (m + m_w)). LAMMPS's
    rebounds: 0.754465 / 0.867317 (d = 1), 0.673430 / 0.862969 (d = 1.2)."""
    fx = load(case)
    model, free = build(fx, precision)
    assert model.features.wall_mass.value == wall_reading(fx) == ("frozen" if case.endswith("_freeze") else "particle")
    got, free = run_samples(fx, precision)
    ref = lammps_samples(fx, free)
    assert_final_state_matches(fx, got, ref, precision)
    cor = -got["v"][-1][0][0] / fx["atoms"]["v"][0][0]
    assert cor == pytest.approx(-ref["v"][-1][0][0] / fx["atoms"]["v"][0][0], rel=TOL[precision])


@pytest.mark.parametrize("case", cases("wallparticle_vibrated_"))
def test_grains_on_vibrated_wall_particles_match_lammps(case):
    """Three spinning grains thrown obliquely onto a line of 41 wall particles vibrating as the hopper's walls
    (``fix move wiggle``, f = 10, Gamma = 14), with friction, gravity and grain-grain contacts, 2e4 steps, float64:
    under ``fix freeze`` + ``fix move`` ("frozen") and under ``fix move`` alone ("particle", also with a
    tangential dashpot, gamma_t = 250). The trajectories agree with LAMMPS's as the rolling cases do."""
    assert_trajectory_matches_lammps(load(case))


def test_vibrated_fixtures_move_their_walls_by_warpgrans_law():
    """The LAMMPS wall particles of the vibrated cases sit where warpgran's motion law (warpgran.walls) puts them:
    y0 + A sin(2 pi f n dt), v_y = 2 pi f A cos(2 pi f n dt), f = 1/period (2 pi f and LAMMPS's 2 pi / period are
    the same double), and the two readings differ (the option changes the physics)."""
    import math

    finals = {}
    for case in cases("wallparticle_vibrated_"):
        fx = load(case)
        move = fx["wall_particles"]["move"]
        wall = np.array(fx["atoms"]["wall"])
        om = 2.0 * math.pi * (1.0 / move["period"])
        assert om == 2.0 * math.pi / move["period"]
        s = fx["samples"]
        y0 = np.array(fx["atoms"]["x"])[wall, 1]
        for k, n in enumerate(s["step"][1:], start=1):
            phase = om * (n * fx["dt"])
            np.testing.assert_array_equal(np.array(s["x"][k])[wall, 1], y0 + move["amplitude"] * math.sin(phase))
            np.testing.assert_array_equal(np.array(s["v"][k])[wall, 1], move["amplitude"] * om * math.cos(phase))
        finals[case] = np.array(s["v"][-1])[~wall]
    assert np.abs(finals["wallparticle_vibrated_freeze"] - finals["wallparticle_vibrated_move"]).max() > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("case", cases("incline_particles_") + cases("plane_"))
def test_rolling_trajectories_match_lammps(case):
    """A grain rolling/sliding over a line of wall particles or on a flat wall: 2e4-3e4 steps, float64."""
    assert_trajectory_matches_lammps(load(case))


def assert_trajectory_matches_lammps(fx):
    """Every sample of a float64 run of fixture ``fx`` within 1e-12 of LAMMPS's (positions, velocities, spins)."""
    got, free = run_samples(fx, "float64")
    ref = lammps_samples(fx, free)
    for key in ("x", "v", "omega_z"):
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=1e-12)
