import faulthandler
import os
import sys

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
wp.init()

import warpgran as wg  # noqa: E402

TEST_TIMEOUT_S = float(os.environ.get("WARPGRAN_TEST_TIMEOUT", "600"))
"""A test (setup, call and teardown) still running after this many seconds ends its process with every thread's
stack on stderr; under pytest-xdist the run reports that test as crashed and goes on with a fresh worker. The
longest test takes ~100 s on 2 cores. Why faulthandler and not a timer thread: its watchdog is C and needs no GIL,
and HDF5 once looped forever inside a call that holds the GIL (a damaged global heap, warpgran.io.put_attrs),
where a Python-level timeout never fires."""


_STDERR = None  # the terminal's stderr, saved before pytest captures fd 2 for a test


def pytest_configure(config):
    global _STDERR
    _STDERR = os.fdopen(os.dup(sys.__stderr__.fileno()), "w")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    faulthandler.dump_traceback_later(TEST_TIMEOUT_S, exit=True, file=_STDERR)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


def random_pile(rng, grains: int):
    """(positions, radii) of ``grains`` bidisperse grains (R = 0.5, 0.6) dropped at random into a 6 x 6 box,
    rejected where they would overlap by more than 3 % of the radius sum."""
    pos, rad = [], []
    while len(pos) < grains:
        r = rng.choice([0.5, 0.6])
        p = rng.uniform([0.55, 0.46 + r], [5.45, 5.0])
        if all(np.hypot(*(p - q)) > 0.97 * (r + s) for q, s in zip(pos, rad)):
            pos.append(p)
            rad.append(r)
    return np.array(pos), np.array(rad)


def random_batch(seed: int, precision: str, *, worlds: int = 3, grains: int = 12, friction: bool = True,
                 gamma_t: float = 0.0, moving: bool = True, planes: bool = True, shared_vibration: bool = False,
                 pair_list: str | None = None, waveforms=(), waveform_modes: int = 0, contact_scheme="lammps"):
    """A small random batch: per world, bidisperse grains in a 6 x 6 box with overlaps up to 3 % of the
    radius sum, random velocities and spins, a line of wall particles along y = 0 and side planes x = 0, x = 6."""
    rng = np.random.default_rng(seed)
    mats = wg.MaterialTable(2)
    mu = 0.8 if friction else 0.0
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=gamma_t, mu=mu))
    mats.set(0, 1, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=gamma_t, mu=0.5 * mu))
    mats.set(1, 1, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=0.0, mu=0.0))
    b = wg.ModelBuilder(materials=mats, world_count=worlds, gravity=(0.0, -1.0))
    for w in range(worlds):
        pos, rad = random_pile(rng, grains)
        b.add_grains(world=w, positions=pos, radii=rad,
                     velocities=rng.normal(0.0, 0.5, (grains, 2)), omega=rng.normal(0.0, 2.0, grains), material=0)
        xs = np.arange(0.0, 6.01, 0.25)
        b.add_wall_particles(world=w, positions=np.stack([xs, np.full_like(xs, -0.02)], 1), radii=0.5,
                             material=1, moving=moving)
    if planes:
        b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0), material=1)
        b.add_plane(point=(6.0, 0.0), normal=(-1.0, 0.0), material=1)
    if moving:
        amp = rng.uniform(0.001, 0.01, 1 if shared_vibration else worlds)
        b.set_vibration(amplitude=amp, frequency=10.0)
    return b.finalize("cpu", precision=precision, domain=(0.0, -1.0, 6.0, 6.5), pair_list=pair_list,
                      waveforms=waveforms, wall_costs=bool(waveforms), waveform_modes=waveform_modes,
                      contact_scheme=contact_scheme)


@pytest.fixture(params=["float32", "float64", "mixed"])
def precision(request):
    return request.param


def settled_hopper(worlds: int = 1, precision: str = "float64", amplitude: float = 2.5e-3, pair_list=None,
                   slot_major=None):
    """The settled 1600-grain paper hopper of tools/data (outlet closed by the lid), vibrating walls."""
    from pathlib import Path

    from warpgran import hopper as hp

    sys.path.insert(0, str(Path(__file__).parents[1] / "tools"))
    from packing import load_packing  # the packing files' owner

    pack = load_packing()
    geom = pack.geometry
    b = wg.ModelBuilder(materials=hp.paper_materials(), world_count=worlds)
    for w in range(worlds):
        b.add_grains(world=w, positions=pack.x, radii=pack.radius, material=hp.GRAIN)
        hp.add_hopper(b, geom, world=w, lid=True)
    hp.add_side_planes(b, geom)
    b.set_vibration(amplitude=amplitude, frequency=10.0)
    return b.finalize("cpu", precision=precision, domain=(0.0, -2.0, geom.width, 102.0), pair_list=pair_list,
                      slot_major=slot_major)


@pytest.fixture(params=["half", "full"])
def pair_list(request):
    """Both force paths run on the CPU: the half list (CPU default) and the full gather list (the CUDA path)."""
    return request.param


def assert_forces_match_twin(model, state, control, precision):
    """The force and torque in ``state`` (one evaluation with the history updated from zero) against the numpy
    twin's: to 1e-12 in float64; in float32 and mixed the overlap delta = R - r cancels ~3 of float32's 7
    digits of r (delta / r ~ 1e-3), and F ~ delta^1.5, hence 2e-4."""
    from warpgran._reference import ReferenceSimulator

    ref = ReferenceSimulator(model, model.state(), control, 1e-4)
    ref.history = {}
    f_ref, tq_ref = ref._forces(update=True)
    scale = np.abs(f_ref[:, :2]).max()
    rtol, atol = (1e-12, 1e-12 * scale) if precision == "float64" else (2e-4, 2e-6 * scale)
    np.testing.assert_allclose(state.f.numpy(), f_ref[:, :2], rtol=rtol, atol=atol)
    np.testing.assert_allclose(state.torque.numpy(), tq_ref[:, 2], rtol=rtol, atol=atol)


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def tiny_scene(folder):
    """scenes/hopper_small.toml with a shallower fill and a shorter settle (a pool in about 10 s on one core), written
    to ``folder``/tiny.toml: the scene of the tests that run the whole command line (crash safety, merge, sweep)."""
    text = (ROOT / "scenes" / "hopper_small.toml").read_text()
    for old, new in (('name = "hopper_small"', 'name = "hopper_tiny"'), ("candidates = 4000", "candidates = 2500"),
                     ("fill_height = [10.0, 60.0]", "fill_height = [10.0, 35.0]"),
                     ("settle_time = 100.0", "settle_time = 12.0")):
        assert old in text
        text = text.replace(old, new)
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def three_waveform_lab(t_max_periods: float) -> str:
    """A lab file's text with three waveforms at the RMS acceleration of Gamma = 14 (a sine, taps, band-limited
    noise), censored at ``t_max_periods``: the lab of the tests that run ``warpgran lab`` on :func:`tiny_scene`'s
    pool (some replicas unclog, the taps' mostly do not)."""
    return f"""
t_max_periods = {float(t_max_periods)!r}
[[waveform]]
name = "sine"
kind = "sine"
frequency = 10.0
gamma = 14.0
[[waveform]]
name = "taps"
kind = "pulse"
duration = 0.02
interval = 0.1
rms_acceleration = 14.0
[[waveform]]
name = "noise"
kind = "noise"
band = [5.0, 40.0]
modes = 8
rms_acceleration = 14.0
"""
