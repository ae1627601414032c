"""Scene files (TOML) -> a validated :class:`Scene` -> builder calls.

A scene is data (``scenes/*.toml``): the hopper geometry, the grains and how they are filled in, the contact
parameters, the vibration, the protocol thresholds and the numerics. :func:`load_scene` validates it with
pydantic (well-kept, and its errors name the key, the value and the allowed range; unknown keys are
refused) and keeps the file's full text (``Scene.text``) so that every result can store it.
:func:`build_fill` makes the model of the fill-and-settle stage for a batch of worlds.

Lengths in small-grain diameters d1, masses in small-grain masses, times in sqrt(d1/g) unless a key says
``periods`` (vibration periods 1/f).
"""

import concurrent.futures
import math
import os
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError
from .materials import ContactParameters, MaterialTable

__all__ = ["Scene", "load_scene", "scene_from_text", "build_fill", "geometry_of", "with_outlet"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class HopperSpec(_Strict):
    """Geometry (SPEC §1): side planes at x = 0 and x = width, inclined walls of wall particles."""

    width: float = Field(20.0, gt=0, description="W, distance between the side planes")
    outlet: float = Field(4.2, gt=0, description="L, free width between the wall-particle surfaces")
    angle: float = Field(45.0, gt=0, lt=89, description="inclined walls to the horizontal, degrees")
    wall_diameter: float = Field(1.0, gt=0)
    wall_spacing: float = Field(0.25, gt=0, description="centre-to-centre spacing of the wall particles")

    @model_validator(mode="after")
    def _outlet_fits(self):
        if self.outlet + 2 * self.wall_diameter >= self.width:
            raise ValueError(f"outlet {self.outlet} plus two wall particles does not fit in width {self.width}")
        return self


class GrainsSpec(_Strict):
    """Bidisperse grains and the fill: ``candidates`` drops uniform in [fill_height], overlapping ones deleted
    (the paper: 50000 candidates between heights 25 and 400 leave 1550-1650 grains). Mass m = d^3 (the small
    grain, d = 1, has mass 1; same density for all)."""

    diameters: list[float] = Field([1.0, 1.2], min_length=1, max_length=4)
    candidates: int = Field(50000, ge=1)
    fill_height: tuple[float, float] = (25.0, 400.0)

    @field_validator("diameters")
    @classmethod
    def _positive(cls, v):
        if any(not (math.isfinite(d) and d > 0) for d in v):
            raise ValueError(f"every diameter must be finite and > 0, got {v}")
        return v

    @field_validator("fill_height")
    @classmethod
    def _ordered(cls, v):
        if not (0 <= v[0] < v[1]):
            raise ValueError(f"fill_height must be (low, high) with 0 <= low < high, got {v}")
        return v


class ContactSpec(_Strict):
    kn: float = Field(gt=0)
    kt: float = Field(gt=0)
    gamma_n: float = Field(ge=0)
    gamma_t: float = Field(ge=0)
    mu: float = Field(ge=0)

    def parameters(self) -> ContactParameters:
        return ContactParameters(kn=self.kn, kt=self.kt, gamma_n=self.gamma_n, gamma_t=self.gamma_t, mu=self.mu)


class MaterialsSpec(_Strict):
    grain_grain: ContactSpec
    grain_wall: ContactSpec


class VibrationSpec(_Strict):
    """Vertical vibration of the inclined walls: y0 + A sin(2 pi f t) with A = Gamma sqrt(2) / (2 pi f)^2."""

    frequency: float = Field(10.0, gt=0, description="f in sqrt(g/d1)")
    gamma: list[float] = Field([2.8, 5.6, 8.4, 11.2, 14.0], min_length=1)

    @field_validator("gamma")
    @classmethod
    def _positive(cls, v):
        if any(not (math.isfinite(g) and g > 0) for g in v):
            raise ValueError(f"every gamma must be finite and > 0, got {v}")
        return v

    def amplitude(self, gamma: float) -> float:
        return gamma * math.sqrt(2.0) / (2.0 * math.pi * self.frequency) ** 2


class ProtocolSpec(_Strict):
    """Thresholds of the clog-unclog protocol (SPEC §3)."""

    settle_kinetic_energy: float = Field(1e-12, gt=0, description="settled when total KE is below this")
    settle_time: float = Field(200.0, gt=0, description="or when this time (sqrt(d1/g)) has passed")
    clog_time: float = Field(20.0, gt=0, description="no exit for this long (sqrt(d1/g)) means clogged")
    clog_kinetic_energy: float = Field(1e-6, gt=0, description="and total KE below this")
    clog_time_max: float = Field(200.0, gt=0, description="or no exit for this long (sqrt(d1/g)), whatever the KE")
    min_grains: int = Field(600, ge=0, description="clogs with fewer grains left are rejected")
    t_max_periods: float = Field(2e6, gt=0, description="censoring time of the unclogging, vibration periods")

    @model_validator(mode="after")
    def _clog_times_ordered(self):
        if self.clog_time_max < self.clog_time:
            raise ValueError(f"clog_time_max = {self.clog_time_max} must be >= clog_time = {self.clog_time}")
        return self


class NumericsSpec(_Strict):
    dt: float = Field(1e-4, gt=0)
    precision: Literal["float32", "float64", "mixed"] = Field(
        "float32", description="float32, float64, or mixed: float64 positions and float32 the rest (Precision)")
    skin: float = Field(0.2, gt=0)
    neighbor_capacity: int = Field(32, ge=1)


class Scene(_Strict):
    """A validated scene; ``text`` is the file's full text and ``path`` where it came from."""

    name: str
    hopper: HopperSpec = HopperSpec()
    grains: GrainsSpec = GrainsSpec()
    materials: MaterialsSpec
    vibration: VibrationSpec = VibrationSpec()
    protocol: ProtocolSpec = ProtocolSpec()
    numerics: NumericsSpec = NumericsSpec()
    text: str = ""
    path: str = ""

    @model_validator(mode="after")
    def _skin_covers_vibration(self):
        a = max(self.vibration.amplitude(g) for g in self.vibration.gamma)
        if a >= self.numerics.skin:
            raise ValueError(f"numerics.skin = {self.numerics.skin} must exceed the largest vibration amplitude {a:.3g}")
        return self


def load_scene(path) -> Scene:
    """Read and validate a scene file; errors name the key, the value and what is allowed."""
    p = Path(path)
    return scene_from_text(p.read_text(), path=str(p))


def scene_from_text(text: str, path: str = "<text>") -> Scene:
    """Validate a scene's TOML text (as stored with every result), like :func:`load_scene`."""
    p = path
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None
    try:
        return Scene(**data, text=text, path=str(p))
    except ValidationError as e:
        lines = []
        for err in e.errors():
            key = ".".join(str(k) for k in err["loc"])
            value = err.get("input")
            lines.append(f"  {key} = {value!r}: {err['msg']}")
        raise ConfigError(f"{p}: invalid scene\n" + "\n".join(lines)) from None


def with_outlet(scene: Scene, outlet: float) -> Scene:
    """The scene with outlet width L = ``outlet``, validated like a file (a ConfigError names the key)."""
    if outlet == scene.hopper.outlet:
        return scene
    data = scene.model_dump()
    data["hopper"]["outlet"] = float(outlet)
    try:
        return Scene(**data)
    except ValidationError as e:
        raise ConfigError("; ".join(f"{'.'.join(map(str, err['loc']))} = {err.get('input')!r}: {err['msg']}"
                                    for err in e.errors())) from None


def _materials(scene: Scene):
    from .hopper import GRAIN, WALL

    table = MaterialTable(2)
    table.set(GRAIN, GRAIN, scene.materials.grain_grain.parameters())
    table.set(GRAIN, WALL, scene.materials.grain_wall.parameters())
    table.set(WALL, WALL, scene.materials.grain_wall.parameters())
    return table


def geometry_of(scene: Scene):
    """The scene's :class:`~warpgran.hopper.HopperGeometry`."""
    from . import hopper as hp

    h = scene.hopper
    return hp.HopperGeometry(width=h.width, outlet=h.outlet, angle=h.angle, wall_diameter=h.wall_diameter,
                             wall_spacing=h.wall_spacing)


def build_fill(scene: Scene, *, seeds, device="cpu", gamma=None, pair_list=None):
    """The fill-and-settle model of ``len(seeds)`` worlds: each world filled by the scene's random drop with
    its own seed, outlet closed by the lid, inclined walls ready to vibrate at ``gamma`` (default the scene's
    first; the amplitude starts at 0, the protocol switches it on). Returns the Model and the wall-particle
    indices of the lids (to open with :meth:`warpgran.simulate.Simulator.remove_wall_particles`)."""
    from . import hopper as hp
    from .model import ModelBuilder

    geom = geometry_of(scene)
    seeds = list(seeds)
    b = ModelBuilder(materials=_materials(scene), world_count=len(seeds))
    radii = tuple(0.5 * d for d in scene.grains.diameters)
    top = 0.0
    lids = []

    def fill(seed):
        return hp.random_fill(geom, scene.grains.candidates, np.random.default_rng(seed), radii=radii,
                              y_range=scene.grains.fill_height)

    # each world's fill depends on its seed alone; numpy releases the GIL in the array work, so threads fill
    # a batch faster (0.5 s per paper fill on one core; 64 fills in 11.5 s on 2 cores, 2026-12-16)
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(len(seeds), os.cpu_count() or 1))) as ex:
        fills = list(ex.map(fill, seeds))
    for w, (pos, rad) in enumerate(fills):
        b.add_grains(world=w, positions=pos, radii=rad, masses=(2.0 * rad) ** 3, material=hp.GRAIN)
        lids.append(hp.add_hopper(b, geom, world=w, lid=True, moving=True))
        top = max(top, float(pos[:, 1].max()) if len(pos) else 0.0)
    hp.add_side_planes(b, geom)
    b.set_vibration(amplitude=np.zeros(len(seeds)), frequency=scene.vibration.frequency, start=np.zeros(len(seeds)))
    # the neighbour grid is the scene's (not the batch's highest grain), so a world's fill does not depend on
    # the other seeds of its batch
    model = b.finalize(device, precision=scene.numerics.precision,
                       domain=(0.0, -2.0, geom.width, max(top, scene.grains.fill_height[1]) + 2.0),
                       pair_list=pair_list)
    return model, np.concatenate(lids)
