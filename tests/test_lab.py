"""The protocol lab: the wall waveforms (closed forms, derivatives, levels, the device's tabulation), the walls'
cost against an independent host-side sum, a world's independence of its neighbours' waveforms, the sine bitwise
the scene's vibration, and lab files refused in one line."""

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import random_batch

import warpgran as wg
from warpgran._reference import ReferenceSimulator
from warpgran.errors import ConfigError
from warpgran.walls import WallMotion
from warpgran.scene import load_scene
from warpgran.waveforms import Waveform, WaveformKind, lab_from_text, load_lab

SIX = """
t_max_periods = 40.0
[[waveform]]
name = "sine"
kind = "sine"
frequency = 10.0
gamma = 14.0
[[waveform]]
name = "square"
kind = "trapezoid"
frequency = 10.0
rise = 0.01
rms_acceleration = 14.0
[[waveform]]
name = "taps"
kind = "pulse"
duration = 0.02
interval = 0.1
rms_acceleration = 14.0
[[waveform]]
name = "ramp"
kind = "ramp"
frequency = 10.0
gamma_start = 2.0
gamma_rate = 0.5
gamma_max = 14.0
[[waveform]]
name = "two-tone"
kind = "two_frequency"
frequency = 10.0
frequency2 = 23.0
rms_acceleration = 14.0
ratio = 0.5
phase = 0.3
[[waveform]]
name = "noise"
kind = "noise"
band = [5.0, 40.0]
rms_acceleration = 14.0
modes = 16
seed = 3
"""
KINDS = sorted(k.value for k in WaveformKind)


def six():
    return lab_from_text(SIX).waveforms


# -- the closed forms ---------------------------------------------------------------------------------------------
def test_each_kind_has_its_closed_form():
    """The displacement of each kind at points where it is known by hand, and the levels as asked."""
    sine, square, taps, ramp, two, noise = six()
    A, w = sine.params["amplitude"], 2 * math.pi * 10.0
    assert A == 14.0 * math.sqrt(2.0) / (2 * math.pi * 10.0) ** 2  # Gamma = A w^2 / sqrt(2), SPEC §1
    t = np.linspace(0.0, 0.3, 7)
    assert np.allclose(sine.motion(t)[0], A * np.sin(w * t), rtol=0, atol=1e-15)
    T, tr, a = 0.1, 0.01, square.params["amplitude"]
    y, v, _ = square.motion(np.array([0.0, T / 4, T / 2, 3 * T / 4, T]))
    assert np.allclose(y, [0.0, a, 0.0, -a, 0.0], atol=1e-15)  # mid rising edge, plateau, mid falling edge, ...
    assert v[0] == pytest.approx(a * math.pi / tr) and v[2] == pytest.approx(-a * math.pi / tr) and v[1] == 0.0
    tau, a = 0.02, taps.params["amplitude"]
    y, v, _ = taps.motion(np.array([tau / 4, tau / 2, 0.05, 0.1 + tau / 2]))
    assert y == pytest.approx([a / 2, a, 0.0, a]) and v[0] == pytest.approx(a * math.pi / tau)
    t = np.linspace(0.0, 5.0, 11)
    a0, rate, amax = (ramp.params[k] for k in ("amplitude", "amplitude_rate", "amplitude_max"))
    assert a0 == pytest.approx(2.0 * math.sqrt(2.0) / w**2) and amax == pytest.approx(14.0 * math.sqrt(2.0) / w**2)
    assert rate == pytest.approx(0.5 * math.sqrt(2.0) / w**2 * 10.0)  # Gamma up 0.5 per period 1/f
    assert np.allclose(ramp.motion(t)[0], np.minimum(a0 + rate * t, amax) * np.sin(w * t), rtol=0, atol=1e-15)
    p = two.params
    w2 = 2 * math.pi * 23.0
    assert p["amplitude2"] * w2**2 == pytest.approx(0.5 * p["amplitude"] * w**2)  # ratio of acceleration amplitudes
    expect = p["amplitude"] * np.sin(w * t) + p["amplitude2"] * (np.sin(w2 * t + 0.3) - math.sin(0.3))
    assert np.allclose(two.motion(t)[0], expect, rtol=0, atol=1e-15)
    modes = noise.noise_modes(7)
    assert (modes.shape == (16, 3) and (modes[:, 1] >= 2 * math.pi * 5.0).all()
            and (modes[:, 1] <= 2 * math.pi * 40).all())
    assert np.allclose(modes[:, 0] * modes[:, 1] ** 2, 14.0 * math.sqrt(2.0 / 16))  # flat acceleration spectrum
    assert np.array_equal(modes, noise.noise_modes(7)) and not np.array_equal(modes, noise.noise_modes(8))
    for wf in six():
        assert wf.motion(np.array([0.0]), fill_seed=7)[0] == pytest.approx([0.0], abs=1e-18), wf.name  # y(0) = 0


@pytest.mark.parametrize("index", range(6))
def test_velocity_is_the_derivative_of_the_displacement(index):
    """v = dy/dt and a = dv/dt by central differences at random times (away from the edges' ends, where the
    trapezoid's and the pulse's acceleration jumps)."""
    wf = six()[index]
    rng = np.random.default_rng(index)
    t = rng.uniform(0.0, 3.0, 400)
    h = 1e-6
    y_p, v_p, _ = wf.motion(t + h, fill_seed=5)
    y_m, v_m, _ = wf.motion(t - h, fill_seed=5)
    y, v, a = wf.motion(t, fill_seed=5)
    smooth = np.ones(t.size, bool)
    if wf.kind is WaveformKind.TRAPEZOID:
        u = np.mod(t + 0.005, 0.1)
        smooth = np.min(np.abs(u[:, None] - np.array([0.0, 0.01, 0.05, 0.06, 0.1])[None]), axis=1) > 1e-5
    if wf.kind is WaveformKind.PULSE:
        s = np.mod(t, 0.1)
        smooth = np.min(np.abs(s[:, None] - np.array([0.0, 0.02, 0.1])[None]), axis=1) > 1e-5
    if wf.kind is WaveformKind.RAMP:
        smooth = np.abs(t - (wf.params["amplitude_max"] - wf.params["amplitude"]) / wf.params["amplitude_rate"]) > 1e-5
    vmax, amax = np.abs(v).max(), np.abs(a).max()
    assert np.abs((y_p - y_m) / (2 * h) - v)[smooth].max() < 1e-6 * vmax
    assert np.abs((v_p - v_m) / (2 * h) - a)[smooth].max() < 1e-5 * amax


@pytest.mark.parametrize("index", [0, 1, 2, 4])
def test_rms_and_peak_acceleration_are_the_closed_forms(index):
    """The time-averaged RMS and the peak acceleration of the periodic kinds on a fine grid: every one is at the
    RMS acceleration of Gamma = 14 (14 g RMS), as the lab file asked."""
    wf = six()[index]
    span = 10.0 if wf.kind is WaveformKind.TWO_FREQUENCY else 0.1  # two tones: many periods of both
    t = np.linspace(0.0, span, 2_000_001)[:-1]
    a = wf.motion(t)[2]
    tol = 2e-3 if wf.kind is WaveformKind.TWO_FREQUENCY else 1e-6
    assert math.sqrt(np.mean(a * a)) == pytest.approx(14.0, rel=tol)
    assert wf.rms_acceleration == pytest.approx(14.0, rel=1e-12)
    if wf.kind is WaveformKind.TWO_FREQUENCY:  # 10 and 23 share a period: the sum of the peaks bounds it, nearly met
        assert 0.99 * wf.peak_acceleration < np.abs(a).max() <= wf.peak_acceleration
    else:
        assert np.abs(a).max() == pytest.approx(wf.peak_acceleration, rel=1e-4)


def test_the_excursion_bounds_every_displacement():
    for wf in six():
        y = wf.motion(np.linspace(0.0, 20.0, 200001), fill_seed=11)[0]
        assert np.abs(y).max() <= wf.excursion(11) * (1 + 1e-12), wf.name
        v = wf.motion(np.linspace(0.0, 20.0, 200001), fill_seed=11)[1]
        assert np.abs(v).max() <= wf.peak_velocity_bound(11) * (1 + 1e-12), wf.name


@pytest.mark.parametrize("scheme", ["lammps", "second_order"])
def test_the_device_tabulates_the_closed_forms(scheme):
    """warpgran.walls' kernel against warpgran.waveforms' numpy closed forms, every kind in one batch: y, v and
    (second-order scheme) v half a step earlier, from each world's own start step; the LAMMPS scheme, which does
    not read the third entry, gets v there (it is not evaluated)."""
    waves = six()
    model = random_batch(0, "float64", worlds=6, waveforms=KINDS, waveform_modes=16, contact_scheme=scheme)
    control = model.control()
    starts = [5, 0, 17, 3, 9, 1]
    for w, wf in enumerate(waves):
        control.set_waveform(w, wf, start_step=starts[w], fill_seed=7)
    dt, steps = 1e-4, 2000
    motion = WallMotion(model, steps=steps)
    motion.tabulate(control, dt=dt, t0=20 * dt)
    table = motion.table.numpy().reshape(steps, 6, 3)
    for w, wf in enumerate(waves):
        t = (20 - starts[w] + np.arange(steps)) * dt
        y, v, _ = wf.motion(t, fill_seed=7)
        vh = wf.motion(t - dt / 2, fill_seed=7)[1] if scheme == "second_order" else v
        scale_y, scale_v = np.abs(y).max(), np.abs(v).max()
        assert np.abs(table[:, w, 0] - y).max() < 1e-12 * scale_y, wf.name
        assert np.abs(table[:, w, 1] - v).max() < 1e-12 * scale_v, wf.name
        assert np.abs(table[:, w, 2] - vh).max() < 1e-12 * scale_v, wf.name
    control.set_waveform(2, None, start_step=0)  # an empty slot's walls rest
    motion.tabulate(control, dt=dt, t0=20 * dt)
    assert not motion.table.numpy().reshape(steps, 6, 3)[:, 2].any()


def test_a_model_compiles_only_the_kinds_it_was_built_with():
    model = random_batch(0, "float64", worlds=2, waveforms=("sine", "pulse"))
    with pytest.raises(ConfigError, match="kind 'noise' is not compiled into this model"):
        model.control().set_waveform(0, six()[5], start_step=0)
    with pytest.raises(ConfigError, match="follow waveforms: use set_waveform"):
        model.control().set_vibration(0.001, 10.0)
    with pytest.raises(ConfigError, match="waveforms = 'chirp'"):
        random_batch(0, "float64", waveforms=("chirp",))


# -- the walls' cost ----------------------------------------------------------------------------------------------
def _scaled(wf: Waveform, excursion: float) -> Waveform:
    """``wf`` with its amplitudes scaled so that its walls move by about ``excursion`` (d1)."""
    p = dict(wf.params)
    if wf.kind is WaveformKind.NOISE:
        p["rms_acceleration"] *= excursion / wf.excursion(1)
    else:
        k = excursion / wf.excursion(1)
        for key in ("amplitude", "amplitude2", "amplitude_rate", "amplitude_max"):
            if key in p:
                p[key] *= k
    return Waveform(wf.name, wf.kind, p)


def _piles_on_walls(worlds: int, pair_list: str, seed: int = 3):
    """Per world a small pile on a line of moving wall particles: four grains pressed onto the line (by 0.4 % of
    a diameter) and two on them, with random velocities and spins, the six waveforms' kinds compiled."""
    rng = np.random.default_rng(seed)
    mats = wg.MaterialTable(2)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.8))
    mats.set(0, 1, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.5))
    mats.set(1, 1, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=worlds)
    pos = np.array([[1.0, 0.976], [2.0, 0.976], [3.0, 0.976], [4.0, 0.976], [1.5, 1.84], [3.5, 1.84]])
    for w in range(worlds):
        b.add_grains(world=w, positions=pos + rng.uniform(-0.01, 0.01, pos.shape) * [1, 0], radii=0.5,
                     velocities=rng.normal(0.0, 0.05, (6, 2)), omega=rng.normal(0.0, 0.5, 6), material=0)
        xs = np.arange(0.0, 5.01, 0.25)
        b.add_wall_particles(world=w, positions=np.stack([xs, np.full_like(xs, -0.02)], 1), radii=0.5, material=1,
                             moving=True)
    b.set_vibration(amplitude=np.zeros(worlds), frequency=10.0)
    return b.finalize("cpu", precision="float64", domain=(-1.0, -1.0, 6.0, 4.0), pair_list=pair_list,
                      waveforms=KINDS, wall_costs=True, waveform_modes=16)


@pytest.mark.slow  # measured 4-12 s
@pytest.mark.parametrize("pair_list", ["half", "full"])
def test_wall_work_is_the_host_sum_of_force_times_wall_velocity(pair_list):
    """The walls' work per world, summed on the device grain by grain and folded per chunk, against the reference
    simulator's own float64 sum of F_wall,y v_wall dt over its force evaluations (its walls moved by the host
    closed forms); the RMS and peak acceleration and the peak speed against the closed forms on the step grid."""
    waves = [_scaled(w, 0.02) for w in six()]
    model = _piles_on_walls(6, pair_list)
    dt, steps = 1e-4, 200
    sim = wg.Simulator(model, dt=dt, skin=0.05, graph_steps=8)
    starts = [0, 0, 0, 0, 0, 0]
    for w, wf in enumerate(waves):
        sim.control.set_waveform(w, wf, start_step=starts[w], fill_seed=w)
    ref = ReferenceSimulator(model, model.state(), sim.control, dt,
                             waveforms={w: (wf, starts[w], w) for w, wf in enumerate(waves)})
    sim.run(steps)  # the setup evaluation and steps - 1 more
    for _ in range(steps - 1):
        ref.step()
    cost = sim.wall_cost.read()
    work = cost[:, 0]
    assert np.count_nonzero(ref.wall_work) == 6  # every pile touches its moving walls
    assert np.allclose(work, ref.wall_work, rtol=1e-9, atol=1e-14 * np.abs(ref.wall_work).max())
    t = np.arange(steps) * dt
    for w, wf in enumerate(waves):
        _, v, a = wf.motion(t, fill_seed=w)
        assert cost[w, 1] == pytest.approx(np.sum(a * a), rel=1e-12)
        assert cost[w, 2] == pytest.approx(np.abs(a).max(), rel=1e-12)
        assert cost[w, 3] == pytest.approx(np.abs(v).max(), rel=1e-12)


def test_a_world_is_independent_of_its_neighbours_waveforms():
    """World 0 follows the sine in two batches whose other worlds follow other waveforms: its trajectory and its
    walls' cost are the same bits."""
    waves = [_scaled(w, 0.02) for w in six()]
    got = []
    for others in ((1, 2), (5, 3)):
        model = random_batch(4, "float64", worlds=3, waveforms=KINDS, waveform_modes=16, pair_list="full")
        sim = wg.Simulator(model, dt=1e-4, skin=0.05, graph_steps=8)
        for w, k in enumerate((0,) + others):
            sim.control.set_waveform(w, waves[k], start_step=0, fill_seed=9)
        sim.run(300)
        n0 = int(np.sum(model.grain_world_np == 0))
        got.append((sim.state.x.numpy()[:n0], sim.state.v.numpy()[:n0], sim.wall_cost.read()[0]))
    for a, b in zip(*got):
        assert np.array_equal(a, b)


# -- lab files ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("edit, message", [
    (('kind = "trapezoid"', 'kind = "chirp"'), r"waveform\[1\].*kind = 'chirp': allowed are sine, trapezoid"),
    (("rise = 0.01", "rise = 0.06"), r"waveform\[1\] \(square\): rise = 0.06: must be at most half the period"),
    (('name = "taps"', 'name = "sine"'), "waveform names must be unique: sine given twice"),
    (("gamma = 14.0", "gamma = 14.0\namplitude = 0.001"), "give exactly one of amplitude, rms_acceleration, "
                                                          "peak_acceleration"),
    (("duration = 0.02", "duration = 0.2"), r"duration = 0.2: must be at most interval = 0.1"),
    (("band = [5.0, 40.0]", "band = [40.0, 5.0]"), r"band = \[40.0, 5.0\]: must be \[f_lo, f_hi\]"),
    (("modes = 16", "modes = 0"), r"waveform\[5\].modes = 0: must be >= 1"),
    (("gamma_max = 14.0", "gamma_max = 14.0\nrise = 0.1"), "rise: not a key of kind 'ramp'"),
    (("frequency2 = 23.0", "frequency2 = 10.0"), "frequency2 must differ from frequency"),
    (("t_max_periods = 40.0", "t_max_periods = -1.0"), r"t_max_periods = -1.0: must be > 0"),
    (("t_max_periods = 40.0", "t_max_periods = 40.5"), r"t_max_periods: 40.5 periods: must be a whole number"),
    (("t_max_periods = 40.0", "t_max_periods = 40.0\nwaves = 1"), "waves"),
])
def test_a_bad_lab_file_is_one_line_naming_the_key(edit, message):
    text = SIX.replace(*edit)
    assert text != SIX
    with pytest.raises(ConfigError, match=message) as e:
        lab_from_text(text, "lab.toml")
    assert "\n" not in str(e.value) and str(e.value).startswith("lab.toml: invalid lab")


@pytest.mark.parametrize("edit, message", [
    (("frequency = 10.0", "frequency = 1e200"), r"waveform\[0\] \(sine\): its parameters \(frequency = 1e\+200\) give "
                                              "no finite amplitude"),
    (("duration = 0.02", "duration = 1e-200"), r"waveform\[2\] \(taps\): its parameters \(duration = 1e-200"),
])
def test_a_lab_waveform_with_no_finite_level_is_one_line(edit, message):
    with pytest.raises(ConfigError, match=message) as e:
        lab_from_text(SIX.replace(*edit, 1), "lab.toml")
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="nested too deeply"):
        lab_from_text("x = " + "[" * 3000 + "]" * 3000, "lab.toml")


@pytest.mark.parametrize("edit, message", [
    (("frequency = 10.0", "frequency = 7500.0"),
     r"waveform 'sine': frequency = 7500.0: must be below 1/\(2 dt\) = 5000"),
    (("duration = 0.02", "duration = 1e-05"), r"waveform 'taps': duration = 1e-05: must be at least 10 time steps"),
    (("band = [5.0, 40.0]", "band = [5.0, 6000.0]"), r"band = 6000.0: must be below"),
])
def test_a_lab_waveform_the_time_step_cannot_follow_is_refused(edit, message):
    from warpgran.waveforms import check_resolved

    check_resolved(lab_from_text(SIX).waveforms, 1e-4)  # the six as written are followed
    with pytest.raises(ConfigError, match=message):
        check_resolved(lab_from_text(SIX.replace(*edit, 1)).waveforms, 1e-4)


def test_levels_convert_to_amplitudes():
    lab = lab_from_text(SIX.replace("rms_acceleration = 14.0\n[[waveform]]\nname = \"taps\"",
                                    "peak_acceleration = 30.0\n[[waveform]]\nname = \"taps\""))
    assert lab.waveforms[1].peak_acceleration == pytest.approx(30.0)
    assert lab.t_max_periods == 40.0 and [w.name for w in lab.waveforms][:2] == ["sine", "square"]
    d = lab.waveforms[5].describe()
    assert d["kind"] == "noise" and d["rms_acceleration"] == 14.0 and math.isnan(d["peak_acceleration"])


LABS = sorted((Path(__file__).parents[1] / "scenes" / "labs").glob("*.toml"))


@pytest.mark.parametrize("path", LABS, ids=[p.stem for p in LABS])
def test_every_lab_file_loads_and_fits_both_scenes(path):
    """Each lab file of scenes/labs is valid, and its walls stay inside the skin of both scenes for every fill seed
    of a pool (the noise is realised per state): it runs on either without a refusal."""
    lab = load_lab(path)
    assert len(lab.waveforms) >= 6
    for scene in ("hopper_small", "hopper_paper"):
        skin = load_scene(path.parents[1] / f"{scene}.toml").numerics.skin
        for wf in lab.waveforms:
            assert max(wf.excursion(seed) for seed in range(1, 300)) < skin, (scene, wf.name)


@pytest.mark.slow  # two second-order kernels to compile
def test_second_order_waveform_sine_is_the_scene_sine_to_its_expansion():
    """With the second-order contact scheme a lab's sine gives the history increment the exact v(t - dt/2), the
    scene's sine its expansion v(t) + dt/2 w^2 y(t) (O(dt^2) apart): the trajectories of the two models agree to
    far below the step's own error over 300 steps."""
    scene = random_batch(5, "float64", contact_scheme="second_order")
    amp = scene.control().vibration_amplitude.numpy()
    lab = random_batch(5, "float64", contact_scheme="second_order", waveforms=("sine",))
    a = wg.Simulator(scene, dt=1e-4, skin=0.05, graph_steps=8)
    b = wg.Simulator(lab, dt=1e-4, skin=0.05, graph_steps=8)
    for w in range(lab.world_count):
        b.control.set_waveform(w, Waveform("s", WaveformKind.SINE, {"amplitude": float(amp[w]), "frequency": 10.0}),
                               start_step=0)
    a.run(300)
    b.run(300)
    xa, xb = a.state.x.numpy(), b.state.x.numpy()
    assert not np.array_equal(xa, xb)  # the third table entry is read: the two differ
    assert np.abs(xa - xb).max() < 1e-9
