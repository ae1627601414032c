"""Offscreen snapshots of hopper worlds (pyvista, imported lazily), time-lapses, and VTK export for ParaView.

A :class:`Frame` is one world at one time, as numpy arrays (from a running simulation, :meth:`Frame.from_sim`,
or from a clogged state of a results file, :meth:`Frame.from_state`). :func:`snapshot` draws one frame, or
several side by side, into a PNG: grains as flat discs coloured by species, speed or contact-force
magnitude (with a colour bar), wall particles and side walls in grey, the outlet as a red bar, the clogging
arch in a highlight colour with its chain drawn and optionally its opening angles labelled, and force chains
as bands whose width follows the elastic normal force. The view looks down the z axis with a parallel
projection framed on the drawn content; lighting is off, so every grain has exactly its colour.
:func:`timelapse` writes frames as a GIF (imageio) with the time in periods on each; :func:`export_vtp`
writes PolyData series (``.vtp`` per frame and a ``.pvd`` index).

Headless: :func:`offscreen_backend` picks VTK's EGL render window (no X server needed; Mesa's EGL or the
NVIDIA driver's), and falls back to OSMesa; if neither renders, it says what to install.
"""

import contextlib
import dataclasses
import os
from pathlib import Path

import numpy as np

from .io import write_whole

__all__ = ["Frame", "snapshot", "timelapse", "export_vtp", "offscreen_backend", "SPECIES_COLORS",
           "ARCH_COLOR", "WALL_COLOR", "OUTLET_COLOR"]

SPECIES_COLORS = ((0.23, 0.46, 0.78), (0.95, 0.62, 0.17), (0.35, 0.70, 0.35), (0.60, 0.40, 0.75))
"""RGB of grains by species (index of the radius in the frame's sorted distinct radii: small first)."""
ARCH_COLOR = (0.86, 0.08, 0.55)
ARCH_LINE_COLOR = (0.40, 0.0, 0.25)
WALL_COLOR = (0.55, 0.55, 0.55)
OUTLET_COLOR = (0.85, 0.05, 0.05)
BACKGROUND = (1.0, 1.0, 1.0)


@dataclasses.dataclass
class Frame:
    """One world at one time. ``x`` (n, 2) grain centres, ``radius`` (n,), ``v`` (n, 2), ``omega`` (n,),
    ``force`` (n, 2) contact force (total minus gravity), ``walls`` (B, 2) and ``wall_radius`` (B,) the wall
    particles, ``width`` W of the side walls (x = 0 and x = W), ``outlet`` (x_left, x_right) edges at y = 0,
    ``arch`` grain indices of the clogging arch (left to right, may be empty), ``time`` in vibration periods
    since the start of vibration, ``world`` its world id, ``kn`` the normal stiffness for force chains. Lengths
    in d1."""

    x: np.ndarray
    radius: np.ndarray
    width: float
    outlet: tuple
    walls: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    wall_radius: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    v: np.ndarray | None = None
    omega: np.ndarray | None = None
    force: np.ndarray | None = None
    arch: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    time: float = 0.0
    world: int = 0
    kn: float = 2.0e5

    def __post_init__(self):
        n = len(self.radius)
        self.x = np.asarray(self.x, dtype=np.float64).reshape(n, 2)
        self.radius = np.asarray(self.radius, dtype=np.float64)
        self.v = np.zeros((n, 2)) if self.v is None else np.asarray(self.v, dtype=np.float64).reshape(n, 2)
        self.omega = np.zeros(n) if self.omega is None else np.asarray(self.omega, dtype=np.float64).reshape(n)
        self.force = np.zeros((n, 2)) if self.force is None else np.asarray(self.force, dtype=np.float64).reshape(n, 2)
        self.arch = np.asarray(self.arch, dtype=np.int64)
        self.walls = np.asarray(self.walls, dtype=np.float64).reshape(-1, 2)
        self.wall_radius = np.asarray(self.wall_radius, dtype=np.float64)

    @property
    def species(self) -> np.ndarray:
        """(n,) int: index of each grain's radius among the frame's distinct radii (small first)."""
        kinds = np.unique(np.round(self.radius, 9))
        return np.searchsorted(kinds, np.round(self.radius, 9))

    @classmethod
    def from_sim(cls, sim, world: int = 0, *, geometry, arch=(), time: float = 0.0, mass=None):
        """World ``world`` of a :class:`~warpgran.simulate.Simulator` (active grains only, in index order;
        ``arch`` indexes them). Velocities and spins are the stored half-step ones; the contact force is the
        stored total force minus gravity."""
        m = sim.model
        sel = np.flatnonzero((m.grain_world_np == world) & (sim.control.grain_active.numpy() != 0))
        walls = np.flatnonzero(m.wall_world_np == world)
        walls = walls[sim.control.wall_active.numpy()[walls] != 0] if m.wall_particle_count else walls
        mass = m.grain_mass_np[sel] if mass is None else mass
        f = sim.state.f.numpy().astype(np.float64)[sel] - mass[:, None] * np.asarray(m.gravity)[None]
        return cls(x=sim.state.x.numpy()[sel], radius=m.grain_radius_np[sel], v=sim.state.v.numpy()[sel],
                   omega=sim.state.omega.numpy()[sel], force=f, walls=m.wall_position_np[walls],
                   wall_radius=m.wall_radius_np[walls], width=geometry.width, outlet=geometry.outlet_edges,
                   arch=arch, time=time, world=world, kn=float(m.pair_params_np[0, 0]))

    @classmethod
    def from_state(cls, state, *, geometry, kn: float = 2.0e5, gravity=(0.0, -1.0)):
        """A clogged state (:class:`~warpgran.pool.ClogState`) with its arch, at the start of vibration."""
        from . import hopper as hp

        f = state.f - state.mass[:, None] * np.asarray(gravity)[None]
        walls = hp.inclined_wall_particles(geometry)
        return cls(x=state.x, radius=state.radius, v=state.v, omega=state.omega, force=f, walls=walls,
                   wall_radius=np.full(len(walls), geometry.wall_radius), width=geometry.width,
                   outlet=geometry.outlet_edges, arch=state.arch_grains, kn=kn)

    def contacts(self):
        """Touching pairs and their elastic Hertz normal force kn delta sqrt(R_eff delta) (LAMMPS ``pair
        gran/hertz/history`` without the dashpot): (pairs (m, 2), force (m,)); a partner j >= n is wall
        particle j - n. Grain pairs have i < j."""
        n = len(self.radius)
        pos = np.concatenate([self.x, self.walls])
        rad = np.concatenate([self.radius, self.wall_radius])
        d = self.x[:, None] - pos[None]
        dist = np.sqrt((d**2).sum(-1))
        rsum = self.radius[:, None] + rad[None]
        touch = dist < rsum
        touch[:, :n] &= np.triu(np.ones((n, n), dtype=bool), 1)
        i, j = np.nonzero(touch)
        delta = rsum[i, j] - dist[i, j]
        r_eff = self.radius[i] * rad[j] / rsum[i, j]
        return np.stack([i, j], axis=1), self.kn * delta * np.sqrt(r_eff * delta)


def offscreen_backend() -> str:
    """Choose VTK's offscreen window before pyvista is first imported: EGL (set
    ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``), else OSMesa; returns the name of the one that renders.
    Raises RuntimeError naming what to install when neither does."""
    if getattr(offscreen_backend, "chosen", None):
        return offscreen_backend.chosen
    tried = []
    for window in ([os.environ["VTK_DEFAULT_OPENGL_WINDOW"]] if "VTK_DEFAULT_OPENGL_WINDOW" in os.environ else []) + [
            "vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow"]:
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = window
        try:
            from vtkmodules import vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL factories)
            from vtkmodules.vtkRenderingCore import vtkRenderer, vtkRenderWindow

            win = vtkRenderWindow()
            win.SetOffScreenRendering(1)
            win.AddRenderer(vtkRenderer())
            win.SetSize(8, 8)
            win.Render()
            if win.GetClassName() != window:
                raise RuntimeError(f"VTK gave {win.GetClassName()}")
            win.Finalize()
            offscreen_backend.chosen = window
            return window
        except Exception as e:  # a backend that does not load or render: try the next one
            tried.append(f"{window}: {e}")
    raise RuntimeError("no offscreen OpenGL for VTK: " + "; ".join(tried) + ". Install Mesa's EGL "
                       "(Debian: apt-get install libegl1 libegl-mesa0) or OSMesa (apt-get install libosmesa6), "
                       "or use a VTK wheel built with OSMesa")


def _pyvista():
    offscreen_backend()
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def _discs(pv, centers, radii, resolution=24):
    """Filled discs (one polygon each, cell k is disc k) as a PolyData."""
    n = len(radii)
    ang = np.linspace(0.0, 2.0 * np.pi, resolution, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pts = centers[:, None, :] + radii[:, None, None] * ring[None]
    pts3 = np.concatenate([pts.reshape(-1, 2), np.zeros((n * resolution, 1))], axis=1)
    faces = np.hstack([np.full((n, 1), resolution), np.arange(n * resolution).reshape(n, resolution)]).ravel()
    return pv.PolyData(pts3, faces=faces)


def _bands(pv, a, b, widths):
    """Quads from a to b (m, 2) of the given widths (force chains)."""
    d = b - a
    length = np.linalg.norm(d, axis=1, keepdims=True)
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(length, 1e-12) * (0.5 * widths)[:, None]
    quad = np.stack([a + nrm, b + nrm, b - nrm, a - nrm], axis=1).reshape(-1, 2)
    m = len(a)
    pts = np.concatenate([quad, np.full((4 * m, 1), 0.01)], axis=1)
    faces = np.hstack([np.full((m, 1), 4), np.arange(4 * m).reshape(m, 4)]).ravel()
    return pv.PolyData(pts, faces=faces)


@dataclasses.dataclass
class View:
    """The camera of a snapshot: world point (cx, cy) at the image centre, ``scale`` world units per half image
    height, image ``size`` (width, height) in pixels. :meth:`to_pixel` maps world (x, y) to (column, row)."""

    cx: float
    cy: float
    scale: float
    size: tuple

    def to_pixel(self, x, y):
        w, h = self.size
        k = 0.5 * h / self.scale
        return np.round(0.5 * w + (np.asarray(x) - self.cx) * k - 0.5).astype(int), \
            np.round(0.5 * h - (np.asarray(y) - self.cy) * k - 0.5).astype(int)


def _values(frame, color_by):
    """The per-grain quantity a colour map shows, and its label."""
    if color_by == "speed":
        return np.linalg.norm(frame.v, axis=1), "|v| (sqrt(g d1))"
    if color_by == "force":
        return np.linalg.norm(frame.force, axis=1), "|F| (m1 g)"
    raise ValueError(f"color_by = {color_by!r}: must be 'species', 'speed' or 'force'")


def _grain_colors(frame, color_by, cmap, clim):
    import matplotlib

    if color_by == "species":
        return np.array([SPECIES_COLORS[s % len(SPECIES_COLORS)] for s in frame.species]), None, None
    values, label = _values(frame, color_by)
    lo, hi = clim
    rgb = matplotlib.colormaps[cmap]((np.clip(values, lo, hi) - lo) / max(hi - lo, 1e-300))[:, :3]
    return rgb, (lo, hi), label


def snapshot(frames, path=None, *, size=(1920, 1080), color_by="species", cmap="viridis", clim=None,
             arch=True, angle_labels=False, force_chains=False, title=None, gap=2.0, return_view=False):
    """Render one :class:`Frame` or a list of them side by side (each shifted right by its width + ``gap``)
    into ``path`` (PNG) or an image array. Returns the (H, W, 3) uint8 image, and the :class:`View` with
    ``return_view``. ``color_by``: "species", "speed" or "force" (the last two with a colour bar, ``cmap``
    and limits ``clim``)."""
    pv = _pyvista()
    frames = [frames] if isinstance(frames, Frame) else list(frames)
    if not frames:
        raise ValueError("snapshot: no frames to draw")
    w_px, h_px = int(size[0]), int(size[1])
    if w_px < 16 or h_px < 16:
        raise ValueError(f"size = {size!r}: each side must be >= 16 pixels")
    if color_by != "species" and clim is None:  # one colour scale for every frame (one colour bar)
        top = max(float(_values(fr, color_by)[0].max(initial=0.0)) for fr in frames)
        clim = (0.0, top if top > 0 else 1.0)
    pl = pv.Plotter(off_screen=True, window_size=(w_px, h_px))
    pl.set_background(BACKGROUND)
    lo = np.array([np.inf, np.inf])
    hi = -lo
    bar = None
    shift = 0.0
    for fr in frames:
        off = np.array([shift, 0.0])
        shift += fr.width + gap
        rgb, limits, label = _grain_colors(fr, color_by, cmap, clim)
        if len(fr.radius):
            discs = _discs(pv, fr.x + off, fr.radius)
            colors = rgb.copy()
            if arch and fr.arch.size:
                colors[fr.arch] = ARCH_COLOR
            discs.cell_data["rgb"] = (np.clip(colors, 0, 1) * 255).astype(np.uint8)
            pl.add_mesh(discs, scalars="rgb", rgb=True, lighting=False, show_edges=False)
            if limits is not None and bar is None:
                # an invisible point cloud carries the colour map for the bar
                cloud = pv.PolyData(np.array([[fr.x[0, 0] + off[0], fr.x[0, 1], -1.0]] * 2))
                cloud.point_data[label] = np.array(limits)
                pl.add_mesh(cloud, scalars=label, cmap=cmap, clim=limits, opacity=0.0, show_scalar_bar=True,
                            scalar_bar_args=dict(title=label, vertical=True, position_x=0.88, position_y=0.1,
                                                 height=0.8, width=0.04, color="black"))
                bar = limits
        if len(fr.wall_radius):
            walls = _discs(pv, fr.walls + off, fr.wall_radius, resolution=16)
            pl.add_mesh(walls, color=WALL_COLOR, lighting=False)
        top = float(max(fr.x[:, 1].max() + fr.radius.max() if len(fr.radius) else 0.0,
                        fr.walls[:, 1].max() if len(fr.walls) else 0.0)) + 1.0
        for xs in (0.0, fr.width):
            pl.add_mesh(_bands(pv, np.array([[xs + off[0], -1.0]]), np.array([[xs + off[0], top]]), np.array([0.3])),
                        color=WALL_COLOR, lighting=False)
        (xl, xr) = fr.outlet
        pl.add_mesh(_bands(pv, np.array([[xl + off[0], 0.0]]), np.array([[xr + off[0], 0.0]]), np.array([0.15])),
                    color=OUTLET_COLOR, lighting=False)
        if force_chains and len(fr.radius) > 1:
            pairs, fn = fr.contacts()
            if len(pairs):
                widths = 0.6 * fr.radius.min() * fn / fn.max()
                keep = widths > 0.02
                ends = np.concatenate([fr.x, fr.walls])
                chains = _bands(pv, fr.x[pairs[keep, 0]] + off, ends[pairs[keep, 1]] + off, widths[keep])
                chains.points[:, 2] = 0.02
                pl.add_mesh(chains, color="black", lighting=False)
        if arch and fr.arch.size >= 2:
            p = fr.x[fr.arch] + off
            line = _bands(pv, p[:-1], p[1:], np.full(len(p) - 1, 0.12))
            line.points[:, 2] = 0.03
            pl.add_mesh(line, color=ARCH_LINE_COLOR, lighting=False)
            if angle_labels and fr.arch.size >= 3:
                from .arches import opening_angles

                ang = opening_angles(fr.x[fr.arch])
                pts = np.concatenate([p[1:-1], np.full((len(ang), 1), 0.05)], axis=1)
                pl.add_point_labels(pts, [f"{a:.0f}°" for a in ang], font_size=max(10, h_px // 60),
                                    text_color="black", shape_opacity=0.6, show_points=False, always_visible=True)
        lo = np.minimum(lo, [off[0] - 0.5, -1.5])
        hi = np.maximum(hi, [off[0] + fr.width + 0.5, top])
    text = title if title is not None else (f"t = {frames[0].time:.1f} periods" if frames[0].time else None)
    if text:
        pl.add_text(text, position="upper_left", font_size=max(10, h_px // 50), color="black")
    # frame the content: parallel projection down -z, with the colour bar's strip kept free
    usable = 0.86 if bar is not None else 1.0
    cx, cy = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
    half_h = max(0.5 * (hi[1] - lo[1]), 0.5 * (hi[0] - lo[0]) * h_px / (w_px * usable)) * 1.04
    cx_view = cx + (1.0 - usable) * half_h * w_px / h_px  # shift the content left of the bar
    pl.camera.parallel_projection = True
    pl.camera.position = (cx_view, cy, 100.0)
    pl.camera.focal_point = (cx_view, cy, 0.0)
    pl.camera.up = (0.0, 1.0, 0.0)
    pl.camera.parallel_scale = half_h
    pl.camera.clipping_range = (1.0, 200.0)
    if path is None:
        img = pl.screenshot(None, return_img=True)
    else:
        with _replacing(path) as tmp:
            img = pl.screenshot(str(tmp), return_img=True)
    pl.close()
    view = View(cx_view, cy, half_h, (w_px, h_px))
    return (img, view) if return_view else img


def timelapse(frames, path, *, fps: float = 5.0, size=(640, 480), progress=None, **options) -> int:
    """Write frames as an animated GIF (or MP4 where imageio's ffmpeg plugin is installed), each with its time
    in periods; ``options`` as for :func:`snapshot`; ``progress(done, total)``, if given, is called after each
    frame is drawn (2000 frames take minutes). Returns the number of frames written."""
    import imageio.v3 as iio

    frames = list(frames)
    images = []
    for fr in frames:
        images.append(snapshot(fr, size=size, title=f"t = {fr.time:.1f} periods", **options))
        if progress is not None:
            progress(len(images), len(frames))
    path = Path(path)
    with _replacing(path) as tmp:
        if path.suffix.lower() == ".gif":
            iio.imwrite(tmp, np.stack(images), duration=1000.0 / fps, loop=0)
        else:
            iio.imwrite(tmp, np.stack(images), fps=fps)
    return len(images)


@contextlib.contextmanager
def _replacing(path):
    """A temporary name beside ``path`` with its suffix (the writers choose the format by it), renamed over
    ``path`` once written: an existing file is replaced whole or not at all (a kill or an error mid-write leaves
    it as it was)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.warpgran-tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def export_vtp(frames, folder, *, name: str = "frame") -> Path:
    """Write each frame as ``folder/name_0000.vtp`` (points at the grain centres with point data radius,
    velocity, omega, force (3-vectors, z = 0), species, world) and a ParaView index ``folder/name.pvd`` with
    each frame's time (periods). Returns the .pvd path."""
    pv = _pyvista()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for k, fr in enumerate(frames):
        n = len(fr.radius)
        pts = np.concatenate([fr.x, np.zeros((n, 1))], axis=1)
        poly = pv.PolyData(pts)
        poly.point_data["radius"] = fr.radius
        poly.point_data["velocity"] = np.concatenate([fr.v, np.zeros((n, 1))], axis=1)
        poly.point_data["omega"] = fr.omega
        poly.point_data["force"] = np.concatenate([fr.force, np.zeros((n, 1))], axis=1)
        poly.point_data["species"] = fr.species.astype(np.int32)
        poly.point_data["world"] = np.full(n, fr.world, dtype=np.int32)
        in_arch = np.zeros(n, dtype=np.int32)
        in_arch[fr.arch] = 1
        poly.point_data["arch"] = in_arch
        fname = f"{name}_{k:04d}.vtp"
        with _replacing(folder / fname) as tmp:
            poly.save(tmp)
        entries.append(f'    <DataSet timestep="{fr.time!r}" group="" part="0" file="{fname}"/>')
    pvd = folder / f"{name}.pvd"
    write_whole(pvd, '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return pvd

