"""Bad input is refused before anything runs, with a message naming the item, the value and what is allowed;
a capacity overflow on the device becomes a clear error."""

import numpy as np
import pytest

import warpgran as wg


def materials():
    m = wg.MaterialTable(1)
    m.set(0, 0, wg.paper_grain_contact())
    return m


def builder():
    b = wg.ModelBuilder(materials=materials())
    b.add_grain(x=1.0, y=1.0, radius=0.5)
    return b


@pytest.mark.parametrize("radius", [-0.5, 0.0, float("nan")])
def test_bad_radius(radius):
    with pytest.raises(wg.ConfigError, match=r"grain radius\[0\] = .*must be finite and > 0"):
        wg.ModelBuilder(materials=materials()).add_grain(x=0.0, y=0.0, radius=radius)


@pytest.mark.parametrize("field,value", [("mu", -0.1), ("kn", 0.0), ("gamma_n", -1.0), ("kt", float("inf"))])
def test_bad_contact_parameters(field, value):
    kw = dict(kn=2e5, kt=5e4, gamma_n=500.0, gamma_t=0.0, mu=0.5)
    kw[field] = value
    with pytest.raises(wg.ConfigError, match=f"{field} = {value}"):
        wg.ContactParameters(**kw)


@pytest.mark.parametrize("dt", [0.0, -1e-4, float("nan")])
def test_bad_dt(dt):
    model = builder().finalize("cpu")
    with pytest.raises(wg.ConfigError, match=r"dt = .*must be finite and > 0"):
        wg.Simulator(model, dt=dt)


@pytest.mark.parametrize("kw,match", [({"neighbor_capacity": 0}, "neighbour capacity = 0"),
                                      ({"skin": 0.0}, "skin = 0.0"),
                                      ({"graph_steps": 3}, "graph_steps = 3")])
def test_bad_capacities(kw, match):
    model = builder().finalize("cpu")
    with pytest.raises(wg.ConfigError, match=match):
        wg.Simulator(model, dt=1e-4, **kw)


def test_unknown_material_id():
    with pytest.raises(wg.ConfigError, match=r"grain material id = 3: unknown; allowed ids are 0..0"):
        wg.ModelBuilder(materials=materials()).add_grain(x=0.0, y=0.0, radius=0.5, material=3)
    with pytest.raises(wg.ConfigError, match=r"plane material id = 1"):
        builder().add_plane(point=(0, 0), normal=(0, 1), material=1)


def test_missing_material_pair():
    m = wg.MaterialTable(2)
    m.set(0, 0, wg.paper_grain_contact())
    b = wg.ModelBuilder(materials=m)
    b.add_grain(x=1.0, y=1.0, radius=0.5)
    with pytest.raises(wg.ConfigError, match=r"material pair \(0, 1\) were never set"):
        b.finalize("cpu")


def test_unknown_world():
    with pytest.raises(wg.ConfigError, match=r"world id = 2: allowed ids are 0..0"):
        wg.ModelBuilder(materials=materials()).add_grain(world=2, x=0.0, y=0.0, radius=0.5)


def test_grain_behind_plane():
    b = builder()
    b.add_plane(point=(1.2, 0.0), normal=(1.0, 0.0))
    with pytest.raises(wg.ConfigError, match=r"grain 0 .* overlaps plane 0 by 0.7, more than its radius 0.5"):
        b.finalize("cpu")


def test_grain_deep_in_wall_particle():
    b = builder()
    b.add_wall_particles(world=0, positions=[[1.0, 0.6]], radii=0.5)
    with pytest.raises(wg.ConfigError, match=r"grain 0 overlaps wall particle 0 by 0.6, more than its radius 0.5"):
        b.finalize("cpu")


def test_vibration_must_fit_in_skin():
    b = builder()
    b.add_wall_particles(world=0, positions=[[1.0, -0.2]], radii=0.5, moving=True)
    b.set_vibration(amplitude=0.2, frequency=10.0)
    sim = wg.Simulator(b.finalize("cpu"), dt=1e-4, skin=0.1)
    with pytest.raises(wg.ConfigError,
                       match=r"vibration amplitude of world 0 = 0.2: must be smaller than the neighbour skin 0.1"):
        sim.run(1)


def test_bad_vibration_lengths():
    b = wg.ModelBuilder(materials=materials(), world_count=3)
    with pytest.raises(wg.ConfigError,
                       match=r"vibration amplitude: length 2 given; allowed lengths are 1 and world_count = 3"):
        b.set_vibration(amplitude=[1e-3, 2e-3], frequency=10.0)
    with pytest.raises(wg.ConfigError, match=r"vibration frequency = -1.0: allowed range"):
        b.set_vibration(amplitude=1e-3, frequency=-1.0)


def test_vibration_start_is_a_whole_step():
    # the start is a step index (warpgran.walls counts the phase in whole steps since it), never a time
    b = wg.ModelBuilder(materials=materials(), world_count=2)
    with pytest.raises(wg.ConfigError, match=r"vibration start_step = 0.5: must be a whole step index"):
        b.set_vibration(amplitude=1e-3, frequency=10.0, start_step=[3, 0.5])
    with pytest.raises(wg.ConfigError, match=r"vibration start_step = 1.8014398509481984e\+16: allowed range"):
        b.set_vibration(amplitude=1e-3, frequency=10.0, start_step=2**54)
    b.set_vibration(amplitude=1e-3, frequency=10.0, start_step=np.array([7, 2**40], dtype=np.int64))


def test_precision_choices_are_the_engine_precisions():
    # warpgran.precision is the one list (and default) that the scene, the builder and the CLI all take
    import warpgran.precision

    assert warpgran.precision.PRECISIONS == tuple(p.value for p in wg.Precision)
    assert builder().finalize("cpu").precision is wg.Precision(warpgran.precision.DEFAULT_PRECISION)
    assert warpgran.precision.DEFAULT_PRECISION == "float64"


def test_bad_precision_and_empty_model():
    with pytest.raises(wg.ConfigError, match="precision = 'float16'"):
        builder().finalize("cpu", precision="float16")
    with pytest.raises(wg.ConfigError, match="no grains"):
        wg.ModelBuilder(materials=materials()).finalize("cpu")


def test_neighbor_overflow_raises_naming_world_and_capacity():
    b = wg.ModelBuilder(materials=materials(), world_count=2)
    b.add_grain(world=0, x=5.0, y=5.0, radius=0.5)
    ring = np.array([[5.0 + 1.02 * np.cos(a), 5.0 + 1.02 * np.sin(a)] for a in np.linspace(0, 2 * np.pi, 7)[:-1]])
    b.add_grains(world=1, positions=np.vstack([[[5.0, 5.0]], ring]), radii=0.5)
    sim = wg.Simulator(b.finalize("cpu", domain=(0, 0, 10, 10)), dt=1e-4, neighbor_capacity=4, skin=0.1)
    with pytest.raises(wg.CapacityError, match=r"world 1 .* 6 partners .* capacity is 4 slots"):
        sim.run(2)


def test_model_is_immutable():
    model = builder().finalize("cpu")
    with pytest.raises(AttributeError, match="immutable"):
        model.grain_count = 3


def test_replace_grains_is_the_models_one_change():
    """Model.replace_grains writes a slot's per-grain properties to the device arrays and their numpy copies
    together; anything else is refused."""
    b = wg.ModelBuilder(materials=_one_material(), world_count=1)
    b.add_grains(world=0, positions=[[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], radii=[0.5, 0.5, 0.5])
    m = b.finalize("cpu", precision="float64", domain=(-2.0, -2.0, 6.0, 2.0))
    m.replace_grains(1, radius=[0.6, 0.7], mass=[1.728, 2.744], material=[0, 0])
    assert m.grain_radius.numpy().tolist() == [0.5, 0.6, 0.7] == m.grain_radius_np.tolist()
    assert m.grain_mass.numpy().tolist() == [1.0, 1.728, 2.744] == m.grain_mass_np.tolist()
    with pytest.raises(wg.ConfigError, match="replace_grains: 2 radii"):
        m.replace_grains(2, radius=[0.6, 0.7], mass=[1.0, 1.0], material=[0, 0])
    with pytest.raises(AttributeError, match="immutable"):
        m.grain_radius = None


def _one_material():
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.5))
    return mats
