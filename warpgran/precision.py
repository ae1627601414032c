"""The real types a run may use, and the one default of the whole package.

This module imports nothing (in particular not warp), so that the command line can offer the choices in its
``--help`` without loading Warp. :class:`warpgran.model.Precision` has exactly these values (a test checks),
and :class:`warpgran.scene.NumericsSpec`, :meth:`warpgran.model.ModelBuilder.finalize` and the CLI take
their default from here.

The default is float64: a grain of a settled pile at height y ~ 50-100 d1 moves less than one float32 ulp of
its position (4e-6 - 8e-6 d1) per step at dt = 1e-4 sqrt(d1/g), so float32 positions cannot resolve the slow
motion of a settled pile or of an arch (the settling pile's total kinetic energy stalls at ~0.58 M g d1, about
100 times float64's; docs/accuracy.md).
``mixed`` keeps float64 positions and float32 for the rest; it is a choice to make knowingly, not a default.
"""

__all__ = ["PRECISIONS", "DEFAULT_PRECISION"]

PRECISIONS = ("float32", "float64", "mixed")
"""Every precision warpgran runs in: one real type throughout, or float64 positions and float32 the rest."""

DEFAULT_PRECISION = "float64"
"""The precision of a scene without ``numerics.precision`` and of a builder call without ``precision=``."""
