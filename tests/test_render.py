"""Offscreen rendering (real EGL/OSMesa rendering, no mocks): snapshot pixels, the arch highlight, GIF frames,
and the VTK PolyData export read back with pyvista."""

import numpy as np
import pytest

from warpgran import hopper as hp
from warpgran.render import ARCH_COLOR, SPECIES_COLORS, Frame, export_vtp, offscreen_backend, snapshot, timelapse

GEOM = hp.HopperGeometry(width=10.0, outlet=2.6)


def _frame(time=0.0, shift=0.0):
    """A hand-built hopper: an arch of four grains over the outlet and a few grains above, both species."""
    arch = np.array([[3.6, 0.9], [4.55, 1.3], [5.45, 1.3], [6.4, 0.9]])
    above = np.array([[3.0, 4.0], [5.0, 4.0], [7.0, 4.0], [4.0, 6.0], [6.0, 6.0]]) + [shift, 0.0]
    x = np.concatenate([arch, above])
    radius = np.array([0.5, 0.6, 0.5, 0.6, 0.5, 0.6, 0.5, 0.6, 0.5])
    v = np.zeros((9, 2))
    v[4:, 1] = -np.arange(5) * 0.5
    walls = hp.inclined_wall_particles(GEOM)
    return Frame(x=x, radius=radius, v=v, walls=walls, wall_radius=np.full(len(walls), GEOM.wall_radius),
                 width=GEOM.width, outlet=GEOM.outlet_edges, arch=[0, 1, 2, 3], time=time)


def _rgb(color):
    return np.round(np.asarray(color) * 255).astype(int)


def test_backend_is_chosen():
    assert offscreen_backend() in ("vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow")


def test_snapshot_pixels(tmp_path):
    fr = _frame()
    path = tmp_path / "snap.png"
    img, view = snapshot(fr, path, size=(640, 400), return_view=True)
    assert path.is_file() and img.shape == (400, 640, 3)
    from PIL import Image

    assert Image.open(path).size == (640, 400)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 4  # not blank
    col, row = view.to_pixel(fr.x[:, 0], fr.x[:, 1])
    # two chosen grains, one of each species, have their species' colours at their centres
    for i in (4, 5):
        assert np.abs(img[row[i], col[i]].astype(int) - _rgb(SPECIES_COLORS[fr.species[i]])).max() <= 2, i
    assert fr.species[4] != fr.species[5]
    # the arch is highlighted: its grains carry the highlight colour (a ring inside each disc, off the chain line)
    for i in fr.arch:
        r_px = int(0.6 * fr.radius[i] * 0.5 * 400 / view.scale)
        assert np.abs(img[row[i] + r_px, col[i]].astype(int) - _rgb(ARCH_COLOR)).max() <= 2, i
    # and nowhere else: no highlight colour at the grains above
    assert not any(np.abs(img[row[i], col[i]].astype(int) - _rgb(ARCH_COLOR)).max() <= 2 for i in range(4, 9))
    # the background is white far from the hopper
    assert (img[5, 5] == 255).all()


def test_colour_by_speed_and_side_by_side(tmp_path):
    img = snapshot([_frame(), _frame(shift=0.3)], tmp_path / "two.png", size=(800, 300), color_by="speed",
                   force_chains=True, angle_labels=True)
    assert img.shape == (300, 800, 3)
    with pytest.raises(ValueError, match="color_by"):
        snapshot(_frame(), size=(100, 100), color_by="mass")
    with pytest.raises(ValueError, match="size"):
        snapshot(_frame(), size=(4, 100))


def test_gif_has_the_requested_frames(tmp_path):
    import imageio.v3 as iio

    path = tmp_path / "lapse.gif"
    seen = []
    assert timelapse([_frame(time=t) for t in (0.0, 1.0, 2.0, 3.0)], path, size=(160, 120),
                     progress=lambda done, total: seen.append((done, total))) == 4
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]  # told after each frame drawn
    frames = iio.imread(path, index=None)
    assert frames.shape[:3] == (4, 120, 160)
    assert not np.array_equal(frames[0], frames[3])  # each frame has its own time label


def test_vtp_export_reads_back(tmp_path):
    import pyvista as pv

    frames = [_frame(time=0.0), _frame(time=2.5, shift=0.25)]
    pvd = export_vtp(frames, tmp_path / "vtk")
    assert pvd.is_file() and 'timestep="2.5"' in pvd.read_text()
    for k, fr in enumerate(frames):
        mesh = pv.read(tmp_path / "vtk" / f"frame_{k:04d}.vtp")
        np.testing.assert_array_equal(mesh.points[:, :2], fr.x)
        np.testing.assert_array_equal(mesh.point_data["radius"], fr.radius)
        np.testing.assert_array_equal(mesh.point_data["velocity"][:, :2], fr.v)
        np.testing.assert_array_equal(mesh.point_data["species"], fr.species)
        np.testing.assert_array_equal(mesh.point_data["arch"], np.isin(np.arange(9), fr.arch).astype(int))
        for name in ("omega", "force", "world"):
            assert name in mesh.point_data


def test_force_chain_forces_are_hertz():
    """Frame.contacts against the Hertz law on two hand-placed overlaps (a grain pair and a grain on a wall)."""
    fr = Frame(x=[[1.0, 1.0], [1.0 + 1.1 - 1e-3, 1.0]], radius=[0.5, 0.6], walls=[[1.0, 1.0 - 0.5 - 0.5 + 2e-3]],
               wall_radius=[0.5], width=10.0, outlet=(4.0, 6.0), kn=2e5)
    pairs, fn = fr.contacts()
    assert pairs.tolist() == [[0, 1], [0, 2]]
    np.testing.assert_allclose(fn, [2e5 * 1e-3 * np.sqrt(0.3 / 1.1 * 1e-3), 2e5 * 2e-3 * np.sqrt(0.25 * 2e-3)],
                               rtol=1e-6)


def test_frames_side_by_side_share_one_colour_scale():
    a = _frame()
    b = _frame()
    b.v = a.v * 3.0
    b.v[8] = a.v[8]  # the same speed in both frames: the same colour, whatever the other grains do
    img, view = snapshot([a, b], size=(800, 300), color_by="speed", return_view=True)
    ca, ra = view.to_pixel(a.x[8, 0], a.x[8, 1])
    cb, rb = view.to_pixel(b.x[8, 0] + GEOM.width + 2.0, b.x[8, 1])
    assert np.array_equal(img[ra, ca], img[rb, cb])
    c7a, r7a = view.to_pixel(a.x[7, 0], a.x[7, 1])
    c7b, r7b = view.to_pixel(b.x[7, 0] + GEOM.width + 2.0, b.x[7, 1])
    assert not np.array_equal(img[r7a, c7a], img[r7b, c7b])  # and a faster grain a different one
