"""Sweeps: the protocol for one outlet width into a results file, and a sweep cut into shards for Dask workers.

:func:`run_outlet` is what ``warpgran run`` and ``warpgran sweep`` do for each outlet width L: the pool of
clogged states (made, continued, or taken from another file), then every state vibrated at every Gamma, all
appended to an open :class:`~warpgran.io.ResultsWriter` as it comes, a resumed file continued where it stopped.

**Shards** (with ``--workers``, ``--scheduler`` or several GPUs). A sweep over L x Gamma with K fill seeds per L is
cut into shards: (L, a block of consecutive fill seeds), every Gamma run on the block's pool (the pool is reused
for every Gamma, as the paper did). A shard writes one part, ``DIR/<shard name>.h5``, an ordinary results file
(docs/results.md) marked ``complete`` when its last replica is in. A shard is idempotent: a complete part is
never recomputed; a part left by a killed worker is continued (``--resume`` of that file: bitwise the run that was
not killed, :mod:`warpgran.protocol`), so a retried shard duplicates nothing. Every fill world depends on its seed
alone and every replica on its state and Gamma alone, so the parts together hold exactly the replicas of the
serial run (ordered by Gamma, L, seed), whatever the shard size or the worker. ``warpgran analyze DIR`` reads
the parts as one ensemble, ``warpgran merge DIR --out FILE`` writes one file.

**The engine is Dask** (``dask.distributed``; :func:`make_client`): a LocalCluster of single-threaded worker
processes (Warp's CPU kernels run on one thread, so a worker per core), an existing scheduler (dask-jobqueue's
SLURMCluster, ``dask scheduler``), or one worker per GPU, each seeing its own device through
CUDA_VISIBLE_DEVICES. A worker that dies has its shard rescheduled by the scheduler (Dask's
``allowed-failures``), a shard that raises is retried (``retries``). Workers report their progress as Dask
events (topic ``warpgran-progress``) that the client folds into one line for the whole sweep.
"""

import dataclasses
import json
import math
import os
import socket
import sys
import time
from pathlib import Path

from .errors import ConfigError, ResultsFileError, RunError

__all__ = ["run_outlet", "Shard", "plan_shards", "run_shard", "make_client", "run_sweep", "PROGRESS_TOPIC"]

PROGRESS_TOPIC = "warpgran-progress"


def run_outlet(writer, scene, *, gammas, replicas=None, fill_seeds=None, seed: int = 1, slots: int = 64,
               device="cpu", check_steps: int = 1000, record_angles: bool = False, pool_from=None,
               pool_name: str = "", should_stop=None, interrupted=None, log="stderr", progress="stderr",
               out_name: str = "", lab=None):
    """The protocol for the scene's outlet width L into ``writer``: the pool (``replicas`` accepted clogs, or every
    accepted clog of the ``fill_seeds`` seeds from ``seed``; ``pool_from`` states instead, named ``pool_name``),
    then every missing replica of every Gamma (a checkpointed one continued); with ``lab``
    (:class:`~warpgran.waveforms.Lab`) every missing replica of every state under every waveform instead.
    ``should_stop()`` ends the run early at a check (the running replicas are saved as the file's checkpoint entries of
    the replicas this call ran, :meth:`~warpgran.io.ResultsWriter.save_checkpoints`; those of other replicas stand: a
    later L, a Gamma not given this time), ``interrupted()`` abandons a pool batch at once. Returns (pending checkpoint
    items, abandoned): ``abandoned`` the pool was interrupted, and the file's checkpoint stands as it was."""
    from .io import replica_key
    from .protocol import lab_replicas, make_pool, replicas_for, run_vibration

    L = scene.hopper.outlet
    have = writer.pool_states(L)
    if fill_seeds is None:
        have = have[:replicas]
    if pool_from is not None and not have:
        states = pool_from[:replicas]
        first = writer.add_pool(states)
        have = list(zip(range(first, first + len(states)), states))
        _say(log, f"L = {L:g}: {len(states)} clogged states from {pool_name}")
    tried = [s.seed for _, s in have] + writer.rejected_seeds(L) + writer.failed_pool_seeds(L)
    start = max(tried) + 1 if tried else seed
    if fill_seeds is not None:  # the seeds seed .. seed + K - 1 not tried yet
        size = {"seed_count": seed + fill_seeds - start}
        what = f"filling {size['seed_count']} hoppers (seeds {start} .. {seed + fill_seeds - 1})"
    else:
        size = {"count": replicas - len(have)}
        what = f"making {size['count']} clogged states (fill seeds from {start})"
    if next(iter(size.values())) > 0:
        _say(log, f"L = {L:g}: {what} of {scene.name} on {device}"
             + (f"; {len(have)} states already in {out_name}" if have else ""))

        failed = []  # a batch's stopped fill worlds, written with its states (one commit: nothing twice on resume)

        def save(got, rej):
            first = writer.add_pool(got, rej, outlet_width=L, failures=failed)
            have.extend(zip(range(first, first + len(got)), got))
            failed.clear()

        make_pool(scene, first_seed=start, slots=slots, device=device, check_steps=check_steps, on_batch=save,
                  on_failure=lambda s, f: failed.append((s, f)), should_stop=should_stop,
                  interrupted=interrupted, progress=progress, **size)
        if interrupted is not None and interrupted():  # a signal: leave the vibration (and the checkpoint) alone
            return [], True
        _say(log, f"L = {L:g}: pool of {len(have)} states, {len(writer.rejected_seeds(L))} clogs rejected "
             f"(fewer than {scene.protocol.min_grains} grains left)")
    pool_rows = [r for r, _ in have]
    states = [s for _, s in have]
    done = writer.done()
    if lab is None:
        every = replicas_for(scene, len(states), gammas)
        treatments = f"Gamma = {', '.join(f'{g:g}' for g in gammas)}"
    else:
        t_max = lab.t_max_periods if lab.t_max_periods is not None else scene.protocol.t_max_periods
        every = lab_replicas(len(states), lab.waveforms, t_max)
        treatments = f"{len(lab.waveforms)} waveforms: {', '.join(w.name for w in lab.waveforms)}"

    def key(r):
        return replica_key(pool_rows[r.state], r.gamma, r.waveform)

    reps = [r for r in every if key(r) not in done]
    saved = writer.checkpoints()
    resume_from = {k: saved[key(r)] for k, r in enumerate(reps) if key(r) in saved}
    if resume_from:
        _say(log, f"L = {L:g}: {len(resume_from)} replicas continue from the checkpoint")
    if len(reps) < len(every):
        _say(log, f"L = {L:g}: {len(every) - len(reps)} replicas already in {out_name}")
    _say(log, f"L = {L:g}: vibrating {len(reps)} replicas ({treatments}) in {min(slots, max(1, len(reps)))} slots")
    pending = []
    run_vibration(scene, states, reps, slots=slots, device=device, writer=writer, record_angles=record_angles,
                  pool_rows=pool_rows, resume_from=resume_from, should_stop=should_stop, progress=progress,
                  waveforms=None if lab is None else lab.waveforms,
                  on_checkpoint=lambda k, st, n, ser, cost: pending.append(
                      (pool_rows[reps[k].state], reps[k].gamma, st, n, ser, reps[k].waveform, cost)))
    # the entries of the replicas run here are replaced by those still running; a checkpointed replica of another L
    # or of a Gamma not given this time keeps its entry for a later --resume
    writer.save_checkpoints(pending, ran=[key(r) for r in reps])
    return pending, False


def _say(log, text: str) -> None:
    """A line to ``log`` (a stream, "stderr": the process's stderr now, or None: nothing)."""
    if log is not None:
        print(text, file=sys.stderr if log == "stderr" else log, flush=True)


# -- shards ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Shard:
    """Outlet width ``outlet`` (d1) and the fill seeds ``first_seed`` .. ``first_seed + seed_count - 1``; every Gamma
    of the sweep runs on their pool."""

    outlet: float
    first_seed: int
    seed_count: int

    @property
    def name(self) -> str:
        """The part's file name (without .h5): sorts by L, then by seed."""
        return f"L{self.outlet:08.4f}_seeds{self.first_seed:07d}-{self.first_seed + self.seed_count - 1:07d}"

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def plan_shards(outlets, *, fill_seeds: int, seed: int, shard_seeds: int) -> list[Shard]:
    """The shards of a sweep: for each L, the seeds ``seed`` .. ``seed + fill_seeds - 1`` in blocks of
    ``shard_seeds`` (the last one shorter), L-major."""
    if not (isinstance(shard_seeds, int) and shard_seeds >= 1):
        raise ConfigError(f"--shard-seeds {shard_seeds!r}: must be an integer >= 1")
    return [Shard(float(L), s, min(shard_seeds, seed + fill_seeds - s))
            for L in outlets for s in range(seed, seed + fill_seeds, shard_seeds)]


@dataclasses.dataclass(frozen=True)
class ShardJob:
    """Everything a worker needs to run shards: the scene (its overrides applied; the shard sets L), the Gammas
    and the run's options. Plain data, pickled to the workers."""

    scene: object
    gammas: tuple
    slots: int
    device: str
    check_steps: int
    record_angles: bool
    out_dir: str
    commit_every: float = 5.0
    replace_token: str | None = None
    """``--overwrite``: this sweep's own token. A part not written under it is replaced, at the new part's first
    commit (the old one stands until then); one written under it (a shard retried after a dead worker) goes on."""


def part_path(out_dir, shard: Shard) -> Path:
    """Where ``shard`` writes its part."""
    return Path(out_dir) / f"{shard.name}.h5"


def run_shard(job: ShardJob, shard: Shard, *, progress=None, log=None) -> dict:
    """Run one shard into its part (module docstring): nothing if the part is complete, the rest of it if a
    killed worker left it unfinished. Returns the part's counts {shard, part, replicas, censored, failed,
    skipped}. ``progress``: a stream or sink for the progress lines (:class:`~warpgran.runloop.Progress`); on a
    Dask worker, the sweep's event topic."""
    from . import __version__
    from .io import ResultsWriter, check_resumable, part_status, run_attrs
    from .runtime import init_warp
    from .scene import with_outlet

    init_warp()  # on a worker too: warp started as the command line starts it (quietly)
    scene = with_outlet(job.scene, shard.outlet)
    part = part_path(job.out_dir, shard)
    if progress is None:
        progress = _worker_sink(shard.name)
    status, replace = None, False
    if part.exists():
        try:
            status = part_status(part)
        except ResultsFileError:
            if job.replace_token is None:
                raise
            status = {"complete": False, "replace_token": None}  # a damaged part, and the user said --overwrite
        replace = job.replace_token is not None and status["replace_token"] != job.replace_token
    if status is not None and status["complete"] and not replace:
        return dict(status, shard=shard.name, part=str(part), skipped=True)
    resume = part.exists() and not replace
    if resume:
        check_resumable(part, scene_text=scene.text, precision=scene.numerics.precision, scene_name=str(part))
    own = {"replace_token": job.replace_token} if job.replace_token is not None else {}
    attrs = run_attrs(scene, device=job.device, first_seed=shard.first_seed, command=" ".join(sys.argv),
                      shard=json.dumps(shard.as_dict()), host=socket.gethostname(),
                      device_name=_device_name(job.device),
                      cuda_visible_devices=os.environ.get("CUDA_VISIBLE_DEVICES", ""), **own)
    precision = scene.numerics.precision
    with ResultsWriter(part, attrs=attrs, resume=resume, overwrite=replace, interval=job.commit_every,
                       pool_dtype="f4" if precision == "float32" else "f8") as writer:
        pending, _ = run_outlet(writer, scene, gammas=list(job.gammas), fill_seeds=shard.seed_count,
                                seed=shard.first_seed, slots=job.slots, device=job.device,
                                check_steps=job.check_steps, record_angles=job.record_angles, log=log,
                                progress=progress, out_name=str(part))
        writer.mark_complete({"host": socket.gethostname(), "warpgran_version": __version__})
    return dict(part_status(part), shard=shard.name, part=str(part), skipped=False)


def _device_name(device: str) -> str:
    """The device in words (a GPU's name), for the part's provenance."""
    import warp as wp

    d = wp.get_device(device)
    return f"{d.alias} ({d.name})" if d.is_cuda else f"{d.alias} ({socket.gethostname()})"


def _worker_sink(shard: str):
    """A progress sink that posts each progress line of a shard as a Dask event (at most one a second), or None
    outside a Dask worker."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return None
    last = [-math.inf]

    def sink(what, key, done, total, text):
        now = time.monotonic()
        if now - last[0] >= 1.0 or (total is not None and done == total):
            last[0] = now
            # the unclogging's key is (done, censored)
            censored = int(key[1]) if what.startswith("unclog") and len(key) > 1 else 0
            worker.log_event(PROGRESS_TOPIC, {"shard": shard, "stage": what.split()[0], "done": done, "total": total,
                                              "censored": censored})

    return sink


# -- the Dask engine ------------------------------------------------------------------------------------------
def gpu_workers(workers: int | None, visible: list[str]) -> list[str]:
    """The GPU of each worker: one per visible GPU (``workers`` None), or ``workers`` of them round-robin over
    the visible GPUs (more workers than GPUs share them)."""
    if not visible:
        raise ConfigError("--device cuda: no CUDA device is visible (CUDA_VISIBLE_DEVICES or the driver)")
    n = len(visible) if workers is None else int(workers)
    return [visible[k % len(visible)] for k in range(n)]


def visible_gpus() -> list[str]:
    """The GPU ids a worker can be given: CUDA_VISIBLE_DEVICES's entries where it is set, else 0 .. n - 1 of the
    driver's devices."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        return [g.strip() for g in env.split(",") if g.strip()]
    import warp as wp

    return [str(k) for k in range(wp.get_cuda_device_count())]


def make_client(*, workers: int | None = None, scheduler: str | None = None, gpus=None, timeout: float = 20.0):
    """A ``distributed.Client``: of the scheduler at ``scheduler`` (an address: tcp://host:port, or a scheduler
    file), or of a new local cluster: one worker process per entry of ``gpus`` (device ids, each the only GPU
    its worker sees, through CUDA_VISIBLE_DEVICES; an id may repeat: two workers sharing one GPU), or ``workers``
    single-threaded worker processes. An address that cannot be reached in ``timeout`` seconds is a one-line
    ConfigError."""
    try:
        from distributed import Client, LocalCluster, Nanny, Scheduler, SpecCluster
    except ImportError:
        raise ConfigError("a sweep with --workers or --scheduler needs Dask: pip install 'warpgran[sweep]' "
                          "(dask.distributed)") from None
    import dask

    # a worker that dies takes its shard with it: the (local) scheduler gives the shard to another worker this
    # many times before it calls the shard failed
    dask.config.set({"distributed.scheduler.allowed-failures": 3})
    if scheduler is not None:
        try:
            if os.path.isfile(scheduler):
                return Client(scheduler_file=scheduler, timeout=timeout)
            return Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ConfigError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({msg})") from None
    if gpus is not None:
        gpus = [str(g) for g in gpus]
        spec = {f"gpu{k}-{g}": {"cls": Nanny, "options": {"nthreads": 1, "env": {"CUDA_VISIBLE_DEVICES": g},
                                                             "memory_limit": 0}}
                for k, g in enumerate(gpus)}
        cluster = SpecCluster(workers=spec, scheduler={"cls": Scheduler, "options": {"dashboard_address": ":0"}},
                              silence_logs=40)
        return Client(cluster)
    # dashboard_address ":0": the scheduler's HTTP server on a free port (None would still bind the default 8787,
    # taken by any other cluster on the machine)
    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=40)
    return Client(cluster)


def run_sweep(client, job: ShardJob, shards, *, progress="stderr", retries: int = 2) -> list[dict]:
    """Run ``shards`` on the client's workers, each a task (:func:`run_shard`), and return their counts in shard
    order. One progress line for the whole sweep (shards done, replicas done and censored, rate, ETA), fed by
    the workers' events. A shard that fails for good raises RunError naming it (the others' parts stand)."""
    from distributed import as_completed

    bar = _SweepProgress(progress, len(shards))
    client.subscribe_topic(PROGRESS_TOPIC, bar.event)
    try:
        futures = {client.submit(run_shard, job, sh, key=f"warpgran-{sh.name}-{os.getpid()}-{time.time_ns()}",
                                 retries=retries, pure=False): k for k, sh in enumerate(shards)}
        out = [None] * len(shards)
        for fut in as_completed(futures):
            k = futures[fut]
            try:
                out[k] = fut.result()
            except Exception as e:  # noqa: BLE001 -- one line naming the shard, the parts of the others stand
                msg = str(e).splitlines()[0] if str(e) else type(e).__name__
                raise RunError(f"shard {shards[k].name} failed on every try ({type(e).__name__}: {msg}); "
                               "the finished parts stand, --resume runs the rest") from None
            bar.finished(shards[k].name, out[k])
        return out
    finally:
        client.unsubscribe_topic(PROGRESS_TOPIC)
        bar.close()


class _SweepProgress:
    """The sweep's one progress line, from the shards' events (:func:`_worker_sink`) and their results."""

    def __init__(self, stream, shards: int):
        from .runloop import Progress

        self.shards = shards
        self.live: dict = {}  # shard -> its last event
        self.finished_counts: dict = {}
        # no start-up note: the client's first line waits for a worker's first event, which may take minutes
        # for reasons of the cluster as much as of compiling (workers hand their lines to the client as a sink)
        self.p = Progress(stream, "sweep", None, 1, noun="shards", startup_note=False)

    def _show(self):
        done = sum(c["replicas"] for c in self.finished_counts.values())
        censored = sum(c["censored"] for c in self.finished_counts.values())
        for name, e in self.live.items():
            if name not in self.finished_counts and e["stage"] == "unclog":
                done += e["done"]
                censored += e["censored"]
        wall = max(self.p.elapsed(), 1e-9)
        running = len([n for n in self.live if n not in self.finished_counts])
        self.p.show((len(self.finished_counts),), len(self.finished_counts), self.shards,
                    f"replicas done {done}  censored {censored}  shards running {running}  "
                    f"{done / wall * 3600:.3g} replicas/h")

    def event(self, event) -> None:
        _, msg = event
        self.live[msg["shard"]] = msg
        self._show()

    def finished(self, name: str, counts: dict) -> None:
        self.finished_counts[name] = counts
        self._show()

    def close(self) -> None:
        self.p.close()
