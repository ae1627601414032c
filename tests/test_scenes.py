"""Scene files: validated on load (errors name the key), and every scene in scenes/ runs a few hundred steps."""

import re
from pathlib import Path

import numpy as np
import pytest

import warpgran as wg
from warpgran.scene import build_fill, load_scene, scene_from_text, with_outlet

SCENES = sorted((Path(__file__).parents[1] / "scenes").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_every_scene_loads_and_runs(path):
    scene = load_scene(path)
    assert scene.text == path.read_text() and scene.name == path.stem
    model, lids = build_fill(scene, seeds=[1, 2])
    assert len(lids) > 0 and (model.wall_position_np[lids, 1] == 0.0).all()
    n = np.bincount(model.grain_world_np)
    assert (n > 50).all()
    r = model.grain_radius_np
    assert set(np.unique(2 * r).round(6)) == set(np.round(scene.grains.diameters, 6))
    np.testing.assert_allclose(model.grain_mass_np, (2 * r) ** 3)
    # the fill leaves no two grains closer than the largest diameter (LAMMPS delete_atoms overlap semantics)
    x0 = model._initial["x"]
    for w in range(2):
        p = x0[model.grain_world_np == w]
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 1e9
        assert d.min() >= max(scene.grains.diameters)
    sim = wg.Simulator(model, dt=scene.numerics.dt, skin=scene.numerics.skin,
                       neighbor_capacity=scene.numerics.neighbor_capacity)
    sim.run(300)
    x = sim.state.x.numpy()
    assert np.isfinite(x).all()
    assert (x[:, 0] > 0).all() and (x[:, 0] < scene.hopper.width).all()


def test_paper_scene_has_the_paper_values():
    s = load_scene(Path(__file__).parents[1] / "scenes" / "hopper_paper.toml")
    assert (s.hopper.width, s.hopper.outlet, s.hopper.angle, s.hopper.wall_spacing) == (20.0, 4.2, 45.0, 0.25)
    assert s.materials.grain_grain.mu == 0.8 and s.materials.grain_wall.mu == 0.5
    assert s.materials.grain_grain.kt == pytest.approx(2e5 * 2 / 7, rel=1e-15)
    assert s.vibration.gamma == [2.8, 5.6, 8.4, 11.2, 14.0]
    assert s.vibration.amplitude(14.0) == pytest.approx(14.0 * 2**0.5 / (20 * np.pi) ** 2)
    model, _ = build_fill(s, seeds=[3])
    assert 1500 <= model.grain_count <= 1700  # the paper: 1550-1650 grains from 50000 candidates


@pytest.mark.parametrize("edit,match", [
    (("[hopper]", "[hopper]\nwidht = 3.0"),
     r"hopper.widht: unknown key \(allowed: width, outlet, angle, wall_diameter, wall_spacing\)"),
    (("outlet = 4.2", "outlet = -1.0"), r"hopper.outlet = -1.0: must be > 0$"),
    (("mu = 0.8", "mu = -0.8"), r"materials.grain_grain.mu = -0.8: must be >= 0$"),
    (("width = 20.0", 'width = "20"'), r"hopper.width = '20': must be a number, not a string"),
    (("candidates = 50000", "candidates = true"), r"grains.candidates = True: must be an integer, not a boolean"),
    (('precision = "float64"', 'precision = "float16"'), r"numerics.precision = 'float16'"),
    (("skin = 0.2", "skin = 0.001"), r"numerics.skin = 0.001 must exceed the largest vibration amplitude"),
    (("diameters = [1.0, 1.2]", "diameters = [1.0, 0.0]"), r"grains.diameters .*must be finite and > 0"),
    (("clog_time_max = 200.0", "clog_time_max = 10.0"), r"clog_time_max = 10.0 must be >= clog_time = 20.0"),
])
def test_invalid_scenes_name_the_key(tmp_path, edit, match):
    text = (Path(__file__).parents[1] / "scenes" / "hopper_paper.toml").read_text()
    assert edit[0] in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(wg.ConfigError, match=match) as err:
        load_scene(bad)
    assert "\n" not in str(err.value)


def test_not_toml(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(wg.ConfigError, match="not valid TOML"):
        load_scene(bad)


PAPER = Path(__file__).parents[1] / "scenes" / "hopper_paper.toml"


def paper_with(old, new):
    text = PAPER.read_text()
    assert old in text
    return text.replace(old, new, 1)


def test_missing_outlet_and_missing_hopper_are_refused():
    with pytest.raises(wg.ConfigError, match=r"^<text>: invalid scene: hopper.outlet: required key missing$"):
        scene_from_text(paper_with("outlet = 4.2", ""))
    no_hopper = "\n".join(line for line in PAPER.read_text().splitlines()
                          if not line.startswith(("[hopper]", "width", "outlet", "angle", "wall_")))
    with pytest.raises(wg.ConfigError, match=r"hopper: required table missing \(required keys: hopper.width, "
                                             r"hopper.outlet\)"):
        scene_from_text(no_hopper)


@pytest.mark.parametrize("dt,steps", [("3e-4", "333.333"), ("0.004", "25")])
def test_dt_must_make_a_period_an_even_number_of_steps(dt, steps):
    with pytest.raises(wg.ConfigError, match=rf"numerics.dt = {float(dt)!r}: one vibration period 1/\(f dt\) is "
                                             rf"{steps} steps .* nearest allowed dt = ") as err:
        scene_from_text(paper_with("dt = 1.0e-4", f"dt = {dt}"))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("dt", [1e-4, 5e-5, 2.5e-4])  # 1000, 2000 and 400 steps per period at f = 10
def test_dt_of_an_even_period_is_accepted(dt):
    assert scene_from_text(paper_with("dt = 1.0e-4", f"dt = {dt!r}")).numerics.dt == dt


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_nan_and_inf_are_refused(value):
    with pytest.raises(wg.ConfigError, match=rf"numerics.dt = {float(value)!r}: must be finite"):
        scene_from_text(paper_with("dt = 1.0e-4", f"dt = {value}"))
    with pytest.raises(wg.ConfigError, match=r"vibration.gamma\[1\] = .*: must be finite"):
        scene_from_text(paper_with("gamma = [2.8, 5.6", f"gamma = [2.8, {value}"))


def test_missing_key_message_is_one_line_without_the_parent_table():
    with pytest.raises(wg.ConfigError) as err:
        scene_from_text(paper_with("kn = 2.0e5\n", ""))
    msg = str(err.value)
    assert msg == "<text>: invalid scene: materials.grain_grain.kn: required key missing"
    with pytest.raises(wg.ConfigError) as err:
        scene_from_text(paper_with("outlet = 4.2", "outlet = -1.0").replace("kn = 2.0e5\n", "", 1))
    assert str(err.value) == ("<text>: invalid scene: hopper.outlet = -1.0: must be > 0; "
                              "materials.grain_grain.kn: required key missing")


def test_a_scalar_for_a_table_and_reserved_keys_are_refused():
    with pytest.raises(wg.ConfigError, match=r"hopper = 3: must be a table, not an integer"):
        scene_from_text(paper_with("[hopper]", "hopper = 3\n[old_hopper]"))
    with pytest.raises(wg.ConfigError, match=r"^<text>: invalid scene: text: unknown key \(allowed: name, hopper,"):
        scene_from_text(paper_with('name = "hopper_paper"', 'name = "hopper_paper"\ntext = "x"'))


def test_default_precision_is_float64():
    assert scene_from_text(paper_with('precision = "float64"', "")).numerics.precision == "float64"


def test_unreadable_files_are_one_line_config_errors(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"name = \"\xff\xfe\"\n")
    for path, match in [(tmp_path / "none.toml", "no such file"), (tmp_path, "is a directory"),
                        (binary, "not a text file")]:
        with pytest.raises(wg.ConfigError, match=f"^{re.escape(str(path))}: {match}") as err:
            load_scene(path)
        assert "\n" not in str(err.value)


def test_with_outlet_uses_the_same_messages():
    scene = load_scene(PAPER)
    assert with_outlet(scene, 3.5).hopper.outlet == 3.5
    with pytest.raises(wg.ConfigError, match=r"invalid scene: hopper: outlet = 19.0 plus two wall particles"):
        with_outlet(scene, 19.0)
    with pytest.raises(wg.ConfigError, match=r"invalid scene: hopper.outlet = nan: must be finite"):
        with_outlet(scene, float("nan"))


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_vibration_amplitude_is_the_formula_bit_for_bit(path):
    """A = Gamma sqrt(2) / (2 pi f)^2 evaluated as written: a formula equal in exact arithmetic but not in
    rounding (dividing by w twice) moved the wall motion by one ulp at Gamma = 14 and one small-scene replica's
    unclogging from 105 to 102 periods; runs must stay bitwise those of earlier versions."""
    import math

    v = load_scene(path).vibration
    for g in v.gamma + [2.8, 5.6, 8.4, 11.2, 14.0]:
        assert v.amplitude(g) == g * math.sqrt(2.0) / (2.0 * math.pi * v.frequency) ** 2
