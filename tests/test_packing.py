"""The settled-packing files of tools/data have one owner, tools/packing.py: its loader builds the hopper geometry
from the file's own fields, and refuses in one line a file that lacks a field or disagrees with the caller."""

import dataclasses
import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

from warpgran import hopper as hp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import packing  # noqa: E402

ODD = hp.HopperGeometry(width=14.0, outlet=3.0, angle=60.0, wall_diameter=0.8, wall_spacing=0.2,
                        outlet_reading="centre")
"""A geometry whose every field differs from HopperGeometry's defaults."""


def grains():
    """Three grains high above any wall of ODD."""
    return np.array([[5.0, 30.0], [7.0, 30.0], [9.0, 30.0]]), np.array([0.5, 0.6, 0.5])


def one_line_refusal(call) -> str:
    with pytest.raises(SystemExit) as err:
        call()
    message = str(err.value.code)
    assert "\n" not in message
    return message


def test_the_stored_hopper_packing_keeps_the_arrays_the_cpu_check_was_made_from():
    """hopper_settled_1600.npz had outlet_reading added (np.load + np.savez of the same arrays); the arrays are
    bit-identical to the file's first version (c5adbdd), which tools/data/cpu_check_2worlds_400steps.npz was made
    from, and the reading is the one hopper.py had then (surface to surface)."""
    got = packing.load_packing()
    assert got.geometry == hp.HopperGeometry(width=20.0, outlet=4.2, angle=45.0, wall_diameter=1.0,
                                             wall_spacing=0.25, outlet_reading="surface")
    assert hashlib.sha256(got.x.tobytes()).hexdigest()[:16] == "43c0eedfe4d6f06d"
    assert hashlib.sha256(got.radius.tobytes()).hexdigest()[:16] == "b16ef0c4814999cb"
    assert got.x.dtype == got.radius.dtype == np.float64 and got.x.shape == (1600, 2)
    assert got.time == 60.0 and got.ke_per_grain < 1e-5


def test_the_geometry_comes_from_the_files_fields(tmp_path):
    """A file written field by field (not through save_packing) with every geometry field off its default: the
    loader's geometry is the file's, and the engine benchmark's build puts the walls where that geometry says."""
    path = tmp_path / "odd.npz"
    x, r = grains()
    np.savez(path, x=x, radius=r, **dataclasses.asdict(ODD), time=1.0, ke_per_grain=2.0)
    got = packing.load_packing(path)
    assert got.geometry == ODD
    assert (got.time, got.ke_per_grain) == (1.0, 2.0)
    np.testing.assert_array_equal(got.x, x)

    import bench_engine

    model = bench_engine.build(got, 1, "cpu", "float64")
    walls = np.concatenate([hp.inclined_wall_particles(ODD), hp.lid_wall_particles(ODD)])
    np.testing.assert_allclose(model.wall_position_np, walls)
    np.testing.assert_allclose(model.wall_radius_np, 0.4)
    assert model.plane_point_np[1][0] == 14.0


def test_save_and_load_round_trip(tmp_path):
    path = tmp_path / "p.npz"
    x, r = grains()
    packing.save_packing(path, x=x, radius=r, geometry=ODD, time=3.0, ke_per_grain=1e-9)
    got = packing.load_packing(path, width=14.0, outlet_reading="centre")
    assert got.geometry == ODD and got.time == 3.0 and got.ke_per_grain == 1e-9
    with np.load(path) as f:
        assert set(f.files) == set(packing.HOPPER_FIELDS)


@pytest.mark.parametrize("field", ["outlet_reading", "angle", "x", "ke_per_grain"])
def test_a_file_missing_a_field_is_refused_in_one_line(tmp_path, field):
    path = tmp_path / "old.npz"
    x, r = grains()
    fields = {"x": x, "radius": r, **dataclasses.asdict(ODD), "time": 1.0, "ke_per_grain": 0.0}
    del fields[field]
    np.savez(path, **fields)
    message = one_line_refusal(lambda: packing.load_packing(path))
    assert str(path) in message and f"no {field}" in message


def test_a_stored_field_that_differs_from_the_callers_is_refused_in_one_line(tmp_path):
    path = tmp_path / "p.npz"
    x, r = grains()
    packing.save_packing(path, x=x, radius=r, geometry=ODD, time=0.0, ke_per_grain=0.0)
    message = one_line_refusal(lambda: packing.load_packing(path, width=20.0))
    assert "stored width = 14.0" in message and "20.0" in message
    message = one_line_refusal(lambda: packing.load_packing(path, outlet_reading="surface"))
    assert "outlet_reading" in message
    with pytest.raises(TypeError, match="widht"):
        packing.load_packing(path, widht=14.0)


def test_a_stored_geometry_out_of_range_or_bad_shapes_are_refused_in_one_line(tmp_path):
    path = tmp_path / "p.npz"
    x, r = grains()
    np.savez(path, x=x, radius=r, **{**dataclasses.asdict(ODD), "angle": 95.0}, time=0.0, ke_per_grain=0.0)
    assert "angle" in one_line_refusal(lambda: packing.load_packing(path))
    np.savez(path, x=x, radius=r[:2], **dataclasses.asdict(ODD), time=0.0, ke_per_grain=0.0)
    assert "shape" in one_line_refusal(lambda: packing.load_packing(path))
    path.write_text("not a zip file")
    assert "not a readable" in one_line_refusal(lambda: packing.load_packing(path))


def test_the_pile_is_built_in_its_stored_width(tmp_path):
    """The stored pile's width is the one --make-pile uses today; a pile of another width is built in its own."""
    import bench_cpu_lammps as bench

    stored = packing.load_pile()
    assert stored.width == bench.PILE_WIDTH == 40.0 and stored.x.shape == (2000, 2)
    path = tmp_path / "pile.npz"
    x, r = grains()
    packing.save_pile(path, x=x, radius=r, width=12.0, time=0.0, ke_per_grain=0.0)
    model = bench.build_pile(packing.load_pile(path), "cpu", "float64")
    assert model.plane_point_np[2][0] == 12.0
    np.savez(path, x=x, radius=r, time=0.0, ke_per_grain=0.0)
    assert "no width" in one_line_refusal(lambda: packing.load_pile(path))


def test_no_tool_or_test_reads_or_writes_a_packing_file_itself():
    """np.load and np.savez appear outside tools/packing.py only for the GPU check fixture
    (bench_engine.CPU_REFERENCE, a format of its own) and in bench_cpu_ab's worker for a base commit from before
    tools/packing.py (whose builders take the npz file itself)."""
    sources = [p for p in (ROOT / "tools").glob("*.py") if p.name != "packing.py"] + [ROOT / "tests" / "conftest.py"]
    lines = [f"{p.name}: {line.strip()}" for p in sources for line in p.read_text().splitlines()
             if ("np.load(" in line or "np.savez" in line) and "CPU_REFERENCE" not in line]
    assert lines == ["bench_cpu_ab.py: packing = np.load(bench.PILE if name == \"pile\" else bench_engine.PACKING)"]
