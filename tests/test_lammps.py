"""warpgran against LAMMPS gran/hertz/history trajectories (fixtures from tools/lammps_fixtures.py)."""

import numpy as np
import pytest

import warpgran as wg

from lammps_cases import cases, lammps_samples, load, run_samples

# float64 runs the same algorithm operation by operation in LAMMPS's order: measured agreement is bitwise or
# within a few ulps (<= 5e-16 relative) on every case, so 1e-12 relative is asserted (the bound is
# 1e-6). float32 keeps ~7 digits of positions, of which the overlap cancels ~2-3; mixed forms the overlap from
# float64 positions but computes the force in float32, whose ~7 digits the overlap still cancels ~2-3 of.
TOL = {"float64": 1e-12, "float32": 3e-3, "mixed": 3e-3}


@pytest.mark.parametrize("case", cases("headon_") + cases("oblique_"))
def test_collision_final_state_matches_lammps(case, precision):
    fx = load(case)
    got, free = run_samples(fx, precision)
    ref = lammps_samples(fx, free)
    speed = max(np.abs(np.array(fx["atoms"]["v"])).max(), 1e-2)
    spin = max(np.abs(ref["omega_z"]).max(), speed)
    tol = TOL[precision]
    np.testing.assert_allclose(got["v"][-1], ref["v"][-1], rtol=tol, atol=tol * speed)
    np.testing.assert_allclose(got["omega_z"][-1], ref["omega_z"][-1], rtol=tol, atol=tol * spin)
    # positions: the velocity tolerance integrated over the run, plus half an ulp of rounding per drift
    eps = np.finfo(wg.Precision.parse(precision).position_numpy).eps / 2
    x_tol = tol * speed * fx["dt"] * fx["steps"] + fx["steps"] * eps * np.abs(ref["x"]).max()
    np.testing.assert_allclose(got["x"], ref["x"], rtol=0, atol=x_tol)


@pytest.mark.slow
@pytest.mark.parametrize("case", cases("incline_particles_") + cases("plane_"))
def test_rolling_trajectories_match_lammps(case):
    """A grain rolling/sliding over a line of wall particles or on a flat wall: 2e4-3e4 steps, float64."""
    fx = load(case)
    got, free = run_samples(fx, "float64")
    ref = lammps_samples(fx, free)
    np.testing.assert_allclose(got["x"], ref["x"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got["v"], ref["v"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got["omega_z"], ref["omega_z"], rtol=0, atol=1e-12)
