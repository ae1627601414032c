"""HDF5 output (h5py, imported lazily): run metadata and the results of a batched settle.

Schema of a settle file (every length in d1, time in sqrt(d1/g), energy in M g d1):

* root attributes: ``warpgran_version``, ``warp_version``, ``device``, ``precision``, ``dt``, ``created``
  (ISO date-time), ``command``;
* ``settle/grain_world`` (N,) int32, ``settle/radius`` (N,), ``settle/x`` (N, 2) final positions;
* ``settle/time`` (T,) and ``settle/kinetic_energy`` (T, R): total kinetic energy per world, appended as
  the run goes (resizable, flushed after each append, so a killed run leaves a readable file).
"""

import datetime
import sys

import numpy as np
import warp as wp

__all__ = ["SettleWriter", "read_settle"]


class SettleWriter:
    """Writes a settle run incrementally; use as a context manager."""

    def __init__(self, path, *, model, dt: float, command: str = ""):
        import h5py

        from . import __version__

        self.file = h5py.File(path, "w")
        a = self.file.attrs
        a["warpgran_version"] = __version__
        a["warp_version"] = wp.config.version
        a["device"] = str(model.device)
        a["precision"] = model.precision.value
        a["dt"] = dt
        a["created"] = datetime.datetime.now().isoformat(timespec="seconds")
        a["command"] = command or " ".join(sys.argv)
        g = self.file.create_group("settle")
        g.create_dataset("grain_world", data=model.grain_world_np)
        g.create_dataset("radius", data=model.grain_radius_np)
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(256,))
        g.create_dataset("kinetic_energy", shape=(0, model.world_count), maxshape=(None, model.world_count),
                         dtype="f8", chunks=(256, model.world_count))
        g["time"].attrs["units"] = "sqrt(d1/g)"
        g["kinetic_energy"].attrs["units"] = "M g d1"
        self.group = g

    def append(self, time: float, kinetic_energy: np.ndarray) -> None:
        t, ke = self.group["time"], self.group["kinetic_energy"]
        n = t.shape[0]
        t.resize((n + 1,))
        ke.resize((n + 1, ke.shape[1]))
        t[n] = time
        ke[n] = kinetic_energy
        self.file.flush()

    def finish(self, x: np.ndarray) -> None:
        self.group.create_dataset("x", data=x)
        self.file.flush()

    def close(self) -> None:
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_settle(path) -> dict:
    """Everything in a settle file as numpy arrays (``x`` is absent if the run was killed before the end)."""
    import h5py

    with h5py.File(path, "r") as f:
        out = {k: f["settle"][k][()] for k in f["settle"]}
        out["attrs"] = dict(f.attrs)
    return out
