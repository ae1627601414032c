"""HDF5 output (h5py, imported lazily): run metadata, the results of a batched settle, and hopper results
(one row per replica, schema in docs/results.md).

Schema of a settle file (every length in d1, time in sqrt(d1/g), energy in M g d1):

* root attributes: ``warpgran_version``, ``warp_version``, ``device``, ``precision``, ``dt``, ``created``
  (ISO date-time), ``command``;
* ``settle/grain_world`` (N,) int32, ``settle/radius`` (N,), ``settle/x`` (N, 2) final positions;
* ``settle/time`` (T,) and ``settle/kinetic_energy`` (T, R): total kinetic energy per world, appended as
  the run goes (resizable, flushed after each append, so a killed run leaves a readable file).
"""

import datetime
import os
import sys

import numpy as np
import warp as wp

__all__ = ["SettleWriter", "read_settle", "RESULTS_FIELDS", "ResultsWriter", "read_results", "read_ensemble"]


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


# -- results of hopper runs -------------------------------------------------------------------------------------
RESULTS_FIELDS = {
    "gamma": "f8", "outlet_width": "f8", "unclog_time": "f8", "censored": "?", "grains_left": "i4",
    "arch_size": "i4", "t_max": "f8", "seed": "i8", "pool_state": "i8", "failed": "?",
}
"""Per-replica columns of ``replicas`` (see docs/results.md): unclog_time in vibration periods, NaN if censored."""


class ResultsWriter:
    """Appends replicas (and optional stroboscopic arch-angle series) to a results file as they finish; each
    append is flushed, so a killed run leaves a readable file with every finished replica.

    ``attrs``: run metadata stored as root attributes (scene text, versions, device, dt, ...).
    """

    def __init__(self, path, *, attrs: dict | None = None, max_angles: int = 16, resume: bool = False,
                 pool_dtype: str = "f8"):
        import h5py

        from . import __version__

        self.pool_dtype = pool_dtype
        if resume:
            # append to an earlier run's file (``warpgran run --resume``): its datasets are kept as they are
            self.file = h5py.File(path, "r+")
            if "replicas" not in self.file:
                self.file.close()
                raise ValueError(f"{path}: not a warpgran results file (no replicas group); cannot resume")
            self.max_angles = int(self.file["replicas/arch_angles"].shape[1])
            self.file.attrs["resumed"] = datetime.datetime.now().isoformat(timespec="seconds")
            return
        self.file = h5py.File(path, "w")
        self.file.attrs["warpgran_version"] = __version__
        self.file.attrs["warp_version"] = wp.config.version
        self.file.attrs["created"] = datetime.datetime.now().isoformat(timespec="seconds")
        for k, v in (attrs or {}).items():
            self.file.attrs[k] = v
        g = self.file.create_group("replicas")
        for name, dt in RESULTS_FIELDS.items():
            g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(1024,))
        g["unclog_time"].attrs["units"] = "vibration periods (NaN: censored at t_max)"
        g.create_dataset("arch_angles", shape=(0, max_angles), maxshape=(None, max_angles), dtype="f8",
                         chunks=(1024, max_angles), fillvalue=np.nan)
        g["arch_angles"].attrs["units"] = "degrees, measured on the outlet side, NaN-padded"
        s = self.file.create_group("arch_series")
        s.create_dataset("angles", shape=(0, max_angles), maxshape=(None, max_angles), dtype="f8",
                         chunks=(4096, max_angles), fillvalue=np.nan)
        s.create_dataset("replica", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
        s.create_dataset("start", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
        s.create_dataset("length", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
        self.max_angles = max_angles

    @staticmethod
    def _append(ds, values):
        values = np.asarray(values)
        n = ds.shape[0]
        ds.resize((n + values.shape[0],) + ds.shape[1:])
        ds[n:] = values
        return n

    def add_replica(self, *, angles=None, series=None, **fields) -> int:
        """Append one replica: every field of RESULTS_FIELDS, its initial arch angles (degrees) and, optionally,
        its stroboscopic angle series (frames, N_phi), one frame per vibration period. Returns its row."""
        missing = set(RESULTS_FIELDS) - set(fields)
        unknown = set(fields) - set(RESULTS_FIELDS)
        if missing or unknown:
            raise ValueError(f"replica fields: missing {sorted(missing)}, unknown {sorted(unknown)}")
        g = self.file["replicas"]
        row = None
        for name in RESULTS_FIELDS:
            row = self._append(g[name], [fields[name]])
        pad = np.full((1, self.max_angles), np.nan)
        if angles is not None:
            a = np.asarray(angles, dtype=np.float64).ravel()
            pad[0, : a.size] = a
        self._append(g["arch_angles"], pad)
        if series is not None:
            x = np.asarray(series, dtype=np.float64)
            x = x.reshape(len(x), -1)
            block = np.full((len(x), self.max_angles), np.nan)
            block[:, : x.shape[1]] = x
            s = self.file["arch_series"]
            start = self._append(s["angles"], block)
            self._append(s["replica"], [row])
            self._append(s["start"], [start])
            self._append(s["length"], [len(x)])
        self.file.flush()
        return row

    def add_pool(self, states, rejected=(), *, outlet_width: float = float("nan")) -> int:
        """Append clogged states (:class:`~warpgran.pool.ClogState`) to the file's pool and the rejected clogs
        ((seed, grains_left) pairs, at ``outlet_width``) to ``pool_rejected``; returns the pool row of
        the first appended state (replicas refer to pool rows in ``pool_state``)."""
        from .pool import write_pool

        first = self.pool_size
        write_pool(self.file, list(states), dtype=self.pool_dtype)
        g = self.file.require_group("pool_rejected")
        if "seed" not in g:
            g.create_dataset("seed", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
            g.create_dataset("grains_left", shape=(0,), maxshape=(None,), dtype="i4", chunks=(1024,))
            g.create_dataset("outlet_width", shape=(0,), maxshape=(None,), dtype="f8", chunks=(1024,))
        rejected = list(rejected)
        if rejected:
            L = states[0].outlet_width if states else outlet_width
            self._append(g["seed"], [s for s, _ in rejected])
            self._append(g["grains_left"], [n for _, n in rejected])
            self._append(g["outlet_width"], [L] * len(rejected))
        self.file.flush()
        return first

    def add_failure(self, failure, *, seed: int, stage: str, replica: int = -1) -> None:
        """Record a world stopped by the watch (:class:`~warpgran.guards.Failure`) in ``failures``: the replica
        row (-1 while making the pool), the fill seed, the stage, the step, the quantity, its value and the
        suggested dt."""
        g = self.file.require_group("failures")
        if "replica" not in g:
            for name, dt in (("replica", "i8"), ("seed", "i8"), ("step", "i8"), ("value", "f8"),
                             ("suggested_dt", "f8")):
                g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dt, chunks=(256,))
            for name in ("stage", "quantity"):
                g.create_dataset(name, shape=(0,), maxshape=(None,), dtype="S32", chunks=(256,))
        for name, value in (("replica", replica), ("seed", seed), ("step", failure.step), ("value", failure.value),
                            ("suggested_dt", failure.suggested_dt), ("stage", stage.encode()),
                            ("quantity", failure.quantity.encode())):
            self._append(g[name], [value])
        self.file.flush()

    def save_checkpoints(self, items) -> None:
        """Replace the file's ``checkpoint`` group by the replicas still running when a run stopped early:
        ``items`` of (pool_state row, gamma, current ClogState, elapsed steps, angle series or None)."""
        from .pool import write_pool

        if "checkpoint" in self.file:
            del self.file["checkpoint"]
        items = list(items)
        if not items:
            self.file.flush()
            return
        write_pool(self.file, [it[2] for it in items], dtype="f8", group="checkpoint")
        g = self.file["checkpoint"]
        g.create_dataset("pool_state", data=np.array([it[0] for it in items], dtype=np.int64))
        g.create_dataset("gamma", data=np.array([it[1] for it in items], dtype=np.float64))
        g.create_dataset("elapsed_steps", data=np.array([it[3] for it in items], dtype=np.int64))
        frames = [np.zeros((0, self.max_angles)) if it[4] is None else np.asarray(it[4], dtype=np.float64).reshape(len(it[4]), -1)
                  for it in items]
        g.create_dataset("series_offset", data=np.concatenate([[0], np.cumsum([len(f) for f in frames])]).astype(np.int64))
        width = max([f.shape[1] for f in frames] + [1])
        block = np.full((sum(len(f) for f in frames), width), np.nan)
        row = 0
        for f in frames:
            block[row:row + len(f), : f.shape[1]] = f
            row += len(f)
        g.create_dataset("series", data=block)
        g.attrs["what"] = ("replicas running when the run stopped early: their state at that check (pool layout), "
                           "elapsed steps and angle series; warpgran run --resume continues them")
        self.file.flush()

    def checkpoints(self) -> dict:
        """{(pool_state row, gamma): (ClogState, elapsed steps, list of angle frames)} from ``checkpoint``."""
        from .pool import read_pool

        if "checkpoint" not in self.file:
            return {}
        g = self.file["checkpoint"]
        states = read_pool(self.file, group="checkpoint")
        return {(int(g["pool_state"][k]), float(g["gamma"][k])): (st, int(g["elapsed_steps"][k]), list(frames))
                for k, (st, frames) in enumerate(zip(states, _checkpoint_series(g)))}

    def done(self) -> set:
        """(pool_state, gamma) of every replica already in the file."""
        g = self.file["replicas"]
        if "pool_state" not in g:
            return set()
        return set(zip(g["pool_state"][()].tolist(), g["gamma"][()].tolist()))

    @property
    def pool_size(self) -> int:
        return int(self.file["pool/seed"].shape[0]) if "pool/seed" in self.file else 0

    def close(self):
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_results(path) -> dict:
    """A results file as numpy arrays: ``replicas`` (dict of columns), ``arch_angles`` (n, max_angles),
    ``series`` (dict replica row -> (frames, N_phi) angle array), ``attrs``."""
    import h5py

    with h5py.File(path, "r") as f:
        g = f["replicas"]
        out = {"replicas": {k: g[k][()] for k in RESULTS_FIELDS if k in g}, "arch_angles": g["arch_angles"][()],
               "attrs": dict(f.attrs), "series": {}}
        s = f["arch_series"]
        angles = s["angles"][()]
        for r, start, length in zip(s["replica"][()], s["start"][()], s["length"][()]):
            block = angles[start:start + length]
            keep = ~np.all(np.isnan(block), axis=0)
            out["series"][int(r)] = block[:, keep]
    return out


def _checkpoint_series(g) -> list:
    """The angle series of each replica of a ``checkpoint`` group: (frames, N_phi) arrays, NaN padding cut."""
    off, block = g["series_offset"][()], g["series"][()]
    out = []
    for k in range(len(off) - 1):
        frames = block[off[k]:off[k + 1]]
        out.append(frames[:, ~np.all(np.isnan(frames), axis=0)] if len(frames) else frames[:, :0])
    return out


def read_ensemble(paths, *, running_as_censored: bool = True) -> dict:
    """Several results files (disjoint fill seeds: one ensemble made in parts, docs/results.md) as one
    :func:`read_results` dict, rows in file order. With ``running_as_censored``, each replica a run left in
    its ``checkpoint`` (still running when it stopped at ``--time-limit``) is a row too, right-censored at
    the periods it had run (``t_max`` = elapsed steps / steps per period, ``unclog_time`` NaN), marked in the
    extra column ``running``; its angle series so far is kept. ``attrs`` are the first file's, with
    ``sources`` listing every file."""
    import h5py

    from .scene import scene_from_text

    cols = {k: [] for k in RESULTS_FIELDS}
    cols["running"] = []
    angles, series, row = [], {}, 0
    attrs = None
    paths = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    for path in paths:
        res = read_results(path)
        attrs = dict(res["attrs"]) if attrs is None else attrs
        rep = res["replicas"]
        n = len(rep["gamma"])
        for k in RESULTS_FIELDS:
            cols[k].append(rep[k] if k in rep else np.zeros(n, dtype=RESULTS_FIELDS[k]))
        cols["running"].append(np.zeros(n, dtype=bool))
        angles.append(res["arch_angles"])
        series.update({row + r: s for r, s in res["series"].items()})
        row += n
        if not running_as_censored:
            continue
        with h5py.File(path, "r") as f:
            if "checkpoint/pool_state" not in f:
                continue
            g, pool = f["checkpoint"], f["pool"]
            scene = scene_from_text(str(f.attrs["scene"]))
            per_period = 1.0 / (scene.vibration.frequency * scene.numerics.dt)
            ps, gam, steps = g["pool_state"][()], g["gamma"][()], g["elapsed_steps"][()]
            m = len(ps)
            n_grains = np.diff(g["grain_offset"][()])
            arch_off = pool["arch_offset"][()]
            ang_off = pool["angle_offset"][()]
            init = np.full((m, res["arch_angles"].shape[1]), np.nan)
            for k, p in enumerate(ps):
                a = pool["arch_angles"][ang_off[p]:ang_off[p + 1]]
                init[k, : len(a)] = a
            values = {"gamma": gam, "outlet_width": pool["outlet_width"][()][ps], "unclog_time": np.full(m, np.nan),
                      "censored": np.ones(m, bool), "grains_left": n_grains.astype(np.int32),
                      "arch_size": np.diff(arch_off)[ps].astype(np.int32), "t_max": steps / per_period,
                      "seed": pool["seed"][()][ps], "pool_state": ps, "failed": np.zeros(m, bool)}
            for k in RESULTS_FIELDS:
                cols[k].append(np.asarray(values[k]).astype(RESULTS_FIELDS[k]))
            cols["running"].append(np.ones(m, dtype=bool))
            angles.append(init)
            series.update({row + k: s for k, s in enumerate(_checkpoint_series(g)) if len(s)})
            row += m
    width = max(a.shape[1] for a in angles)
    angles = [np.pad(a, ((0, 0), (0, width - a.shape[1])), constant_values=np.nan) for a in angles]
    attrs["sources"] = [str(p) for p in paths]
    return {"replicas": {k: np.concatenate(v) for k, v in cols.items()}, "arch_angles": np.concatenate(angles),
            "attrs": attrs, "series": series}
