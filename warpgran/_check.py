"""Checks of Python API arguments (the builder, the simulator, the material table): each refusal is one
:class:`~warpgran.errors.ConfigError` line naming the argument, the value and what is allowed.

A bool is never a number here (``dt=True`` is a mistake, not 1.0), a string never a number (``kn="1"``), and
an id or an index is an integer or a float with no fraction (``material=0.7`` is refused, not truncated to 0).
"""

import numbers

import numpy as np

from .errors import ConfigError

__all__ = ["INT32_MAX", "shown", "real", "integer", "floats", "per_item", "ids", "indices"]


_KINDS = {"b": "bools", "U": "strings", "S": "bytes", "c": "complex numbers", "M": "dates", "m": "time spans"}


def shown(value, limit: int = 60) -> str:
    """``repr(value)`` on one line (an array's repr has line breaks), cut to about ``limit`` characters."""
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


def real(name: str, value, what: str) -> float:
    """``value`` as a float if it is a real number (``numbers.Real``: int, float, numpy's reals) and not a bool;
    else a ConfigError ``name = value: must be <what>``. Ranges are the caller's."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} = {shown(value)}: must be a real number, not a {type(value).__name__}: {what}")
    return float(value)


INT32_MAX = 2**31 - 1
"""Largest count the device arrays index with int32 (worlds, grains, neighbour slots, cell keys)."""


def integer(name: str, value, lo: int, hi: int | None = None, what: str = "") -> int:
    """``value`` as an int if it is an integer (``numbers.Integral``, not a bool) in ``lo .. hi`` (``hi`` None: no
    upper end); else one line ``name = value: must be an integer in lo .. hi`` (or ``>= lo``) and ``what``."""
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral) or value < lo
            or (hi is not None and value > hi)):
        allowed = f">= {lo}" if hi is None else f"in {lo} .. {hi}"
        raise ConfigError(f"{name} = {shown(value)}: must be an integer {allowed}{what}")
    return int(value)


def floats(name: str, value) -> np.ndarray:
    """``value`` (a number or an array of numbers) as a float64 array; strings, bools, None and other objects are
    refused in one line (numpy alone would turn ``"2"`` into 2.0 and ``True`` into 1.0)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as e:  # ragged nested lists
        raise ConfigError(f"{name} = {shown(value)}: must be numbers ({e})") from None
    if arr.dtype.kind not in "iuf":
        raise ConfigError(f"{name} = {shown(value)}: must be numbers (not {_KINDS.get(arr.dtype.kind, 'objects')})")
    return arr.astype(np.float64)


def per_item(name: str, value, n: int, items: str = "grains") -> np.ndarray:
    """``value`` (numbers: a scalar, or an array of length 1 or ``n``) as a float64 array of length ``n``."""
    arr = floats(name, value)
    if not (arr.ndim == 0 or (arr.ndim == 1 and arr.shape[0] in (1, n))):
        raise ConfigError(f"{name}: shape {arr.shape} given for {n} {items}; allowed are a scalar, (1,) and ({n},)")
    return np.broadcast_to(arr, (n,)).copy()


def ids(name: str, value, n: int | None, count: int, *, unknown: bool = False) -> np.ndarray | int:
    """Ids ``0 .. count - 1``: ``value`` a scalar or (with ``n``) an array of length 1 or ``n``, each an integer or
    a float with no fraction. Returns an int64 array of length ``n`` (an int where ``n`` is None). ``unknown``:
    an id out of range is called unknown (a material's)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        arr = np.asarray(None)
    allowed = f"allowed ids are 0..{count - 1}"
    if arr.dtype.kind not in "iuf":
        raise ConfigError(f"{name} = {shown(value)}: must be an integer; {allowed}")
    if n is None and arr.ndim != 0:
        raise ConfigError(f"{name} = {shown(value)}: must be one integer; {allowed}")
    if n is not None and not (arr.ndim == 0 or (arr.ndim == 1 and arr.shape[0] in (1, n))):
        raise ConfigError(f"{name}: shape {arr.shape} given for {n} items; allowed are a scalar, (1,) and ({n},)")
    if arr.dtype.kind == "f":
        fraction = ~np.isfinite(arr) | (arr != np.round(arr))
        if fraction.any():
            raise ConfigError(f"{name} = {float(arr[fraction].flat[0])!r}: must be a whole number; {allowed}")
    out = np.broadcast_to(arr, () if n is None else (n,))
    bad = (out < 0) | (out >= count)
    if bad.any():
        v = out[bad].flat[0]
        raise ConfigError(f"{name} = {int(v)}: {'unknown; ' if unknown else ''}{allowed}")
    return int(out) if n is None else out.astype(np.int64)


def indices(name: str, value, count: int, what: str) -> np.ndarray:
    """Indices into ``count`` items (``what``, e.g. "grains"): an integer or a 1-D array of integers in
    ``0 .. count - 1`` (negative indices are refused: -1 is no grain), as an int64 array."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        arr = np.asarray(None)
    if arr.size == 0 and arr.ndim == 1:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind not in "iu" or arr.ndim > 1:
        raise ConfigError(f"{name} = {shown(value)}: must be an integer index or a list of them, in 0 .. "
                          f"{count - 1} ({count} {what})")
    arr = np.atleast_1d(arr).astype(np.int64)
    bad = (arr < 0) | (arr >= count)
    if bad.any():
        allowed = f"allowed are 0 .. {count - 1}" if count else "there are none"
        raise ConfigError(f"{name}: index {int(arr[bad][0])} out of range: {allowed} ({count} {what})")
    return arr
