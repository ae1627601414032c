"""warpgran: batched quasi-2D granular dynamics (LAMMPS gran/hertz/history semantics) on NVIDIA Warp.

Public API::

    from warpgran import ModelBuilder, MaterialTable, ContactParameters, Simulator

The names are imported on first use (PEP 562), so that what needs no simulation -- the statistics
(``warpgran.stats``), the analysis of results files (``warpgran.analyze``, ``warpgran.io``), the scene loader
and ``warpgran --help`` -- runs without loading Warp (0.3 s and its kernels' cache against ~1.2 s).
"""

import importlib

__version__ = "0.1.0"

_HOME = {
    "CapacityError": "errors", "ConfigError": "errors", "ResultsFileError": "errors", "RunError": "errors",
    "ContactParameters": "materials", "MaterialTable": "materials", "paper_grain_contact": "materials",
    "paper_wall_contact": "materials",
    "Control": "model", "Features": "model", "Model": "model", "ModelBuilder": "model", "Precision": "model",
    "State": "model",
    "Simulator": "simulate",
}
"""The module of each public name."""

__all__ = sorted(_HOME)


def __getattr__(name):
    if name not in _HOME:
        raise AttributeError(f"module 'warpgran' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOME))
