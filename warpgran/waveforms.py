"""Wall waveforms: the vertical displacement y(t) of a world's inclined walls, for the protocol lab.

t is the time since the world's own start (whole steps times dt, :mod:`warpgran.walls`), lengths in d1, times in
sqrt(d1/g), accelerations in g (= 1 in these units). Every waveform starts at y(0) = 0, and the wall velocity
the contact law sees is the exact derivative v = dy/dt of the displacement used for the positions (each kind's
closed forms below; the device evaluates the same formulas, :mod:`warpgran.walls`). Kinds:

``sine``            y = A sin(w t), w = 2 pi f: the scene's vibration (``Gamma`` = A w^2 / sqrt(2), SPEC §1, is
                    its RMS acceleration), bitwise the same wall motion as ``warpgran run``.
``trapezoid``       a square wave of amplitude A and period T = 1/f with finite rise time t_r: plateaus at +-A
                    joined by raised-cosine edges y = -+A cos(pi s / t_r), s in [0, t_r] the time into the
                    edge; t = 0 is the middle of a rising edge. On the edges v = +-A (pi / t_r) sin(pi s / t_r),
                    so the velocity is continuous and bounded by A pi / t_r (0 at both ends of an edge), and the
                    acceleration a = +-A (pi / t_r)^2 cos(pi s / t_r) is bounded and jumps to 0 at the plateaus.
                    t_r = T/2 leaves no plateau (a smooth triangle-like wave); a short t_r is a square wave.
``pulse``           a tap of duration tau every T_p (tapping experiments): y = A (1 - cos(2 pi s / tau)) / 2 for
                    s = t mod T_p < tau, else 0: a raised-cosine lift and return, v continuous, a bounded.
``ramp``            y = A(t) sin(w t) with A(t) = min(A0 + A' t, A_max): the amplitude rising at a rate
                    (given as Gamma rising by ``gamma_rate`` per period), v = A'(t) sin(w t) + A(t) w cos(w t).
``two_frequency``   y = A1 sin(w1 t) + A2 (sin(w2 t + phi) - sin(phi)).
``noise``           band-limited noise by the spectral representation method (Shinozuka & Deodatis, Appl. Mech.
                    Rev. 44, 191 (1991)): y = sum_k a_k (sin(w_k t + phi_k) - sin(phi_k)), k = 1..M, with
                    w_k = w_lo + (k - 1 + u_k) (w_hi - w_lo) / M, u_k and phi_k / 2 pi uniform on [0, 1) drawn
                    from the waveform's seed and the replica's fill seed (so every replica has its own
                    realisation, the same in any slot and batch), and a_k w_k^2 = a_rms sqrt(2 / M): a flat
                    acceleration spectrum over the band whose time-averaged RMS is exactly a_rms.

Levels: each waveform is given by its displacement amplitude (``amplitude``, d1) or by its time-averaged RMS
acceleration (``rms_acceleration``, g; ``gamma`` is the same for the sine, as in scenes) or its peak
acceleration (``peak_acceleration``, g), so that protocols compare at matched acceleration. The RMS
accelerations over one period (the time average over many for the noise and two frequencies):

    sine       A w^2 / sqrt(2)                  trapezoid  A pi^2 / sqrt(t_r^3 T)
    pulse      A pi^2 sqrt(2 / (tau^3 T_p))     two_freq.  sqrt((A1^2 w1^4 + A2^2 w2^4) / 2)   (f1 != f2)

and the peaks A w^2, A pi^2 / t_r^2, 2 pi^2 A / tau^2, A1 w1^2 + A2 w2^2 (the supremum over t for
incommensurate frequencies). A ramp has neither (it changes with time) and the noise no peak; what a replica
saw up to its unclogging is measured during the run (:class:`warpgran.walls.WallCost`).
"""

import dataclasses
import enum
import math
import tomllib
import unicodedata
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError

__all__ = ["WaveformKind", "Waveform", "Lab", "load_lab", "lab_from_text", "PARAM_COUNT", "MAX_MODES", "whole_periods"]

PARAM_COUNT = 8
"""float64 parameters per world on the device (``Control.waveform_params``); the layout of each kind is
:meth:`Waveform.device_params`'s."""

MAX_MODES = 256
"""The most modes a noise waveform may have (the device sums them at every step: they cost time)."""


def whole_periods(v: float) -> float:
    """A censoring time t_max in periods, refused unless whole: the unclogging is looked at once per period, so a
    replica is followed to the first look at or past t_max (t_max = 3.5 would follow it to 4 and record 3.5). The
    rule of a scene's ``protocol.t_max_periods`` and a lab file's ``t_max_periods`` (kept here, below both
    loaders: warpgran.scene imports this module, not the other way round)."""
    if not (math.isfinite(v) and float(v).is_integer()):
        raise ValueError(f"{v!r} periods: must be a whole number of periods (the unclogging is looked at once "
                         "per period)")
    return v


class WaveformKind(enum.Enum):
    SINE = "sine"
    TRAPEZOID = "trapezoid"
    PULSE = "pulse"
    RAMP = "ramp"
    TWO_FREQUENCY = "two_frequency"
    NOISE = "noise"

    @property
    def code(self) -> int:
        """The kind's id on the device (``Control.waveform_kind``)."""
        return list(WaveformKind).index(self)


@dataclasses.dataclass(frozen=True)
class Waveform:
    """One wall motion: ``name``, ``kind`` and its parameters in simulation units (``params``, the kind's
    closed-form parameters by name: amplitude, frequency, rise, duration, interval, amplitude_rate,
    amplitude_max, amplitude2, frequency2, phase, band, modes, seed; only those of the kind). ``spec``: the table
    it was given as (for the results file)."""

    name: str
    kind: WaveformKind
    params: dict
    spec: dict = dataclasses.field(default_factory=dict, compare=False)

    # -- the closed forms (host, float64 numpy: the tests' reference and the lab's nominal levels) ----------------
    def motion(self, t, *, fill_seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(y, v, a) at times ``t`` (any shape) since the start; ``fill_seed`` picks the noise realisation."""
        t = np.asarray(t, dtype=np.float64)
        p, k = self.params, self.kind
        if k is WaveformKind.SINE:
            w = 2.0 * math.pi * p["frequency"]
            return _sine(p["amplitude"], w, t)
        if k is WaveformKind.TRAPEZOID:
            return _trapezoid(p["amplitude"], 1.0 / p["frequency"], p["rise"], t)
        if k is WaveformKind.PULSE:
            return _pulse(p["amplitude"], p["duration"], p["interval"], t)
        if k is WaveformKind.RAMP:
            w = 2.0 * math.pi * p["frequency"]
            raw = p["amplitude"] + p["amplitude_rate"] * t
            capped = raw >= p["amplitude_max"]
            amp = np.where(capped, p["amplitude_max"], raw)
            rate = np.where(capped, 0.0, p["amplitude_rate"])
            s, c = np.sin(w * t), np.cos(w * t)
            return amp * s, rate * s + amp * w * c, 2.0 * rate * w * c - amp * w * w * s
        if k is WaveformKind.TWO_FREQUENCY:
            w1, w2, phi = 2.0 * math.pi * p["frequency"], 2.0 * math.pi * p["frequency2"], p["phase"]
            y1, v1, a1 = _sine(p["amplitude"], w1, t)
            y2, v2, a2 = _sine(p["amplitude2"], w2, t, phi)
            return y1 + y2 - p["amplitude2"] * math.sin(phi), v1 + v2, a1 + a2
        modes = self.noise_modes(fill_seed)
        y = v = a = np.zeros_like(t)
        for amp, w, phi in modes:
            yk, vk, ak = _sine(amp, w, t, phi)
            y, v, a = y + yk - amp * math.sin(phi), v + vk, a + ak
        return y, v, a

    def noise_modes(self, fill_seed: int) -> np.ndarray:
        """(M, 3) rows (a_k, w_k, phi_k) of the noise realisation of a replica of fill seed ``fill_seed`` (module
        docstring); numpy's PCG64 seeded with (the waveform's seed, fill seed), so the same on every machine."""
        p = self.params
        m = int(p["modes"])
        rng = np.random.Generator(np.random.PCG64([int(p["seed"]), int(fill_seed)]))
        u, phase = rng.random(m), 2.0 * math.pi * rng.random(m)
        w_lo, w_hi = (2.0 * math.pi * f for f in p["band"])
        w = w_lo + (np.arange(m) + u) * (w_hi - w_lo) / m
        return np.column_stack([p["rms_acceleration"] * math.sqrt(2.0 / m) / w**2, w, phase])

    # -- levels --------------------------------------------------------------------------------------------------
    @property
    def rms_acceleration(self) -> float:
        """The time-averaged RMS acceleration (g; module docstring), NaN for a ramp."""
        p, k = self.params, self.kind
        if k is WaveformKind.SINE:
            return p["amplitude"] * (2.0 * math.pi * p["frequency"]) ** 2 / math.sqrt(2.0)
        if k is WaveformKind.TRAPEZOID:
            return p["amplitude"] * math.pi**2 / math.sqrt(p["rise"] ** 3 / p["frequency"])
        if k is WaveformKind.PULSE:
            return p["amplitude"] * math.pi**2 * math.sqrt(2.0 / (p["duration"] ** 3 * p["interval"]))
        if k is WaveformKind.TWO_FREQUENCY:
            a1 = p["amplitude"] * (2.0 * math.pi * p["frequency"]) ** 2
            a2 = p["amplitude2"] * (2.0 * math.pi * p["frequency2"]) ** 2
            return math.sqrt((a1 * a1 + a2 * a2) / 2.0)
        if k is WaveformKind.NOISE:
            return p["rms_acceleration"]
        return math.nan

    @property
    def peak_acceleration(self) -> float:
        """The largest |a| (g; module docstring), NaN for a ramp and the noise."""
        p, k = self.params, self.kind
        if k is WaveformKind.SINE:
            return p["amplitude"] * (2.0 * math.pi * p["frequency"]) ** 2
        if k is WaveformKind.TRAPEZOID:
            return p["amplitude"] * (math.pi / p["rise"]) ** 2
        if k is WaveformKind.PULSE:
            return 2.0 * math.pi**2 * p["amplitude"] / p["duration"] ** 2
        if k is WaveformKind.TWO_FREQUENCY:
            return (p["amplitude"] * (2.0 * math.pi * p["frequency"]) ** 2
                    + p["amplitude2"] * (2.0 * math.pi * p["frequency2"]) ** 2)
        return math.nan

    def excursion(self, fill_seed: int = 0) -> float:
        """A bound on |y(t)| over all t (d1): the wall particles are binned at rest, so it must stay inside the
        neighbour skin (:class:`warpgran.simulate.Simulator` checks it)."""
        p, k = self.params, self.kind
        if k in (WaveformKind.SINE, WaveformKind.TRAPEZOID, WaveformKind.PULSE):
            return p["amplitude"]
        if k is WaveformKind.RAMP:
            return p["amplitude_max"]
        if k is WaveformKind.TWO_FREQUENCY:
            return p["amplitude"] + p["amplitude2"] * (1.0 + abs(math.sin(p["phase"])))
        modes = self.noise_modes(fill_seed)
        return float(np.sum(modes[:, 0]) + abs(np.sum(modes[:, 0] * np.sin(modes[:, 2]))))

    def peak_velocity_bound(self, fill_seed: int = 0) -> float:
        """A bound on |v(t)| (sqrt(g d1)), for the watch's overlap limit (the fastest contact)."""
        p, k = self.params, self.kind
        if k is WaveformKind.SINE:
            return p["amplitude"] * 2.0 * math.pi * p["frequency"]
        if k is WaveformKind.TRAPEZOID:
            return p["amplitude"] * math.pi / p["rise"]
        if k is WaveformKind.PULSE:
            return p["amplitude"] * math.pi / p["duration"]
        if k is WaveformKind.RAMP:
            return p["amplitude_rate"] + p["amplitude_max"] * 2.0 * math.pi * p["frequency"]
        if k is WaveformKind.TWO_FREQUENCY:
            return 2.0 * math.pi * (p["amplitude"] * p["frequency"] + p["amplitude2"] * p["frequency2"])
        modes = self.noise_modes(fill_seed)
        return float(np.sum(modes[:, 0] * modes[:, 1]))

    # -- the device layout ---------------------------------------------------------------------------------------
    def device_params(self) -> np.ndarray:
        """(PARAM_COUNT,) float64, the kind's parameters as :mod:`warpgran.walls` reads them:

        sine (A, f); trapezoid (A, f, t_r); pulse (A, tau, T_p); ramp (A0, f, A', A_max);
        two_frequency (A1, f1, A2, f2, phi); noise (M) with its modes in ``Control.waveform_modes``."""
        p, k = self.params, self.kind
        keys = {WaveformKind.SINE: ("amplitude", "frequency"),
                WaveformKind.TRAPEZOID: ("amplitude", "frequency", "rise"),
                WaveformKind.PULSE: ("amplitude", "duration", "interval"),
                WaveformKind.RAMP: ("amplitude", "frequency", "amplitude_rate", "amplitude_max"),
                WaveformKind.TWO_FREQUENCY: ("amplitude", "frequency", "amplitude2", "frequency2", "phase"),
                WaveformKind.NOISE: ("modes",)}[k]
        out = np.zeros(PARAM_COUNT)
        out[: len(keys)] = [float(p[key]) for key in keys]
        return out

    def describe(self) -> dict:
        """The waveform as stored in a lab file: name, kind, its parameters and nominal levels (NaN: none)."""
        return {"name": self.name, "kind": self.kind.value,
                **{k: (list(v) if isinstance(v, tuple) else v) for k, v in self.params.items()},
                "rms_acceleration": self.rms_acceleration, "peak_acceleration": self.peak_acceleration}


def _sine(amp, w, t, phi=0.0):
    s, c = np.sin(w * t + phi), np.cos(w * t + phi)
    return amp * s, amp * w * c, -amp * w * w * s


def _trapezoid(amp, period, rise, t):
    u = np.mod(t + 0.5 * rise, period)
    half = 0.5 * period
    up = u < rise
    plateau_hi = (u >= rise) & (u < half)
    down = (u >= half) & (u < half + rise)
    s = np.where(down, u - half, u)
    k = math.pi / rise
    sign = np.where(up, -1.0, 1.0)  # rising edge -A cos, falling edge +A cos
    edge = up | down
    y = np.where(edge, sign * amp * np.cos(k * s), np.where(plateau_hi, amp, -amp))
    v = np.where(edge, -sign * amp * k * np.sin(k * s), 0.0)
    a = np.where(edge, -sign * amp * k * k * np.cos(k * s), 0.0)
    return y, v, a


def _pulse(amp, tau, interval, t):
    s = np.mod(t, interval)
    on = s < tau
    k = 2.0 * math.pi / tau
    y = np.where(on, 0.5 * amp * (1.0 - np.cos(k * s)), 0.0)
    v = np.where(on, 0.5 * amp * k * np.sin(k * s), 0.0)
    a = np.where(on, 0.5 * amp * k * k * np.cos(k * s), 0.0)
    return y, v, a


# -- lab files (TOML) -----------------------------------------------------------------------------------------------
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


_LEVELS = ("amplitude", "rms_acceleration", "peak_acceleration", "gamma")


def _levels_of(kind: str) -> tuple:
    """The level keys a kind takes (exactly one of them is given): none for the ramp and the noise (their levels
    are keys of their own), gamma only for the sine."""
    return () if kind in ("ramp", "noise") else _LEVELS if kind == "sine" else _LEVELS[:3]


class WaveformSpec(_Strict):
    """One ``[[waveform]]`` table of a lab file (docs/lab.md): ``name``, ``kind`` and the kind's keys; the level
    as exactly one of amplitude (d1) / rms_acceleration (g) / peak_acceleration (g) (gamma: the sine's RMS, as
    in scenes), except the ramp (gamma_start, gamma_rate per period, gamma_max) and the noise (rms_acceleration
    only). Times in sqrt(d1/g), frequencies in sqrt(g/d1)."""

    name: str = Field(min_length=1, max_length=64)
    kind: str
    amplitude: float | None = Field(None, gt=0)
    rms_acceleration: float | None = Field(None, gt=0)
    peak_acceleration: float | None = Field(None, gt=0)
    gamma: float | None = Field(None, gt=0)
    frequency: float | None = Field(None, gt=0)
    rise: float | None = Field(None, gt=0, description="trapezoid: rise time t_r, <= half the period")
    duration: float | None = Field(None, gt=0, description="pulse: tap duration tau")
    interval: float | None = Field(None, gt=0, description="pulse: time between taps T_p, >= tau")
    gamma_start: float | None = Field(None, ge=0)
    gamma_rate: float | None = Field(None, ge=0, description="ramp: Gamma's rise per period 1/f")
    gamma_max: float | None = Field(None, gt=0)
    frequency2: float | None = Field(None, gt=0)
    ratio: float | None = Field(None, ge=0, description="two_frequency: A2 w2^2 / (A1 w1^2), default 1")
    phase: float | None = Field(None, ge=-2 * math.pi, le=2 * math.pi, description="two_frequency: radians")
    band: list[float] | None = Field(None, min_length=2, max_length=2, description="noise: [f_lo, f_hi]")
    modes: int | None = Field(None, ge=1, le=MAX_MODES)
    seed: int | None = Field(None, ge=0, lt=2**63)

    @field_validator("name")
    @classmethod
    def _one_line_name(cls, v):
        # a name heads one line of each summary (warpgran lab, analyze): no line breaks, tabs or escapes in it
        bad = next((k for k, ch in enumerate(v) if unicodedata.category(ch) in _NOT_IN_NAMES), None)
        if bad is not None:
            raise ValueError(f"{v!r} holds the control character {v[bad]!r} at {bad}: a name is one line of "
                             "printable text (it heads one line of each summary)")
        return v

    @model_validator(mode="after")
    def _keys_of_kind(self):
        kinds = [k.value for k in WaveformKind]
        if self.kind not in kinds:
            raise ValueError(f"kind = {self.kind!r}: allowed are {', '.join(kinds)}")
        need, allowed = _KIND_KEYS[self.kind]
        given = {k for k in type(self).model_fields if getattr(self, k) is not None} - {"name", "kind"}
        # every level passes here where the kind takes one: gamma on another kind gets its own message below
        extra = sorted(given - set(need) - set(allowed) - set(_LEVELS if _levels_of(self.kind) else ()))
        if extra:
            raise ValueError(f"{', '.join(extra)}: not a key of kind {self.kind!r} (its keys: "
                             f"{', '.join(need + allowed)})")
        missing = [k for k in need if getattr(self, k) is None]
        if missing:
            raise ValueError(f"kind {self.kind!r} needs {', '.join(missing)}")
        if _levels_of(self.kind):
            levels = [k for k in _LEVELS if getattr(self, k) is not None]
            if len(levels) != 1:
                raise ValueError(f"give exactly one of {', '.join(_LEVELS[:3])} (or gamma for the sine); given: "
                                 f"{', '.join(levels) or 'none'}")
            if self.gamma is not None and self.kind != "sine":
                raise ValueError("gamma is the sine's level; other kinds take rms_acceleration")
        return self


_NOT_IN_NAMES = ("Cc", "Zl", "Zp")
"""Unicode categories refused in a waveform's name: control characters (line feed, tab, escape, ...) and the line
and paragraph separators."""


def _keys_allowed(table) -> str:
    """The keys a ``[[waveform]]`` table may have: those of its kind where the table names a known kind, else
    every key of any kind (for an unknown-key message)."""
    kind = table.get("kind") if isinstance(table, dict) else None
    if kind not in _KIND_KEYS:
        return "allowed: " + ", ".join(WaveformSpec.model_fields)
    need, optional = _KIND_KEYS[kind]
    return f"allowed for kind {kind!r}: " + ", ".join(["name", "kind", *need, *optional, *_levels_of(kind)])


_KIND_KEYS = {  # kind: (required keys, optional keys) besides name, kind and the level
    "sine": (["frequency"], []),
    "trapezoid": (["frequency", "rise"], []),
    "pulse": (["duration", "interval"], []),
    "ramp": (["frequency", "gamma_rate", "gamma_max"], ["gamma_start"]),
    "two_frequency": (["frequency", "frequency2"], ["ratio", "phase"]),
    "noise": (["band", "rms_acceleration"], ["modes", "seed"]),
}


class LabSpec(_Strict):
    """A lab file: ``t_max_periods`` (the censoring time, periods of the scene's frequency; default the
    scene's) and the ``[[waveform]]`` tables, names unique."""

    t_max_periods: float | None = Field(None, gt=0)
    waveform: list[WaveformSpec] = Field(min_length=1, max_length=1024)

    @field_validator("t_max_periods")
    @classmethod
    def _whole_periods(cls, v):
        return v if v is None else whole_periods(v)

    @model_validator(mode="after")
    def _unique_names(self):
        names = [w.name for w in self.waveform]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"waveform names must be unique: {', '.join(dup)} given twice")
        return self


@dataclasses.dataclass(frozen=True)
class Lab:
    """A validated lab: its waveforms (in file order: the ids of the results' ``waveform`` column), the
    censoring time (None: the scene's) and the file's text (stored with the results)."""

    waveforms: tuple
    t_max_periods: float | None
    text: str


def _waveform(spec: WaveformSpec, where: str) -> Waveform:
    """The simulation-unit parameters of a validated table (levels converted by the closed forms above)."""
    k = WaveformKind(spec.kind)
    p: dict = {}
    if k in (WaveformKind.SINE, WaveformKind.TRAPEZOID, WaveformKind.RAMP, WaveformKind.TWO_FREQUENCY):
        p["frequency"] = spec.frequency
    if k is WaveformKind.TRAPEZOID:
        if not spec.rise <= 0.5 / spec.frequency:
            raise ValueError(f"rise = {spec.rise!r}: must be at most half the period 1/(2 frequency) = "
                             f"{0.5 / spec.frequency:.6g}")
        p["rise"] = spec.rise
    if k is WaveformKind.PULSE:
        if not spec.duration <= spec.interval:
            raise ValueError(f"duration = {spec.duration!r}: must be at most interval = {spec.interval!r}")
        p["duration"], p["interval"] = spec.duration, spec.interval
    if k is WaveformKind.TWO_FREQUENCY:
        if spec.frequency2 == spec.frequency:
            raise ValueError("frequency2 must differ from frequency (one frequency is a sine)")
        p["frequency2"], p["phase"] = spec.frequency2, spec.phase if spec.phase is not None else 0.0
    if k is WaveformKind.RAMP:
        w2 = (2.0 * math.pi * spec.frequency) ** 2
        start = spec.gamma_start if spec.gamma_start is not None else 0.0
        if not start <= spec.gamma_max:
            raise ValueError(f"gamma_start = {start!r}: must be at most gamma_max = {spec.gamma_max!r}")
        # Gamma is the RMS acceleration of the sine: A = Gamma sqrt(2) / w^2 (SPEC §1), rising per period 1/f
        p["amplitude"] = start * math.sqrt(2.0) / w2
        p["amplitude_rate"] = spec.gamma_rate * math.sqrt(2.0) / w2 * spec.frequency
        p["amplitude_max"] = spec.gamma_max * math.sqrt(2.0) / w2
    if k is WaveformKind.NOISE:
        lo, hi = spec.band
        if not (0.0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"band = {list(spec.band)!r}: must be [f_lo, f_hi] with 0 < f_lo < f_hi")
        p.update(band=(float(lo), float(hi)), rms_acceleration=spec.rms_acceleration,
                 modes=spec.modes if spec.modes is not None else 32, seed=spec.seed if spec.seed is not None else 1)
    if k not in (WaveformKind.RAMP, WaveformKind.NOISE):
        ratio = spec.ratio if spec.ratio is not None else 1.0
        if spec.amplitude is not None:
            p["amplitude"] = spec.amplitude
            if k is WaveformKind.TWO_FREQUENCY:
                p["amplitude2"] = spec.amplitude * ratio * (spec.frequency / spec.frequency2) ** 2
        else:
            level = spec.gamma if spec.gamma is not None else spec.rms_acceleration
            key = "peak_acceleration" if spec.peak_acceleration is not None else "rms_acceleration"
            if k is WaveformKind.SINE and key == "rms_acceleration":
                # as VibrationSpec.amplitude writes it: the same bits as the scene's vibration at Gamma = level
                p["amplitude"] = level * math.sqrt(2.0) / (2.0 * math.pi * spec.frequency) ** 2
            else:
                unit = dict(p, amplitude=1.0, amplitude2=ratio * (spec.frequency / spec.frequency2) ** 2
                            if k is WaveformKind.TWO_FREQUENCY else 0.0)
                probe = Waveform(spec.name, k, unit)
                target = spec.peak_acceleration if key == "peak_acceleration" else level
                per_unit = getattr(probe, key)
                p["amplitude"] = target / per_unit
                if k is WaveformKind.TWO_FREQUENCY:
                    p["amplitude2"] = p["amplitude"] * unit["amplitude2"]
    return Waveform(spec.name, k, p, spec=spec.model_dump(exclude_none=True))


_BOUNDS = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}


def _problem(err: dict, data=None) -> str:
    """One pydantic error as ``key = value: what is allowed`` (``waveform[5].modes = 0: must be >= 1``); an
    unknown key with the keys allowed there (``data``: the file's tables, to name a waveform's kind)."""
    key = "".join(f"[{k}]" if isinstance(k, int) else ("." if i else "") + str(k) for i, k in enumerate(err["loc"]))
    kind, ctx, value = err["type"], err.get("ctx", {}), err.get("input")
    if kind == "value_error":
        return f"{key}: {ctx.get('error', err['msg'])}" if key else str(ctx.get("error", err["msg"]))
    if kind == "extra_forbidden":
        loc = err["loc"]
        if len(loc) == 3 and loc[0] == "waveform" and isinstance(loc[1], int):
            tables = data.get("waveform") if isinstance(data, dict) else None
            table = tables[loc[1]] if isinstance(tables, list) and loc[1] < len(tables) else None
            return f"{key}: unknown key ({_keys_allowed(table)})"
        if len(loc) == 1:
            return f"{key}: unknown key (allowed: {', '.join(LabSpec.model_fields)})"
        return f"{key}: unknown key"
    if kind == "missing":
        return f"{key}: missing"
    shown = repr(value)[:60]
    if kind in _BOUNDS:
        bound = next(v for k, v in ctx.items() if k in ("gt", "ge", "lt", "le"))
        return f"{key} = {shown}: must be {_BOUNDS[kind]} {bound}"
    return f"{key} = {shown}: {err['msg'].replace('Input should be', 'must be')}"


def lab_from_text(text: str, path: str = "<text>") -> Lab:
    """Validate a lab file's TOML text; every problem is one one-line ConfigError naming the key."""
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as e:
        raise ConfigError(" ".join(f"{path}: not valid TOML: {e}".splitlines())) from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None
    try:
        spec = LabSpec.model_validate(data)
    except ValidationError as e:
        text = f"{path}: invalid lab: " + "; ".join(_problem(err, data) for err in e.errors())
        raise ConfigError(" ".join(text.splitlines())) from None
    waveforms = []
    for i, w in enumerate(spec.waveform):
        try:
            wf = _waveform(w, path)
            wf.rms_acceleration, wf.peak_acceleration  # (NaN where a waveform has none: a ramp's RMS)
            levels = (wf.excursion(), wf.peak_velocity_bound())
        except ValueError as e:
            raise ConfigError(" ".join(f"{path}: invalid lab: waveform[{i}] ({w.name}): {e}".splitlines())) from None
        except ArithmeticError:  # a frequency, rise or duration so extreme that the levels overflow or vanish
            raise ConfigError(f"{path}: invalid lab: waveform[{i}] ({w.name}): its parameters "
                              f"({', '.join(f'{k} = {v!r}' for k, v in wf_inputs(w).items())}) give no finite "
                              "amplitude or level") from None
        if not all(math.isfinite(v) for v in levels):
            raise ConfigError(f"{path}: invalid lab: waveform[{i}] ({w.name}): its parameters "
                              f"({', '.join(f'{k} = {v!r}' for k, v in wf_inputs(w).items())}) give no finite "
                              "amplitude, level or wall speed")
        waveforms.append(wf)
    return Lab(tuple(waveforms), spec.t_max_periods, text)


def wf_inputs(spec: "WaveformSpec") -> dict:
    """The times and frequencies a waveform table gives (for messages)."""
    keys = ("frequency", "frequency2", "rise", "duration", "interval", "band")
    return {k: getattr(spec, k) for k in keys if getattr(spec, k, None) is not None}


def check_resolved(waveforms, dt: float) -> None:
    """Refuse (one-line ConfigError naming the waveform and key) a lab waveform the time step cannot follow: every
    frequency below the Nyquist frequency 1/(2 dt) and every rise, duration and interval at least
    ``MIN_STEPS_PER_FEATURE`` steps. (A 10 us pulse at dt = 1e-4 falls between steps: the walls never move.)"""
    nyquist = 0.5 / dt
    for w in waveforms:
        p = w.params
        freqs = [("frequency", p.get("frequency")), ("frequency2", p.get("frequency2"))]
        if "band" in p:
            freqs.append(("band", p["band"][1]))
        for key, f in freqs:
            if f is not None and not f < nyquist:
                raise ConfigError(f"waveform {w.name!r}: {key} = {f!r}: must be below 1/(2 dt) = {nyquist:g} (the "
                                  f"scene's dt = {dt:g} cannot follow it)")
        for key in ("rise", "duration", "interval"):
            v = p.get(key)
            if v is not None and not v >= MIN_STEPS_PER_FEATURE * dt:
                raise ConfigError(f"waveform {w.name!r}: {key} = {v!r}: must be at least {MIN_STEPS_PER_FEATURE} "
                                  f"time steps ({MIN_STEPS_PER_FEATURE * dt:g} at the scene's dt = {dt:g})")


MIN_STEPS_PER_FEATURE = 10
"""Fewest time steps a trapezoid's rise or a tap's duration or interval may span: fewer do not resolve its
shape (the acceleration is tabulated per step)."""


def load_lab(path) -> Lab:
    """Read and validate a lab file (UTF-8 TOML; docs/lab.md)."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8-sig")  # without a byte-order mark
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not a text file (not UTF-8 at byte {e.start})") from None
    except OSError as e:
        raise ConfigError(f"{p}: cannot be read ({e.strerror or e})") from None
    return lab_from_text(text, str(p))
