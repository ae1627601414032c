"""Scene files: validated on load (errors name the key), and every scene in scenes/ runs a few hundred steps."""

from pathlib import Path

import numpy as np
import pytest

import warpgran as wg
from warpgran.scene import build_fill, load_scene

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
    (("[hopper]", "[hopper]\nwidht = 3.0"), r"hopper.widht = 3.0: Extra inputs are not permitted"),
    (("outlet = 4.2", "outlet = -1.0"), r"hopper.outlet = -1.0: Input should be greater than 0"),
    (("mu = 0.8", "mu = -0.8"), r"materials.grain_grain.mu = -0.8: Input should be greater than or equal to 0"),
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
    with pytest.raises(wg.ConfigError, match=match):
        load_scene(bad)


def test_not_toml(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(wg.ConfigError, match="not valid TOML"):
        load_scene(bad)
