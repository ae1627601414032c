"""The Warp runtime, started quietly: what every process that runs kernels calls first (the command line, and a
sweep's Dask workers, :mod:`warpgran.sweep`)."""

import os
import sys

__all__ = ["init_warp", "cuda_driver_loads"]


def init_warp():
    """warp, initialised quietly (its log at warnings): on a machine without a CUDA driver Warp's native code prints
    a warning that the GPU is unavailable, which says nothing to a CPU run; it is silenced (file descriptor 2
    pointed at /dev/null during ``wp.init()``) only there."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    if not cuda_driver_loads():
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    return wp


def cuda_driver_loads() -> bool:
    """Whether the CUDA driver library loads (asked before Warp is, which prints warnings of its own when it
    does not)."""
    import ctypes

    if sys.platform != "linux":
        return True  # let Warp tell
    try:
        ctypes.CDLL("libcuda.so.1")
    except OSError:
        return False
    return True
