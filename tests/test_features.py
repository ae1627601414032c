"""Kernels and arrays are specialised to the scene: what a scene does not use is not compiled or allocated."""

import pytest
from warp._src.context import ModuleBuilder  # warp-lang is pinned (1.19.0): its code generator, for inspection

import warpgran as wg
from warpgran.integrate import make_step_kernel


def generated_source(kernel) -> str:
    """The C++ Warp generates for the kernel's module; it quotes each Python line it compiled as a comment,
    so a branch removed by ``wp.static`` leaves no trace."""
    module = kernel.module
    return ModuleBuilder(module, module.options).codegen("cpu")


def scene(*, gamma_t=0.0, mu=0.5, moving=False, planes=True):
    mats = wg.MaterialTable(1)
    mats.set(0, 0, wg.ContactParameters(kn=2e5, kt=2e5 * 2 / 7, gamma_n=500.0, gamma_t=gamma_t, mu=mu))
    b = wg.ModelBuilder(materials=mats)
    b.add_grains(world=0, positions=[[1.0, 1.0], [2.05, 1.0]], radii=0.5)
    b.add_wall_particles(world=0, positions=[[1.0, -0.1], [1.5, -0.1]], radii=0.5, moving=moving)
    if planes:
        b.add_plane(point=(0.0, 0.0), normal=(1.0, 0.0))
    # the full list: the fused step kernel holds the whole force law (the CUDA path)
    return b.finalize("cpu", precision="float64", domain=(0.0, -1.0, 4.0, 3.0), pair_list="full")


def test_tangential_dashpot_compiled_only_when_gamma_t_is_used():
    plain, damped = scene(gamma_t=0.0), scene(gamma_t=100.0)
    assert not plain.features.tangential_damping and damped.features.tangential_damping
    src_plain = generated_source(make_step_kernel(plain.features))
    src_damped = generated_source(make_step_kernel(damped.features))
    assert "dash = vtr" not in src_plain and "dash = vtr" in src_damped


def test_frictionless_scene_has_no_history():
    model = scene(mu=0.0)
    assert not model.features.friction
    sim = wg.Simulator(model, dt=1e-4)
    assert sim.neighbors.history is None and sim.neighbors.plane_history is None
    src = generated_source(make_step_kernel(model.features))
    assert "shrmag = wp.length" not in src
    assert "shrmag = wp.length" in generated_source(make_step_kernel(scene(mu=0.5).features))
    sim.run(50)  # and it runs


def test_static_walls_allocate_and_evaluate_no_motion():
    static, moving = scene(moving=False), scene(moving=True)
    assert static.wall_moving is None
    ctl = static.control()
    assert ctl.vibration_amplitude is None and ctl.vibration_frequency is None and ctl.vibration_start_step is None
    with pytest.raises(wg.ConfigError, match="no moving wall"):
        ctl.set_vibration(1e-3, 10.0)
    assert "motion = wall_motion[" not in generated_source(make_step_kernel(static.features))
    assert "motion = wall_motion[" in generated_source(make_step_kernel(moving.features))
    assert moving.control().vibration_amplitude is not None
    # no motion table: a one-entry placeholder that no kernel reads, and no tabulation launch
    assert wg.Simulator(static, dt=1e-4).wall_motion.table.shape == (1,)
    assert wg.Simulator(moving, dt=1e-4, graph_steps=10).wall_motion.table.shape == (10,)


def test_no_planes_compiles_no_plane_loop():
    assert "nrm = m.plane_normal[p]" not in generated_source(make_step_kernel(scene(planes=False).features))
    assert "nrm = m.plane_normal[p]" in generated_source(make_step_kernel(scene(planes=True).features))


def test_features_select_distinct_kernels():
    # the generated code, not a key that includes the features (such keys would differ whatever was compiled)
    kernels = {generated_source(make_step_kernel(m.features)) for m in
               (scene(), scene(gamma_t=1.0), scene(mu=0.0), scene(moving=True), scene(planes=False))}
    assert len(kernels) == 5
