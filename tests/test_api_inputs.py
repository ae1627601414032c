"""The Python API refuses bad arguments in one :class:`~warpgran.errors.ConfigError` line naming the argument, the
value and what is allowed, before any array reaches a kernel: bools and strings are never numbers, an id is an
integer (or a float with no fraction), an index is never negative, shapes are those documented, and a state no run
could start from (two grains with one centre inside the other) is refused at ``finalize``."""

import numpy as np
import pytest

import warpgran as wg
from warpgran.hopper import HopperGeometry
from warpgran.waveforms import lab_from_text


def materials(count=1):
    m = wg.MaterialTable(count)
    for a in range(count):
        for b in range(a, count):
            m.set(a, b, wg.paper_grain_contact())
    return m


def builder(**kw):
    b = wg.ModelBuilder(materials=materials(), **kw)
    b.add_grain(x=1.0, y=1.0, radius=0.5)
    return b


def one_line(excinfo):
    text = str(excinfo.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("kw,match", [
    (dict(radii=True), r"grain radius = True: must be numbers \(not bools\)"),
    (dict(radii="0.5"), r"grain radius = '0.5': must be numbers \(not strings\)"),
    (dict(radii=[0.5, 0.5, 0.5]), r"grain radius: shape \(3,\) given for 2 grains"),
    (dict(masses=[[1.0, 1.0]]), r"grain mass: shape \(1, 2\) given for 2 grains"),
    (dict(density=-1.0), r"grain density\[0\] = -1.0: must be finite and > 0"),
    (dict(velocities=[[0.0, 0.0, 0.0]]), r"grain velocities: shape \(1, 3\) given for 2 grains"),
    (dict(omega=[np.inf, 0.0]), r"grain omega\[0\] = inf: must be finite"),
    (dict(material=0.7), r"grain material id = 0.7: must be a whole number; allowed ids are 0..0"),
    (dict(material=True), r"grain material id = True: must be an integer"),
    (dict(material=-1), r"grain material id = -1: unknown; allowed ids are 0..0"),
    (dict(world=1), r"world id = 1: allowed ids are 0..0"),
    (dict(world="0"), r"world id = '0': must be an integer"),
    (dict(positions=[[0.0, 0.0, 0.0]]), r"grain positions: shape \(1, 3\) given; must be \(n, 2\)"),
    (dict(positions=[[0.0, np.nan], [2.0, 0.0]]), r"grain positions\[0, 1\] = nan: must be finite"),
    (dict(positions=[[0.0], [1.0, 2.0]]), r"grain positions = .*: must be numbers"),
])
def test_add_grains_refuses_each_bad_argument_in_one_line(kw, match):
    args = dict(world=0, positions=[[0.0, 0.0], [2.0, 0.0]], radii=0.5) | kw
    with pytest.raises(wg.ConfigError, match=match) as e:
        wg.ModelBuilder(materials=materials()).add_grains(**args)
    one_line(e)


def test_add_grains_takes_what_it_documents():
    b = wg.ModelBuilder(materials=materials(2), world_count=2)
    idx = b.add_grains(world=[0.0, 1], positions=[[0.0, 0.0], [2.0, 0.0]], radii=np.float32(0.5),
                       velocities=(1.0, 2.0), omega=0, material=np.int8(1), density=[1.0, 2.0])
    model = b.finalize("cpu")
    np.testing.assert_array_equal(idx, [0, 1])
    np.testing.assert_array_equal(model.grain_world_np, [0, 1])
    np.testing.assert_allclose(model.state().v.numpy(), [[1.0, 2.0], [1.0, 2.0]])
    np.testing.assert_allclose(model.grain_mass_np, np.array([1.0, 2.0]) * 4 / 3 * np.pi * 0.125, rtol=1e-6)


@pytest.mark.parametrize("kw,match", [
    (dict(material=[0, 1]), r"wall particle material id = 1: unknown"),
    (dict(moving=1), r"wall particle moving = 1: must be True or False"),
    (dict(radii="x"), r"wall particle radius = 'x': must be numbers"),
])
def test_add_wall_particles_refuses_each_bad_argument_in_one_line(kw, match):
    args = dict(world=0, positions=[[5.0, 0.0], [6.0, 0.0]], radii=0.5) | kw
    with pytest.raises(wg.ConfigError, match=match) as e:
        builder().add_wall_particles(**args)
    one_line(e)


@pytest.mark.parametrize("call,match", [
    (lambda: wg.ModelBuilder(materials=materials(), world_count=True), r"world_count = True"),
    (lambda: wg.ModelBuilder(materials=materials(), world_count=2**31), r"world_count = 2147483648: must be an "
                                                                          r"integer in 1 .. 2147483647"),
    (lambda: wg.ModelBuilder(materials=materials(), gravity="down"), r"gravity = 'down': must be numbers"),
    (lambda: wg.MaterialTable(True), r"material count = True"),
    (lambda: materials().set(0, 0, {"kn": 1.0}), r"must be a ContactParameters"),
    (lambda: materials().check_id(False), r"material id = False: unknown"),
    (lambda: wg.ContactParameters(kn="2e5", kt=1.0, gamma_n=0.0, gamma_t=0.0, mu=0.5),
     r"contact parameter kn = '2e5': must be a real number, not a str"),
    (lambda: wg.ContactParameters(kn=2e5, kt=1.0, gamma_n=0.0, gamma_t=0.0, mu=True),
     r"contact parameter mu = True: must be a real number, not a bool"),
    (lambda: builder().add_plane(point=(0, 0), normal=(0, 1), material=0.5), r"plane material id = 0.5"),
    (lambda: builder().add_plane(point="00", normal=(0, 1)), r"plane point = '00': must be numbers"),
    (lambda: builder().finalize("gpu"), r"device = 'gpu': allowed are 'cpu' and 'cuda' or 'cuda:N'"),
    (lambda: builder().finalize("cpu", domain=(0, 0, 1)), r"domain = \(0.0, 0.0, 1.0\): must be four numbers"),
    (lambda: builder().finalize("cpu", domain=(0, 0, np.inf, 1)), r"domain = .*: must be .*finite"),
    (lambda: builder().finalize("cpu", domain=(-1e308, 0, 1e308, 1)), r"domain = .*finite"),
    (lambda: builder().finalize("cpu", waveform_modes=True), r"waveform_modes = True"),
])
def test_builder_and_materials_refuse_bad_arguments_in_one_line(call, match):
    with pytest.raises(wg.ConfigError, match=match) as e:
        call()
    one_line(e)


def test_the_contact_parameters_are_stored_as_floats():
    p = wg.ContactParameters(kn=np.float32(2e5), kt=5, gamma_n=np.int64(0), gamma_t=0.0, mu=0.5)
    assert all(type(getattr(p, k)) is float for k in ("kn", "kt", "gamma_n", "gamma_t", "mu"))


@pytest.mark.parametrize("second,refused", [((1.0, 1.0), True), ((1.0, 1.49), True), ((1.0, 1.51), False)])
def test_two_grains_with_one_centre_inside_the_other_are_refused_at_finalize(second, refused):
    b = builder()
    b.add_grain(x=second[0], y=second[1], radius=0.5)
    if refused:
        with pytest.raises(wg.ConfigError, match=r"grains 0 and 1 \(world 0, .*\) overlap by .*more than the "
                                                 r"smaller radius 0.5") as e:
            b.finalize("cpu")
        one_line(e)
    else:
        assert b.finalize("cpu").grain_count == 2


@pytest.mark.parametrize("kw,match", [
    (dict(dt=True), r"dt = True: must be a real number, not a bool"),
    (dict(dt="1e-4"), r"dt = '1e-4': must be a real number"),
    (dict(dt=1.0), r"dt = 1.0: must be finite and > 0, below 1"),
    (dict(dt=1e-4, neighbor_capacity=True), r"neighbour capacity = True"),
    (dict(dt=1e-4, neighbor_capacity=2**31), r"neighbour capacity = 2147483648: must be an integer in 1 .. "),
    (dict(dt=1e-4, skin=1e9), r"skin = 1000000000.0: must be finite and > 0, at most the domain's larger side"),
    (dict(dt=1e-4, skin=True), r"skin = True: must be a real number"),
    (dict(dt=1e-4, graph_steps=True), r"graph_steps = True"),
    (dict(dt=1e-4, block_dim=0), r"block_dim = 0: must be an integer in 1 .. 1024"),
    (dict(dt=1e-4, block_dim=2048), r"block_dim = 2048"),
    (dict(dt=1e-4, max_registers=-1), r"max_registers = -1: must be an integer in 0 .. 255"),
    (dict(dt=1e-4, max_registers=64.5), r"max_registers = 64.5"),
])
def test_the_simulator_refuses_bad_arguments_in_one_line(kw, match):
    model = builder().finalize("cpu")
    with pytest.raises(wg.ConfigError, match=match) as e:
        wg.Simulator(model, **kw)
    one_line(e)


@pytest.mark.parametrize("precision", ["float32", "float64", "mixed"])
def test_the_step_launch_defaults_to_the_precisions_measured_best(precision):
    """None: simulate.LAUNCH's block and cap for the model's precision; 0: no cap; given values win."""
    from warpgran.simulate import LAUNCH

    model = builder().finalize("cpu", precision=precision)
    block, cap = LAUNCH[precision]
    assert wg.Simulator(model, dt=1e-4)._launch == {"block_dim": block, "max_registers": cap}
    assert wg.Simulator(model, dt=1e-4, max_registers=0)._launch == {"block_dim": block, "max_registers": None}
    assert wg.Simulator(model, dt=1e-4, block_dim=256, max_registers=80)._launch == {"block_dim": 256,
                                                                                      "max_registers": 80}


@pytest.mark.parametrize("call,match", [
    (lambda sim: sim.deactivate(-1), r"deactivate grains: index -1 out of range: allowed are 0 .. 1 \(2 grains\)"),
    (lambda sim: sim.deactivate([0.0]), r"deactivate grains = \[0.0\]: must be an integer index"),
    (lambda sim: sim.deactivate(2), r"index 2 out of range"),
    (lambda sim: sim.remove_wall_particles([1]), r"remove_wall_particles walls: index 1 out of range: allowed "
                                                 r"are 0 .. 0 \(1 wall particles\)"),
    (lambda sim: sim.request_rebuild([1]), r"request_rebuild worlds: index 1 out of range"),
    (lambda sim: sim.run(True), r"steps = True"),
    (lambda sim: sim.control.deactivate([[0]]), r"deactivate grains = \[\[0\]\]"),
])
def test_simulator_methods_refuse_bad_indices_in_one_line(call, match):
    b = builder()
    b.add_grain(x=3.0, y=1.0, radius=0.5)
    b.add_wall_particles(world=0, positions=[[6.0, 0.0]], radii=0.5)
    sim = wg.Simulator(b.finalize("cpu"), dt=1e-4)
    before = sim.control.grain_active.numpy().copy()
    with pytest.raises(wg.ConfigError, match=match) as e:
        call(sim)
    one_line(e)
    np.testing.assert_array_equal(sim.control.grain_active.numpy(), before)  # nothing half done


def test_deactivate_takes_an_index_a_list_and_an_empty_list():
    b = builder()
    b.add_grains(world=0, positions=[[3.0, 1.0], [5.0, 1.0]], radii=0.5)
    sim = wg.Simulator(b.finalize("cpu"), dt=1e-4)
    sim.deactivate([])
    sim.deactivate(np.int32(2))
    sim.deactivate([0])
    np.testing.assert_array_equal(sim.control.grain_active.numpy(), [0, 1, 0])


def test_a_hopper_outlet_must_leave_room_for_its_lowest_wall_particles():
    with pytest.raises(wg.ConfigError, match=r"hopper outlet = 9.0 plus two wall particles of wall_diameter = 1.0 "
                                             r"does not fit in width = 10.0") as e:
        HopperGeometry(width=10.0, outlet=9.0, wall_diameter=1.0)
    one_line(e)
    assert HopperGeometry(width=10.0, outlet=7.9, wall_diameter=1.0).outlet == 7.9


LAB = """
[[waveform]]
name = "{name}"
kind = "sine"
frequency = 5.0
gamma = 14.0
{extra}
"""


@pytest.mark.parametrize("name,extra,match", [
    ("a\\nb", "", r"holds the control character '\\n' at 1: a name is one line"),
    ("a\\tb", "", r"control character '\\t'"),
    ("ok", "frequncy = 0.1",
     r"waveform\[0\]\.frequncy: unknown key \(allowed for kind 'sine': name, kind, frequency, "),
])
def test_a_lab_waveform_name_is_one_line_and_an_unknown_key_lists_the_allowed(name, extra, match):
    with pytest.raises(wg.ConfigError, match=match) as e:
        lab_from_text(LAB.format(name=name, extra=extra))
    one_line(e)


def test_an_unknown_top_level_lab_key_lists_the_allowed():
    with pytest.raises(wg.ConfigError, match=r"wavefrom: unknown key \(allowed: ") as e:
        lab_from_text("wavefrom = 1\n" + LAB.format(name="ok", extra=""))
    one_line(e)
