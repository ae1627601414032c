"""Scene files (TOML) -> a validated :class:`Scene` -> builder calls.

A scene is data (``scenes/*.toml``): the hopper geometry, the grains and how they are filled in, the contact
parameters, the vibration, the protocol thresholds and the numerics. :func:`load_scene` validates it with
pydantic and keeps the file's full text (``Scene.text``) so that every result can store it.
:func:`build_fill` makes the model of the fill-and-settle stage for a batch of worlds.

Required keys: ``name``, ``hopper.width``, ``hopper.outlet`` and ``materials`` (both contact tables,
``grain_grain`` and ``grain_wall``, each with all of kn, kt, gamma_n, gamma_t, mu). The width and the outlet
define the study (a clogging study is a function of L and W), and a contact law has no neutral value, so a
scene that forgets one of them must not silently run another experiment (a missing outlet used to become the
paper's 4.2). Every other key may be left out and then takes the paper's value (SPEC §1, §3: the field
defaults below), or warpgran's stated choice where the paper gives none (the precision,
:data:`warpgran.precision.DEFAULT_PRECISION`).

Refused at load, before anything runs: unknown keys; values of another TOML type than the key's (a string or
a boolean for a number, a float for an integer, a scalar for a table: validation is strict, since lax
conversion would turn ``width = "20"`` or ``width = true`` into a number); NaN and infinities anywhere;
values out of range; and combinations that cannot run: the outlet and its two wall particles wider than the
hopper, an outlet read centre to centre that leaves no free width, a vibration amplitude not inside the
neighbour skin, a time step that does not make one vibration period a whole even number of steps. Every
refusal, including an unreadable file and text that is not TOML, is one :class:`~warpgran.errors.ConfigError`
whose message is one line: where the scene came from, then each problem (``key = value: what is allowed``)
joined by ``; ``.

Lengths in small-grain diameters d1, masses in small-grain masses, times in sqrt(d1/g), frequencies in
sqrt(g/d1), unless a key says ``periods`` (vibration periods 1/f).

The table ``[readings]`` holds the paper's unstated choices (SPEC §1; docs/scenes.md, docs/paper_run.md):
``readings.wall_mass`` ("frozen" | "particle", the m_eff of a grain-wall-particle contact,
:class:`warpgran.model.WallMass`) and ``readings.outlet`` ("surface" | "centre", how L is measured,
:mod:`warpgran.hopper`). Their defaults are warpgran's readings before the options existed, bitwise.
"""

import concurrent.futures
import json
import math
import numbers
import os
import re
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from . import _check
from .errors import ConfigError
from .hopper import DEFAULT_OUTLET_READING, OUTLET_READINGS
from .materials import (CONTACT_SCHEMES, DEFAULT_CONTACT_SCHEME, DEFAULT_WALL_MASS, WALL_MASSES, ContactParameters,
                        MaterialTable)
from .precision import DEFAULT_PRECISION, PRECISIONS
from .waveforms import whole_periods

__all__ = ["Scene", "load_scene", "scene_from_text", "build_fill", "geometry_of", "with_outlet"]

# Grains and neighbour slots are indexed by int32 on the device, and every fill candidate may become a grain:
# a count beyond int32 (_check.INT32_MAX) cannot run, so it is refused at load rather than deep in a build.


class _Strict(BaseModel):
    # strict: a TOML value of the wrong type is refused, not converted (an integer for a real is the one
    # conversion allowed, ``width = 20``); allow_inf_nan=False: TOML's nan and inf are no scene values
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class HopperSpec(_Strict):
    """Geometry (SPEC §1): side planes at x = 0 and x = width, inclined walls of wall particles. ``width``
    and ``outlet`` are required (they define the study); the rest default to the paper's values."""

    width: float = Field(gt=0, description="W, distance between the side planes (d1)")
    outlet: float = Field(gt=0, description="L (d1): the free width between the wall-particle surfaces, or with "
                                            "readings.outlet = 'centre' the distance between their centres")
    angle: float = Field(45.0, gt=0, lt=89, description="inclined walls to the horizontal, degrees")
    wall_diameter: float = Field(1.0, gt=0, description="d1")
    wall_spacing: float = Field(0.25, gt=0, description="centre-to-centre spacing of the wall particles (d1)")

    @model_validator(mode="after")
    def _outlet_fits(self):
        # written as "not <" so that an overflow to inf is refused too
        if not (self.outlet + 2 * self.wall_diameter < self.width):
            raise ValueError(f"outlet = {self.outlet!r} plus two wall particles of wall_diameter = "
                             f"{self.wall_diameter!r} does not fit in width = {self.width!r}")
        return self


class GrainsSpec(_Strict):
    """Bidisperse grains and the fill: ``candidates`` drops uniform in [fill_height], overlapping ones deleted
    (the paper: 50000 candidates between heights 25 and 400 leave 1550-1650 grains). Mass m = d^3 (the small
    grain, d = 1, has mass 1; same density for all)."""

    diameters: list[float] = Field([1.0, 1.2], min_length=1, max_length=4, description="d1")
    candidates: int = Field(50000, ge=1, le=_check.INT32_MAX)
    fill_height: tuple[float, float] = Field((25.0, 400.0), description="(low, high), d1")

    @field_validator("diameters")
    @classmethod
    def _positive(cls, v):
        if any(not (math.isfinite(d) and d > 0) for d in v):
            raise ValueError("every diameter must be finite and > 0")
        return v

    @field_validator("fill_height", mode="before")
    @classmethod
    def _array_is_a_pair(cls, v):
        # TOML has arrays, not tuples; strict validation takes a tuple only, so the array becomes one here
        return tuple(v) if isinstance(v, list) else v

    @field_validator("fill_height")
    @classmethod
    def _ordered(cls, v):
        if not (0 <= v[0] < v[1]):
            raise ValueError("fill_height must be [low, high] with 0 <= low < high")
        return v


class ContactSpec(_Strict):
    """One contact law (SPEC §2, LAMMPS gran/hertz/history); every key is required: none has a neutral value."""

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
            raise ValueError("every gamma must be finite and > 0")
        twice = sorted({g for g in v if v.count(g) > 1})
        if twice:  # every replica would run twice and be counted twice
            raise ValueError(f"gamma {', '.join(f'{g:g}' for g in twice)} given twice; each value once")
        return v

    def amplitude(self, gamma: float) -> float:
        """A = Gamma sqrt(2) / (2 pi f)^2 in d1, evaluated as written (the wall motion, and so every run, is
        bitwise that of earlier versions). Where (2 pi f)^2 is not a finite positive float (an absurd f: ``**``
        raises OverflowError for a huge one and w*w underflows to 0 for a tiny one) it is divided by w twice,
        which gives 0 or inf, never an exception or NaN, for validation to refuse."""
        w = 2.0 * math.pi * self.frequency
        w2 = w * w
        if math.isfinite(w2) and w2 > 0.0:
            return gamma * math.sqrt(2.0) / (2.0 * math.pi * self.frequency) ** 2
        return (gamma / w) * (math.sqrt(2.0) / w)


class ProtocolSpec(_Strict):
    """Thresholds of the clog-unclog protocol (SPEC §3)."""

    settle_kinetic_energy: float = Field(1e-12, gt=0, description="settled when total KE is below this")
    settle_time: float = Field(200.0, gt=0, description="or when this time (sqrt(d1/g)) has passed")
    clog_time: float = Field(20.0, gt=0, description="no exit for this long (sqrt(d1/g)) means clogged")
    clog_kinetic_energy: float = Field(1e-6, gt=0, description="and total KE below this")
    clog_time_max: float = Field(200.0, gt=0, description="or no exit for this long (sqrt(d1/g)), whatever the KE")
    min_grains: int = Field(600, ge=0, le=_check.INT32_MAX, description="clogs with fewer grains left are rejected")
    t_max_periods: float = Field(2e6, gt=0, description="censoring time of the unclogging, vibration periods")

    @field_validator("t_max_periods")
    @classmethod
    def _whole_periods(cls, v):
        return whole_periods(v)

    @model_validator(mode="after")
    def _clog_times_ordered(self):
        if self.clog_time_max < self.clog_time:
            raise ValueError(f"clog_time_max = {self.clog_time_max!r} must be >= clog_time = {self.clog_time!r}")
        return self


class NumericsSpec(_Strict):
    dt: float = Field(1e-4, gt=0, description="time step, sqrt(d1/g); see Scene for the rule it obeys")
    precision: Literal[PRECISIONS] = Field(
        DEFAULT_PRECISION, description="float32, float64, or mixed: float64 positions and float32 the rest "
                                       "(Precision); the default float64 says why in warpgran.precision")
    skin: float = Field(0.2, gt=0, description="neighbour-list skin, d1")
    neighbor_capacity: int = Field(32, ge=1, le=_check.INT32_MAX)
    contact_scheme: Literal[CONTACT_SCHEMES] = Field(
        DEFAULT_CONTACT_SCHEME, description="lammps (bitwise LAMMPS, first order in dt) or second_order (the "
                                            "contact law's velocities at the times they belong to; "
                                            "warpgran.model.ContactScheme)")


class ReadingsSpec(_Strict):
    """The paper's unstated choices (SPEC §1), each a reading of what the paper writes; the defaults are warpgran's
    readings before the options existed (bitwise the same runs)."""

    wall_mass: Literal[WALL_MASSES] = Field(
        DEFAULT_WALL_MASS, description="frozen: m_eff = m_grain against a wall particle (LAMMPS fix freeze); "
                                       "particle: m_eff = m_grain m_w / (m_grain + m_w), m_w = wall_diameter^3 "
                                       "(LAMMPS fix move alone; warpgran.model.WallMass). Flat planes: m_grain")
    outlet: Literal[OUTLET_READINGS] = Field(
        DEFAULT_OUTLET_READING, description="surface: hopper.outlet is the free width between the two lowest "
                                            "wall-particle surfaces; centre: the distance between their centres "
                                            "(a free width of outlet - wall_diameter)")


class Scene(_Strict):
    """A validated scene; ``text`` is the file's full text and ``path`` where it came from.

    Across tables: the largest vibration amplitude must be inside ``numerics.skin`` (the wall particles move
    that far between list rebuilds), and one vibration period 1/(f dt) must be a whole even number of steps
    (within 1e-9 relative): the unclogging stage checks once per period, and its step alternates two state
    buffers, so a check can only fall on an even step."""

    name: str = Field(min_length=1)
    hopper: HopperSpec
    grains: GrainsSpec = GrainsSpec()
    materials: MaterialsSpec
    vibration: VibrationSpec = VibrationSpec()
    protocol: ProtocolSpec = ProtocolSpec()
    numerics: NumericsSpec = NumericsSpec()
    readings: ReadingsSpec = ReadingsSpec()
    text: str = ""
    path: str = ""

    @property
    def steps_per_period(self) -> int:
        """Steps of one vibration period, 1/(f dt): a whole even number, as validated on load. The one place it
        is derived; a results file stores it (docs/results.md)."""
        return round(1.0 / (self.vibration.frequency * self.numerics.dt))

    @model_validator(mode="after")
    def _tables_agree(self):
        # both checks are made and reported together, so one load names every cross-table problem
        problems = [p for p in (self._outlet_problem(), self._skin_problem(), self._period_problem(),
                                self._grains_problem()) if p]
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _grains_problem(self) -> str | None:
        # every clog would be rejected, after filling max_seeds hoppers (minutes of work for nothing)
        if self.protocol.min_grains > self.grains.candidates:
            return (f"protocol.min_grains = {self.protocol.min_grains} exceeds grains.candidates = "
                    f"{self.grains.candidates}: no clog could keep that many grains")
        return None

    def _outlet_problem(self) -> str | None:
        # hopper's own check (outlet + 2 wall_diameter < width) holds under both readings: it is the exact fit for
        # "surface" and stricter than the centre reading's outlet + wall_diameter < width
        h = self.hopper
        if self.readings.outlet == "centre" and not (h.outlet > h.wall_diameter):
            return (f"hopper.outlet = {h.outlet!r} with readings.outlet = 'centre' leaves no free width: it must "
                    f"exceed hopper.wall_diameter = {h.wall_diameter!r} (the free width is outlet - wall_diameter)")
        return None

    def _skin_problem(self) -> str | None:
        a = max(self.vibration.amplitude(g) for g in self.vibration.gamma)
        if not (a < self.numerics.skin):
            return (f"numerics.skin = {self.numerics.skin!r} must exceed the largest vibration amplitude {a:.3g} "
                    f"(vibration.gamma up to {max(self.vibration.gamma)!r})")
        return None

    def _period_problem(self) -> str | None:
        f, dt = self.vibration.frequency, self.numerics.dt
        fdt = f * dt
        steps = 1.0 / fdt if fdt > 0 else math.inf  # f dt underflows to 0 only for absurd values
        if not math.isfinite(steps):
            return (f"numerics.dt = {dt!r}: one vibration period (vibration.frequency = {f!r}) is more steps than "
                    "a float can count")
        half = round(steps / 2)
        if half >= 1 and abs(steps - 2 * half) <= 1e-9 * steps:
            return None
        k = max(1, math.floor(steps / 2))
        near = " or ".join(f"{1.0 / (f * 2 * j):.6g} ({2 * j:.6g} steps)" for j in ((k, k + 1) if steps > 2 else (k,)))
        return (f"numerics.dt = {dt!r}: one vibration period 1/(f dt) is {steps:.6g} steps (vibration.frequency = "
                f"{f!r}); it must be a whole even number >= 2, since the unclogging stage checks once per period "
                f"and its step alternates two state buffers: nearest allowed dt = {near}")


# -- one-line messages ---------------------------------------------------------------------------------------

_NOT_IN_FILE = ("text", "path")  # Scene fields that load_scene sets itself
_SHOWN_CHARS = 60  # a value's repr is cut to this many characters
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_TOML_TYPE = {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}
_EXPECTED = {"float_type": "a number", "int_type": "an integer", "string_type": "a string", "list_type": "an array",
             "tuple_type": "an array", "model_type": "a table", "dict_type": "a table",
             "model_attributes_type": "a table"}
_BOUND = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="), "less_than": ("lt", "<"),
          "less_than_equal": ("le", "<=")}


def _key(loc) -> str:
    """``hopper.outlet``, ``vibration.gamma[2]``; a key that is not a bare TOML key is quoted (so that a key
    with a newline or a dot cannot break the message or pass for a path)."""
    out = ""
    for k in loc:
        if isinstance(k, int):
            out += f"[{k}]"
        else:
            k = str(k)
            out += ("." if out else "") + (k if _BARE_KEY.fullmatch(k) else json.dumps(k))
    return out


def _bound(x) -> str:
    """A range bound as written in the scene (0, not 0.0; pydantic hands bounds over as floats)."""
    return repr(int(x)) if isinstance(x, float) and x.is_integer() and abs(x) < 2**53 else repr(x)


def _shown(value) -> str:
    try:
        text = repr(value)
    except ValueError:  # an int of more digits than Python converts to text (sys.get_int_max_str_digits)
        text = f"<integer of {value.bit_length()} bits>"
    except RecursionError:
        text = "<nested too deeply>"
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS - 3] + "..."


def _spec_at(loc):
    """The spec class (a pydantic model) at ``loc`` under :class:`Scene`, or None where loc is no table."""
    cls = Scene
    for k in loc:
        field = cls.model_fields.get(k) if isinstance(k, str) else None
        if field is None or not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)):
            return None
        cls = field.annotation
    return cls


def _file_keys(cls) -> list[str]:
    return [k for k in cls.model_fields if not (cls is Scene and k in _NOT_IN_FILE)]


def _problem(err) -> str:
    """One pydantic error as ``key = value: what is allowed`` (no value where it would be the parent table)."""
    loc, kind, value, ctx = tuple(err["loc"]), err["type"], err.get("input"), err.get("ctx") or {}
    key = _key(loc)
    if kind == "missing":
        spec = _spec_at(loc)
        if spec is None:
            return f"{key}: required key missing"
        need = [f"{key}.{k}" for k, f in spec.model_fields.items() if f.is_required()]
        return f"{key}: required table missing" + (f" (required keys: {', '.join(need)})" if need else "")
    if kind == "extra_forbidden":
        spec = _spec_at(loc[:-1])
        allowed = f" (allowed: {', '.join(_file_keys(spec))})" if spec is not None else ""
        return f"{key}: unknown key{allowed}"
    if kind == "value_error":
        msg = str(ctx.get("error", err["msg"]))
        if isinstance(value, (dict, BaseModel)):  # a table's own check: its message names the keys
            return f"{key}: {msg}" if key else msg
        return f"{key} = {_shown(value)}: {msg}"
    shown = f"{key} = {_shown(value)}"
    if kind in _EXPECTED:
        if kind == "float_type" and type(value) is int:
            return f"{shown}: must be a number within the float range (magnitude below 1.8e308)"
        got = _TOML_TYPE.get(type(value), type(value).__name__)
        return f"{shown}: must be {_EXPECTED[kind]}, not {'an' if got[0] in 'aeiou' else 'a'} {got}"
    if kind in _BOUND:
        name, op = _BOUND[kind]
        return f"{shown}: must be {op} {_bound(ctx.get(name))}"
    if kind == "finite_number":
        return f"{shown}: must be finite (nan and inf are not scene values)"
    if kind == "literal_error":
        return f"{shown}: must be one of {ctx.get('expected')}"
    if kind in ("too_short", "too_long"):
        bound = ("at least", ctx.get("min_length")) if kind == "too_short" else ("at most", ctx.get("max_length"))
        return f"{shown}: must have {bound[0]} {bound[1]} items, has {ctx.get('actual_length')}"
    if kind == "string_too_short":
        return f"{shown}: must not be empty"
    return f"{shown}: {err['msg'].replace('Input should be', 'must be')}"


def _describe(error: ValidationError) -> list[str]:
    """Every problem of a failed validation, one short phrase each (see :func:`_problem`)."""
    return [_problem(err) for err in error.errors()]


def _invalid(where: str, problems: list[str]) -> ConfigError:
    """The ConfigError of a refused scene: ``<where>: invalid scene: p1; p2``, on one line whatever the
    parts hold (a path or a message with a line break included)."""
    return ConfigError(" ".join(f"{where}: invalid scene: {'; '.join(problems)}".splitlines()))


def _error(text: str) -> ConfigError:
    """A ConfigError of one line (a path may hold a line break)."""
    return ConfigError(" ".join(str(text).splitlines()))


# -- loading -------------------------------------------------------------------------------------------------

def load_scene(path) -> Scene:
    """Read and validate a scene file (UTF-8 TOML, as the TOML standard says); every problem, an unreadable
    file included, is one :class:`~warpgran.errors.ConfigError` of one line naming the key, the value and
    what is allowed."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise _error(f"{p}: no such file") from None
    except IsADirectoryError:
        raise _error(f"{p}: is a directory, not a scene file") from None
    except PermissionError:
        raise _error(f"{p}: permission denied") from None
    except (OSError, ValueError) as e:  # ValueError: a path with a NUL byte
        raise _error(f"{p}: cannot be read ({getattr(e, 'strerror', None) or e})") from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (some editors write one) is no part of the TOML
    except UnicodeDecodeError as e:
        raise _error(f"{p}: not a text file (not UTF-8 at byte {e.start})") from None
    return scene_from_text(text, path=str(p))


def scene_from_text(text: str, path: str = "<text>") -> Scene:
    """Validate a scene's TOML text (as stored with every result), like :func:`load_scene`."""
    p = str(path)
    if not isinstance(text, str):
        raise _error(f"{p}: a scene is text, not {type(text).__name__}")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise _error(f"{p}: not valid TOML: {e}") from None
    except ValueError as e:  # an integer literal of more digits than Python converts
        raise _error(f"{p}: not valid TOML: {e}") from None
    except RecursionError:
        raise _error(f"{p}: not valid TOML: arrays or tables nested too deeply") from None
    # text and path are Scene fields that this function sets; in the file they are unknown keys
    problems = [f"{k}: unknown key (allowed: {', '.join(_file_keys(Scene))})" for k in _NOT_IN_FILE if k in data]
    content = {k: v for k, v in data.items() if k not in _NOT_IN_FILE}
    try:
        scene = Scene.model_validate({**content, "text": text, "path": p})
    except ValidationError as e:
        problems += _describe(e)
    if problems:
        raise _invalid(p, problems)
    return scene


def with_outlet(scene: Scene, outlet: float) -> Scene:
    """The scene with outlet width L = ``outlet`` (d1), validated like a file (a ConfigError names the key)."""
    # a number of any kind (numpy's included) becomes a float; anything else (or an int beyond the float
    # range) goes to validation as it is, to be refused there with the key and the type
    value = outlet
    if isinstance(outlet, numbers.Real) and not isinstance(outlet, bool):
        try:
            value = float(outlet)
        except OverflowError:
            pass
        if value == scene.hopper.outlet:
            return scene
    data = scene.model_dump()
    data["hopper"]["outlet"] = value
    try:
        return Scene.model_validate(data)
    except ValidationError as e:
        raise _invalid(scene.path or scene.name, _describe(e)) from None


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
                             wall_spacing=h.wall_spacing, outlet_reading=scene.readings.outlet)


def build_fill(scene: Scene, *, seeds, device="cpu", gamma=None, pair_list=None):
    """The fill-and-settle model of ``len(seeds)`` worlds: each world filled by the scene's random drop with
    its own seed, outlet closed by the lid, inclined walls ready to vibrate at ``gamma`` (default the scene's
    first; the amplitude starts at 0, the protocol switches it on). Returns the Model and the wall-particle
    indices of the lids (to open with :meth:`warpgran.simulate.Simulator.remove_wall_particles`)."""
    from . import hopper as hp
    from .model import ModelBuilder, _device

    dev = _device(device)  # a device that cannot be used: one line, before the fills
    geom = geometry_of(scene)
    seeds = list(seeds)
    b = ModelBuilder(materials=_materials(scene), world_count=len(seeds))
    radii = tuple(0.5 * d for d in scene.grains.diameters)
    top = 0.0
    lids = []

    def fill(part):
        return hp.random_fills(geom, scene.grains.candidates, part, radii=radii, y_range=scene.grains.fill_height,
                               device=dev)

    # each world's fill depends on its seed alone (hopper.random_fills: the same grains as random_fill, the overlap
    # rule in a kernel). On a GPU one call takes the batch; on the CPU, where a kernel runs on one thread and a
    # launch releases the GIL, the seeds are shared among threads, one per core (64 paper fills: 1.6 s on 2 cores,
    # against 6.5 s for random_fill in two threads; tools/bench_fill.py, 2026-12-24)
    if dev.is_cuda:
        fills = fill(seeds)
    else:
        workers = max(1, min(len(seeds), os.cpu_count() or 1))
        size = max(1, min(hp.FILL_WORLDS_PER_LAUNCH, -(-len(seeds) // workers)))
        with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as ex:
            fills = [f for part in ex.map(fill, [seeds[k:k + size] for k in range(0, len(seeds), size)]) for f in part]
    for w, (pos, rad) in enumerate(fills):
        b.add_grains(world=w, positions=pos, radii=rad, masses=(2.0 * rad) ** 3, material=hp.GRAIN)
        lids.append(hp.add_hopper(b, geom, world=w, lid=True, moving=True))
        top = max(top, float(pos[:, 1].max()) if len(pos) else 0.0)
    hp.add_side_planes(b, geom)
    b.set_vibration(amplitude=np.zeros(len(seeds)), frequency=scene.vibration.frequency,
                    start_step=np.zeros(len(seeds)))
    # the neighbour grid is the scene's (not the batch's highest grain), so a world's fill does not depend on
    # the other seeds of its batch
    model = b.finalize(device, precision=scene.numerics.precision,
                       domain=(0.0, -2.0, geom.width, max(top, scene.grains.fill_height[1]) + 2.0),
                       pair_list=pair_list,
                       contact_scheme=scene.numerics.contact_scheme, wall_mass=scene.readings.wall_mass)
    return model, np.concatenate(lids)
