"""Waiting times between arch reconfigurations, measured directly on the stroboscopic angle series (pure numpy;
SPEC §4-5; change points by ``ruptures``, imported only by :func:`detect_jumps`).

The paper infers a power-law waiting-time density psi(t) ~ t^(-1-alpha), alpha ~ 0.3, from the TAMSD and the
EB; this module measures the waits themselves. Units: time in frames, one frame per vibration period (an
arch's series is an array (frames, N_phi) of opening angles in degrees, SPEC §3.5); a wait is a whole number of
periods.

* :func:`detect_jumps` -- the frames where a new arch configuration starts: the optimal segmentation of the
  series into constant pieces under white Gaussian jitter (PELT on the least-squares cost) with a BIC penalty
  measured on the series' own noise (:data:`PENALTY_RULE`); :func:`detect_all` for many series, in processes,
  with progress;
* :func:`waiting_times` -- the waits between consecutive jumps, the last right-censored, the first censored,
  complete or dropped (:func:`measure` drops it: a forward recurrence time, ``first``);
* :func:`pareto_tail_mle` -- alpha of a Pareto tail above t_min with right-censoring (the censored-Pareto /
  exponential-on-log-scale MLE), a whole-period continuity correction and the exact gamma interval;
* :func:`wait_distribution` -- the Kaplan-Meier survival of the waits (the psi(t) figure);
* :func:`event_counts` -- the number of reconfigurations n(T) in the first T frames per arch and its EB, the
  trap-model check that needs no TAMSD;
* :func:`synthetic_series` -- angle series of a Pareto CTRW with jitter, with the true jump frames;
* :func:`jitter_of`, :func:`jump_size_of` -- the within-configuration jitter and the typical jump of real
  series, so that the synthetic checks (``tools/waiting_time_validation.py``) use the noise the data have;
* :func:`match_jumps` -- recall and precision of detected against true jump frames;
* :func:`measure` -- all of it for one ensemble's series (``warpgran analyze --waiting-times``), and :func:`draw`
  its figure into two axes.

No function modifies its inputs. Bad arguments raise a one-line :class:`warpgran.errors.ConfigError` naming the
argument.
"""

import dataclasses
import itertools
import math
import os
import statistics
import time

import numpy as np

from . import _check, stats
from .errors import ConfigError

__all__ = [
    "PENALTY_RULE",
    "MAD_TO_SIGMA",
    "noise_scale",
    "detect_all",
    "detect_jumps",
    "FIRST_WAIT",
    "waiting_times",
    "pareto_tail_mle",
    "wait_distribution",
    "EventCounts",
    "event_counts",
    "synthetic_series",
    "jitter_of",
    "jump_size_of",
    "match_jumps",
    "measure",
    "draw",
]

MAD_TO_SIGMA = 1.0 / statistics.NormalDist().inv_cdf(0.75)
"""1.4826: the median absolute deviation of a normal sample times this is its standard deviation."""

PENALTY_RULE = ("pen = (d + 1) * ln(frames) in units of sigma_j^2, each angle j standardised by its jitter "
                "sigma_j = 1.4826 * MAD(diff x_j) / sqrt(2); d = number of angles with sigma_j > 0 (BIC of a "
                "mean shift in d dims: d means + 1 location per change point; Yao 1988)")
"""The default penalty of :func:`detect_jumps`, in words (written into the validation JSON)."""


# --------------------------------------------------------------------------------------------- input checks
def _series(series, name: str = "series") -> np.ndarray:
    x = np.asarray(series, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2 or x.shape[1] < 1:
        raise ConfigError(f"{name}: shape {x.shape}; need (frames >= 2, N_phi >= 1) opening angles")
    if not np.isfinite(x).all():
        raise ConfigError(f"{name}: {int((~np.isfinite(x)).sum())} non-finite angles; every angle must be finite")
    return x


def _series_list(series_list, name: str) -> list[np.ndarray]:
    if isinstance(series_list, np.ndarray) and series_list.ndim == 2:
        series_list = [series_list]
    items = list(series_list)
    if not items:
        raise ConfigError(f"{name}: empty; at least one series (frames, N_phi) is needed")
    return [_series(s, f"{name}[{i}]") for i, s in enumerate(items)]


def _jumps(jumps, frames: int, name: str = "jumps") -> np.ndarray:
    j = np.asarray(jumps, dtype=np.float64).ravel()
    if not np.isfinite(j).all() or (j != np.round(j)).any():
        raise ConfigError(f"{name}: jump frames must be whole frame indices")
    j = j.astype(np.int64)
    if j.size and (j[0] < 1 or j[-1] > frames - 1 or (np.diff(j) <= 0).any()):
        raise ConfigError(f"{name}: jump frames must be strictly increasing in 1 .. frames - 1 = {frames - 1}")
    return j


def _positive_int(value, name: str, low: int = 1) -> int:
    return _check.integer(name, value, low)


def _positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {value!r}: must be a number > 0") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ConfigError(f"{name} = {value!r}: must be a finite number > 0")
    return v


def _waits(waits, censored) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(waits, dtype=np.float64)
    if w.ndim != 1 or w.size == 0:
        raise ConfigError(f"waits: shape {w.shape}; need a non-empty 1-D array of waits (periods)")
    if not np.isfinite(w).all() or (w <= 0).any():
        raise ConfigError("waits: every wait must be finite and > 0")
    c = np.asarray(censored)
    if c.shape != w.shape:
        raise ConfigError(f"censored: shape {c.shape} for waits of shape {w.shape}; need one flag per wait")
    return w, c.astype(bool)


# ------------------------------------------------------------------------------------------------ detection
def noise_scale(series) -> np.ndarray:
    """Robust jitter of each angle of one series (degrees), shape (N_phi,):

        sigma_j = 1.4826 * median_t |d_tj - median_t d_tj| / sqrt(2),   d_tj = x_(t+1)j - x_tj,

    the median absolute deviation (MAD) of the first differences, scaled to a standard deviation and divided by
    sqrt(2) because the difference of two independent jitters has twice their variance (Donoho & Johnstone,
    Biometrika 81, 425, 1994 use the MAD for the noise level; on differences it ignores the slow part of the
    signal). The jumps are rare among the differences, so they move the median little: the estimate is that of
    the jitter between reconfigurations, not of the jumps. Where an angle's MAD is 0 (more than half of its
    differences exactly equal, as for quantised angles) the mean absolute deviation (times sqrt(pi/2)) stands
    in; an angle that never changes gets 0."""
    x = _series(series)
    d = np.diff(x, axis=0)
    dev = np.abs(d - np.median(d, axis=0))
    sigma = MAD_TO_SIGMA * np.median(dev, axis=0) / math.sqrt(2.0)
    fallback = math.sqrt(math.pi / 2.0) * dev.mean(axis=0) / math.sqrt(2.0)
    return np.where(sigma > 0.0, sigma, fallback)


def detect_jumps(series, *, penalty: float | None = None, min_size: int = 2, sigma=None) -> np.ndarray:
    """Frames where a new arch configuration starts in one angle series ``series`` (frames, N_phi), sorted,
    each in min_size .. frames - min_size (int64; empty if none).

    Model: between reconfigurations the angles are constant up to white jitter, x_t = mu_k + e_t with
    e_tj ~ N(0, sigma_j^2); at a reconfiguration the mean vector mu jumps. Each angle is standardised by its
    jitter sigma_j (:func:`noise_scale`, or ``sigma`` given in degrees, a scalar or one per angle), and the
    segmentation 0 = tau_0 < tau_1 < ... < tau_m < tau_(m+1) = frames minimises

        sum_k sum_(t in [tau_k, tau_(k+1))) |z_t - mean_k z|^2 + m * pen,

    the least-squares ("l2") cost, i.e. -2 log-likelihood of a mean shift under Gaussian jitter of known
    variance, solved exactly by PELT (Killick, Fearnhead & Eckley, J. Am. Stat. Assoc. 107, 1590, 2012; the C
    implementation of ``ruptures.KernelCPD`` with the linear kernel, whose cost is this l2 cost: Truong, Oudre
    & Vayatis, Signal Processing 167, 107299, 2020). Segments are at least ``min_size`` frames long.

    Penalty (:data:`PENALTY_RULE`): ``penalty`` None gives the BIC of this model, pen = (d + 1) ln(frames) per
    change point, d the number of angles with jitter > 0 (each change point adds d means and one location;
    Schwarz's criterion is a consistent estimator of the number of mean shifts, Yao, Stat. Probab. Lett. 6,
    181, 1988). Why this rule: the unit is the series' own jitter, so the same rule serves any vibration
    amplitude; on white noise the largest gain of a spurious change point over 1e3-1e4 frames has its 99th
    percentile at 0.5-1.0 times the BIC for d = 1..5 (measured), so pure jitter gives (almost) no jump; and a
    true jump of size Delta between segments of lengths L1, L2 is found once L1 L2 / (L1 + L2) |Delta/sigma|^2
    exceeds it. Why "l2" and not "normal": the arch's reconfigurations move the mean angles; a change of the
    jitter's variance alone is not a reconfiguration, and the "normal" cost would also split at those.
    A float ``penalty`` replaces the rule (same units, sigma^2).

    Known limit: jitter that is correlated in time (slow creep of the angles within one configuration) is
    under-estimated by the first differences and is then split into spurious steps.
    """
    x = _series(series)
    frames, n_phi = x.shape
    min_size = _positive_int(min_size, "min_size")
    if sigma is None:
        s = noise_scale(x)
    else:
        s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n_phi,)) if np.ndim(sigma) == 0 else \
            np.asarray(sigma, dtype=np.float64)
        if s.shape != (n_phi,) or not np.isfinite(s).all() or (s <= 0).any():
            raise ConfigError(f"sigma: need one finite jitter > 0 (degrees) or one per angle ({n_phi})")
    keep = s > 0.0
    d = int(keep.sum())
    if penalty is None:
        pen = (d + 1) * math.log(frames)
    else:
        pen = _positive(penalty, "penalty")
    if d == 0 or frames < 2 * min_size:
        return np.zeros(0, dtype=np.int64)
    import ruptures  # lazy: only the detector needs it

    z = np.ascontiguousarray((x[:, keep] - x[0, keep]) / s[keep])
    bkps = ruptures.KernelCPD(kernel="linear", min_size=min_size).fit(z).predict(pen=pen)
    return np.asarray(bkps[:-1], dtype=np.int64)


SERIAL_FRAMES = 200_000
"""Total frames below which :func:`detect_all` detects in this process: starting worker processes costs about a
second, more than the detection of that many frames with many jumps takes."""


def detect_all(series_list, *, workers: int | None = 1, log=None, log_interval: float = 10.0) -> list:
    """:func:`detect_jumps` (the default penalty) of every series of ``series_list``, in order.

    PELT's pruning fails on a series with few jumps, where its cost grows as frames^2: about 2 s for 2e4 frames
    without a jump on one core, a minute for 1e5 (measured, 2026-12-24), and the paper's ensembles hold hundreds
    of such arches. The series can therefore be spread over ``workers`` processes (1, the default: this
    process; None: one per CPU core this process may use; ``warpgran analyze`` takes one per core), the longest
    first, unless they hold fewer than :data:`SERIAL_FRAMES` frames in all; each series' jumps are the same in
    any process and order. The processes are started by spawning (none copies this process's threads or locks),
    which imports the caller's main script again in each: a script that asks for more than one process must
    keep its work under ``if __name__ == "__main__":``, Python's rule for every spawned process. ``log``: a
    callable given one line at the start and then at most every ``log_interval`` seconds while series remain
    (done, frames done, elapsed), or None."""
    items = [_series(s, f"series_list[{k}]") for k, s in enumerate(series_list)]
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = _positive_int(workers, "workers")
    say = log if log is not None else (lambda line: None)
    total = sum(len(x) for x in items)
    serial = workers == 1 or len(items) < 2 or total < SERIAL_FRAMES
    say(f"jump detection: {len(items)} series, {total} frames" + ("" if serial else f", {workers} processes"))
    t0 = last = time.perf_counter()
    out = [None] * len(items)
    done = frames_done = 0

    def progress():
        nonlocal last
        now = time.perf_counter()
        if now - last >= log_interval and done < len(items):
            last = now
            say(f"jump detection: {done}/{len(items)} series, {frames_done}/{total} frames [{now - t0:.0f} s]")

    if serial:
        for k, x in enumerate(items):
            out[k] = detect_jumps(x)
            done, frames_done = done + 1, frames_done + len(x)
            progress()
        return out
    import concurrent.futures
    import multiprocessing

    order = sorted(range(len(items)), key=lambda k: -len(items[k]))  # the longest first: the last to finish is short
    # spawn: a worker starts clean (no copy of this process's threads, e.g. a progress timer, or its locks)
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=min(workers, len(items)),
                                                  mp_context=multiprocessing.get_context("spawn"))
    try:
        pending = {pool.submit(detect_jumps, items[k]): k for k in order}
        while pending:
            finished, _ = concurrent.futures.wait(pending, timeout=log_interval,
                                                  return_when=concurrent.futures.FIRST_COMPLETED)
            for fut in finished:
                k = pending.pop(fut)
                out[k] = fut.result()
                done, frames_done = done + 1, frames_done + len(items[k])
            progress()
    except BaseException:  # an error or a signal: the series not yet started are dropped, not waited for
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    return out


def match_jumps(true_frames, detected_frames, *, tolerance: int = 2) -> tuple[int, float, float]:
    """One-to-one matching of detected to true jump frames: a true jump at t is matched by an unmatched detected
    one within t +- ``tolerance`` frames (greedy in time order, which is a maximum matching for intervals of
    equal width on a line). Returns (matches, recall = matches / true, precision = matches / detected); recall
    (precision) is NaN when there is no true (detected) jump."""
    t = np.sort(np.asarray(true_frames, dtype=np.float64).ravel())
    d = np.sort(np.asarray(detected_frames, dtype=np.float64).ravel())
    if tolerance < 0:
        raise ConfigError(f"tolerance = {tolerance}: must be >= 0 frames")
    matched, k = 0, 0
    for ti in t:
        while k < d.size and d[k] < ti - tolerance:
            k += 1
        if k < d.size and d[k] <= ti + tolerance:
            matched += 1
            k += 1
    recall = matched / t.size if t.size else math.nan
    precision = matched / d.size if d.size else math.nan
    return matched, recall, precision


# -------------------------------------------------------------------------------------------- waiting times
FIRST_WAIT = ("censored", "complete", "drop")
"""What :func:`waiting_times` does with the first wait (frame 0 to the first jump). ``censored``: a right-censored
wait (it began before the recording, so it lasted longer than seen). ``complete``: a whole wait (the trap clock
starts with the recording, as in SPEC §5's non-equilibrium CTRW that starts a fresh wait when the vibration
starts). ``drop``: left out, and the waits are those after the first jump (left truncation: given the first jump
time, what follows is a renewal process started afresh there, whatever happened before the recording)."""


def waiting_times(jumps, frames: int, *, first: str = "censored") -> tuple[np.ndarray, np.ndarray]:
    """Waits (periods) of a series of ``frames`` frames with reconfigurations at the frames ``jumps`` (strictly
    increasing, in 1 .. frames - 1, as :func:`detect_jumps` gives):

        edges = (0, j_1, ..., j_m, frames),   waits = diff(edges),

    with ``censored`` True for the last (from j_m to the end: it outlasted the recording) and, by default, for
    the first (from frame 0 to j_1: the configuration may have been there before the recording began); the
    m - 1 waits between jumps are complete. A series without a jump is one censored wait of ``frames`` (none
    with ``first="drop"``). Returns (waits int64, censored bool).

    ``first`` (:data:`FIRST_WAIT`) says what the first wait is. Right-censoring it ("censored") is not neutral
    for a tail fit: on 2e4 Pareto CTRWs (t0 = 1) watched for 3000 frames, pareto_tail_mle (t_min = 10) gives
    alpha = 0.268 for a true 0.3 (0.591 for 0.6) when the walk starts a fresh wait at frame 0, and 0.016
    (0.25) when the recording starts at t = 1e5, long after the walk (the first wait is then a forward
    recurrence time, far longer than a wait); ``drop`` gives 0.301 and 0.306 (0.601 and 0.602), ``complete``
    is right only in the first case (0.302), as tests/test_waiting_times.py checks. Use ``drop`` for
    :func:`pareto_tail_mle` and :func:`wait_distribution` unless the trap clock is known to start with the
    recording.
    """
    frames = _positive_int(frames, "frames")
    if first not in FIRST_WAIT:
        raise ConfigError(f"first = {first!r}: must be one of {', '.join(FIRST_WAIT)}")
    j = _jumps(jumps, frames)
    waits = np.diff(np.concatenate([[0], j, [frames]])).astype(np.int64)
    censored = np.zeros(waits.size, dtype=bool)
    censored[-1] = True
    if first == "censored" or j.size == 0:
        censored[0] = True
    if first == "drop":
        return waits[1:], censored[1:]
    return waits, censored


def _gamma_quantile_int(r: int, q: float) -> float:
    """x with P(G <= x) = q for G ~ Gamma(shape r, scale 1), r a positive integer, where
    P(G <= x) = P(Poisson(x) >= r) = sum_(k>=r) e^(-x) x^k / k!; Newton steps on it from the Wilson-Hilferty
    guess, kept inside a bisection bracket, to relative 1e-13."""
    n = r + int(50 + 40 * math.sqrt(r))  # the Poisson terms beyond k = n are below e^-800 of the largest
    log_fact = np.concatenate([[0.0], np.cumsum(np.log(np.arange(1, n, dtype=np.float64)))])  # ln k!, k < n
    k = np.arange(n)

    def cdf(x):  # the smaller of the two Poisson tails, summed directly (no cancellation)
        if x <= 0.0:
            return 0.0
        terms = np.exp(k * math.log(x) - x - log_fact)
        return float(terms[r:].sum()) if x < r else 1.0 - float(terms[:r].sum())

    z = statistics.NormalDist().inv_cdf(q)
    x = max(r * (1.0 - 1.0 / (9.0 * r) + z / (3.0 * math.sqrt(r))) ** 3, 1e-3 * r * q)
    lo, hi = 0.0, math.inf
    for _ in range(200):
        f = cdf(x) - q
        if f < 0.0:
            lo = x
        else:
            hi = x
        density = math.exp((r - 1) * math.log(x) - x - log_fact[r - 1])
        step = f / density if density > 0.0 else math.inf
        new = x - step
        if not lo < new < hi:  # Newton left the bracket: bisect (or double while there is no upper end)
            new = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * x
        if abs(new - x) <= 1e-13 * x:
            return new
        x = new
    return x


def pareto_tail_mle(waits, censored, *, t_min: float, confidence: float = 0.95,
                    discrete: bool = True) -> tuple[float, float, float]:
    """Maximum-likelihood exponent alpha of a Pareto tail psi(t) = alpha tau^alpha t^(-1-alpha), t >= tau,
    from right-censored waits, with its confidence interval: (alpha, ci_low, ci_high).

    Only waits t >= ``t_min`` enter (the tail; a censored wait below t_min says nothing about it). With r the
    number of complete (uncensored) waits among them and S = sum over all of them, complete and censored, of
    ln(t / tau), the censored log-likelihood r ln(alpha) - alpha S (+ const; a complete wait contributes
    ln psi(t), a censored one ln P(T > t) = -alpha ln(t / tau)) is maximal at

        alpha = r / S

    (Hill, Ann. Stat. 3, 1163, 1975 without censoring; on the log scale u = ln(t / tau) is exponential with rate
    alpha, whose censored MLE is events over total time on test: Epstein & Sobel, J. Am. Stat. Assoc. 48, 486,
    1953). Interval: 2 alpha S ~ chi^2(2r), i.e. alpha S ~ Gamma(r, 1), exactly under type-II censoring and to
    a good approximation under random censoring (checked by coverage in tests/test_waiting_times.py), so

        ci = (G_r^-1((1 - c)/2), G_r^-1((1 + c)/2)) / S,   c = ``confidence``.

    Continuity (``discrete`` True, the default: the waits are whole periods, ``waits`` must be integers):
    a latent continuous wait w becomes floor(w) or floor(w) + 1 frames, the latter with probability frac(w)
    (jump phases uniform within a period), so the observed integer waits >= m = ceil(t_min) stand to first
    order for the latent waits >= m - 1/2, and tau = m - 1/2 (the half-period continuity correction; the
    observed wait is unbiased for w). Choose t_min well above one period (>= 10): the correction is first
    order in 1/t_min and the residual bias of alpha is below 1 % there (tools/waiting_time_validation.py
    measures it). With ``discrete`` False, tau = t_min and the waits are taken as continuous.

    On waits from :func:`detect_jumps` the estimate inherits the detector's errors: a missed jump merges two
    waits, which puts short waits above t_min (tools/waiting_time_validation.py, t_min = 20, 250 series of
    3000 frames: alpha within its interval for jitter / jump <= 0.2, and at 0.4-0.8 for alpha = 0.3; +6 % and
    +9 % at 0.4 and 0.8 for alpha = 0.6).

    Returns NaNs when no complete wait reaches t_min (r = 0: the likelihood has no maximum inside alpha > 0),
    and when every tail wait equals tau (S = 0, possible only with ``discrete`` False): r ln(alpha) then grows
    without bound, and the pivot's interval would be [inf, inf], a certainty that one value's repeats do not give.
    """
    w, c = _waits(waits, censored)
    t_min = _positive(t_min, "t_min")
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence = {confidence!r}: must be in (0, 1)")
    if discrete:
        if (w != np.round(w)).any():
            raise ConfigError("waits: not whole periods; pass discrete=False for continuous waits")
        m = math.ceil(t_min)
        tau = m - 0.5
        sel = w >= m
    else:
        tau = t_min
        sel = w >= t_min
    r = int((sel & ~c).sum())
    S = float(np.log(w[sel] / tau).sum())
    if r == 0 or S <= 0.0:
        return math.nan, math.nan, math.nan
    lo = _gamma_quantile_int(r, 0.5 * (1.0 - confidence)) / S
    hi = _gamma_quantile_int(r, 0.5 * (1.0 + confidence)) / S
    return r / S, lo, hi


def wait_distribution(waits, censored, *, confidence: float = 0.95) -> stats.KaplanMeier:
    """Kaplan-Meier survival P(wait > t) of the waits with their censoring (:func:`warpgran.stats.kaplan_meier`,
    Greenwood band); psi(t) is its density, e.g. :func:`warpgran.stats.kaplan_meier_density` on log bins at
    least one period wide. A Pareto tail is a straight line of slope -alpha on log-log axes. The censored
    first waits of the series are treated as at risk up to their length (right-censored), which they are
    only approximately (see :func:`waiting_times`)."""
    w, c = _waits(waits, censored)
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence = {confidence!r}: must be in (0, 1)")
    return stats.kaplan_meier(w, c, confidence=confidence)


# ------------------------------------------------------------------------------------------- event counts
@dataclasses.dataclass(frozen=True)
class EventCounts:
    """Number of reconfigurations in the first ``T`` frames: ``counts`` n_i(T) (int64, one per series used),
    ``series`` the indices of those series in the input (all, or those with at least T frames), ``eb`` the
    ergodicity-breaking parameter of the counts <n^2>/<n>^2 - 1 (NaN if every count is 0 or fewer than 2 series
    are used: the variance of one count is 0 by construction, not a measured EB), ``eb_se`` its bootstrap
    standard error over the series (:func:`warpgran.stats.bootstrap_se`; NaN with fewer than
    :data:`EB_SE_MIN_SERIES` series, where it would understate the spread, or where a resampling measures
    nothing, e.g. all counts equal), and ``eb_limit`` its T -> infinity value for a Pareto
    CTRW of the given ``alpha`` (NaN if none given)."""

    T: int
    counts: np.ndarray
    series: np.ndarray
    eb: float
    eb_se: float
    eb_limit: float


EB_RESAMPLES = 400
"""Bootstrap resamples of the series behind each EB of n(T)'s standard error (:func:`event_counts`): the counts
are resampled, not the series re-segmented, so 400 cost about 20 ms per T for 10-700 series (measured on one
core, 2026-12-24); the se is then known to about 4 % (1 / sqrt(2 x 400))."""

EB_SE_MIN_SERIES = 10
"""Fewest series an EB of n(T) is given a bootstrap error for. Measured (600 ensembles each, T = 200): the mean
bootstrap se over the true spread of EB_n across independent ensembles is 0.37 / 0.50 / 0.61 / 0.79 / 0.97 at 2 /
3 / 5 / 10 / 60 series for exponential waits, 0.50 / 0.75 / 0.90 / 1.00 / 0.94 for Pareto waits of alpha = 0.5:
below 10 it understates the uncertainty by up to a factor of 3, so none is given (NaN) rather than a bar that
looks tighter than the data allow (tests/test_waiting_times.py checks 10 and 60)."""


def _eb_of(n: np.ndarray) -> float:
    """<n^2>/<n>^2 - 1 of counts n (population variance); NaN for fewer than 2 counts or a mean of 0."""
    mean = n.mean() if n.size else 0.0
    return float(n.var() / mean**2) if mean > 0 and n.size >= 2 else math.nan  # one count has no spread to measure


def event_counts(jumps_per_series, T: int, *, frames=None, alpha: float | None = None,
                 resamples: int = EB_RESAMPLES, rng=None) -> EventCounts:
    """n_i(T) = #{jumps j of series i : j < T}, the reconfigurations seen in frames 0 .. T-1, and

        EB_n = <n^2> / <n>^2 - 1 = Var(n) / <n>^2   (ensemble averages over the series, population variance).

    Trap-model check: for a renewal process of waits psi(t) ~ t^(-1-alpha), 0 < alpha < 1, n(T) / <n(T)>
    tends to a Mittag-Leffler variable and

        EB_n -> 2 Gamma(1 + alpha)^2 / Gamma(1 + 2 alpha) - 1   (T -> infinity),

    the same limit as the TAMSD's EB at Delta/T -> 0 (He, Burov, Metzler & Barkai, PRL 101, 058101, 2008;
    Schulz, Barkai & Metzler, PRX 4, 011028, 2014), but reached already at finite T (SPEC §5: 0.8145 +- 0.002
    at alpha = 0.3, T = 1e6 against 0.8029); for exponential waits EB_n -> 0 as 1 / <n>. ``frames`` (one length
    per series) drops the series shorter than T, which did not cover the window; without it every series is
    taken to cover it. ``alpha`` fills in :attr:`EventCounts.eb_limit`. The standard error resamples the series'
    counts ``resamples`` times with replacement (``rng``, default ``numpy.random.default_rng(0)``: the same data
    give the same error); it is that of EB_n at this number of series, whose sampling distribution is skewed
    for heavy-tailed waits (a few series with many events carry the variance), so read it as a scale, not as a
    symmetric interval.
    """
    items = list(jumps_per_series)
    if not items:
        raise ConfigError("jumps_per_series: empty; at least one series' jump frames are needed")
    T = _positive_int(T, "T")
    if frames is None:
        use = np.arange(len(items))
    else:
        f = np.asarray(frames)
        if f.shape != (len(items),):
            raise ConfigError(f"frames: shape {f.shape}; need one length per series ({len(items)})")
        use = np.flatnonzero(f >= T)
    counts = []
    for i in use:
        j = np.asarray(items[i], dtype=np.float64).ravel()
        if not np.isfinite(j).all():
            raise ConfigError(f"jumps_per_series[{i}]: jump frames must be finite")
        counts.append(int((j < T).sum()))
    n = np.asarray(counts, dtype=np.int64)
    resamples = _positive_int(resamples, "resamples", low=2)
    eb = _eb_of(n)
    rng = np.random.default_rng(0) if rng is None else rng
    se = (stats.bootstrap_se(lambda sel: _eb_of(n[sel]), n.size, rng, resamples)
          if math.isfinite(eb) and n.size >= EB_SE_MIN_SERIES else math.nan)
    limit = math.nan if alpha is None else stats.eb_limit(_positive(alpha, "alpha"))
    return EventCounts(T, n, use.astype(np.int64), eb, se, limit)


# ------------------------------------------------------------------------------------ synthetic and jitter
def synthetic_series(rng: np.random.Generator, frames: int, n_phi: int, alpha: float, *, jitter: float,
                     jump_size: float, t0: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An arch's angle series under the trap model: renewal times of Pareto waits w = t0 U^(-1/alpha)
    (psi(w) ~ w^(-1-alpha); :func:`warpgran.stats.ctrw`'s generator, a fresh wait at t = 0) up to the last
    frame, at each of which every angle jumps by an independent N(0, jump_size^2) (degrees); the frame f shows
    the configuration reached by the renewals at times <= f, plus white jitter N(0, jitter^2) per angle and
    frame. Angles start at 150 degrees (a typical opening angle; nothing here depends on it).

    Returns (series (frames, n_phi) float64, true jump frames int64): the frames ceil(t_k) where the shown
    configuration changes, several renewals within one period counting as one jump."""
    frames = _positive_int(frames, "frames", 2)
    n_phi = _positive_int(n_phi, "n_phi")
    alpha = _positive(alpha, "alpha")
    try:
        jitter = float(jitter)
    except (TypeError, ValueError):
        raise ConfigError(f"jitter = {jitter!r}: must be a finite number >= 0 (degrees)") from None
    if not (math.isfinite(jitter) and jitter >= 0.0):
        raise ConfigError(f"jitter = {jitter!r}: must be a finite number >= 0 (degrees)")
    jump_size = _positive(jump_size, "jump_size")
    t0 = _positive(t0, "t0")
    times = stats._jump_times(float(frames - 1), alpha, rng, t0, None)
    steps = rng.normal(0.0, jump_size, (times.size, n_phi))
    first = np.ceil(times).astype(np.int64)
    shift = np.zeros((frames + 1, n_phi))
    np.add.at(shift, first, steps)
    series = 150.0 + np.cumsum(shift[:frames], axis=0) + rng.normal(0.0, 1.0, (frames, n_phi)) * jitter
    return series, np.unique(first)


def jitter_of(series_list) -> float:
    """The within-configuration jitter (degrees) of real angle series, pooled: 1.4826 MAD / sqrt(2) of the first
    differences of every angle of every series (:func:`noise_scale`'s estimator on the pooled differences; the
    rare jumps move the median little). A list of (frames, N_phi) arrays, or one array."""
    xs = _series_list(series_list, "series_list")
    d = np.concatenate([np.diff(x, axis=0).ravel() for x in xs])
    return float(MAD_TO_SIGMA * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def jump_size_of(series_list, jumps_list) -> float:
    """The typical jump of one angle at a reconfiguration (degrees): 1.4826 MAD of the per-angle differences of
    the median angles of the two segments around every jump (segments between consecutive jumps, as
    :func:`detect_jumps` gives them), i.e. the jump_size of :func:`synthetic_series` for N(0, jump_size^2)
    jumps. With :func:`jitter_of` it places real data on the jitter / jump_size axis of the validation."""
    xs = _series_list(series_list, "series_list")
    js = list(jumps_list)
    if len(js) != len(xs):
        raise ConfigError(f"jumps_list: {len(js)} jump arrays for {len(xs)} series; need one per series")
    diffs = []
    for i, (x, j) in enumerate(zip(xs, js)):
        j = _jumps(j, x.shape[0], f"jumps_list[{i}]")
        if not j.size:
            continue
        edges = np.concatenate([[0], j, [x.shape[0]]])
        med = np.array([np.median(x[a:b], axis=0) for a, b in itertools.pairwise(edges)])
        diffs.append(np.diff(med, axis=0).ravel())
    if not diffs:
        return math.nan
    d = np.concatenate(diffs)
    return float(MAD_TO_SIGMA * np.median(np.abs(d - np.median(d))))


# ------------------------------------------------------------------------------------ the data's measurement
MIN_FRAMES = 20
"""The shortest series :func:`measure` segments (periods): a shorter one holds no wait a tail fit could use."""

T_MIN = 20
"""The default t_min of the tail fit (periods): the half-period correction leaves a bias below 1 % above 10
(:func:`pareto_tail_mle`), and the detector's validation (tools/waiting_time_validation.py,
docs/benchmarks/waiting_times.json) is at 20."""


def measure(series_list, *, t_min: float = T_MIN, T_values=None, confidence: float = 0.95,
            alpha_reference: dict | None = None, workers: int | None = 1, log=None) -> dict:
    """The waiting times of the recorded arches, directly: every series of at least :data:`MIN_FRAMES` frames (each
    an arch's stroboscopic angles up to its collapse, (frames, N_phi)) segmented by :func:`detect_jumps`; its waits
    by :func:`waiting_times` with the first dropped (the recording starts when the vibration starts, not at a
    reconfiguration: the first interval is a forward recurrence time, and dropping it is the unbiased choice,
    :func:`waiting_times`), the last censored (the arch collapsed or the run ended during it); pooled over the arches:

    * ``psi``: the Kaplan-Meier survival of the waits (:func:`wait_distribution`): ``t`` the event times
      (periods), ``survival`` S(t), ``lower`` and ``upper`` its pointwise band at ``confidence``, all of shape
      (event times,); ``last_time`` the longest wait (S is estimated up to there), ``censored_t`` the distinct
      lengths of the censored waits (periods);
    * ``alpha_wait`` and ``alpha_wait_ci``: the censored Pareto tail MLE above ``t_min`` (:func:`pareto_tail_mle`),
      with ``tail_complete``, the complete waits it rests on, and ``alpha_by_t_min``, the same at 2 and 5 t_min
      (a tail exponent should not drift with t_min);
    * ``event_counts``: for each T of ``T_values`` (default 50, 100, 200, 500, ... up to the longest series) the
      EB of n(T) over the arches that lasted T (:func:`event_counts`: ``arches``, ``mean_events``, ``eb`` and its
      bootstrap ``eb_se``) beside the renewal limit at alpha_wait and at each alpha of ``alpha_reference`` (e.g.
      {"tamsd": 0.3, "msd": 0.31});
    * ``jitter`` and ``jump_size`` of the data (:func:`jitter_of`, :func:`jump_size_of`) and their ratio, which
      places the data on the detector's validation table (docs/benchmarks/waiting_times.json);
    * ``residual_lag1``: the lag-1 autocorrelation of the angles about their segment means, pooled (0 for the
      white jitter the detector assumes; near 1 where the angles creep within a configuration, which the
      detector then cuts into steps: the waits are then those of the creep's discretisation, not of
      reconfigurations);
    * the counts: ``series``, ``series_used``, ``series_left_out`` (those not used, by why: not a (frames, N_phi)
      array, shorter than MIN_FRAMES, not finite), ``jumps``, ``waits``, ``censored``; ``penalty_rule``.

    No series long enough, or no complete wait above t_min, gives NaN numbers with a ``note`` saying so.
    ``workers`` and ``log``: the jump detection's processes and progress lines (:func:`detect_all`)."""
    t_min = _positive(t_min, "t_min")
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence = {confidence!r}: must be in (0, 1)")
    if isinstance(series_list, np.ndarray) and series_list.dtype != object and series_list.ndim == 2:
        raise ConfigError(f"series_list: one array of shape {series_list.shape} given; pass a list of (frames, N_phi) "
                          "arrays, one per arch")
    items = [np.asarray(s, dtype=np.float64) for s in series_list]
    # each series left out, by why (a caller other than warpgran analyze, which cleans its series, is told)
    why = {"not a (frames, N_phi) array": sum(1 for s in items if s.ndim != 2 or s.shape[1] < 1),
           f"shorter than {MIN_FRAMES} frames": sum(1 for s in items if s.ndim == 2 and s.shape[1] >= 1
                                                    and s.shape[0] < MIN_FRAMES),
           "not finite": sum(1 for s in items if s.ndim == 2 and s.shape[1] >= 1 and s.shape[0] >= MIN_FRAMES
                             and not np.isfinite(s).all())}
    used = [s for s in items if s.ndim == 2 and s.shape[0] >= MIN_FRAMES and s.shape[1] >= 1 and np.isfinite(s).all()]
    out = {"series": len(items), "series_used": len(used),
           "series_left_out": {k: v for k, v in why.items() if v}, "min_frames": MIN_FRAMES, "t_min": float(t_min),
           "confidence": confidence,
           "penalty_rule": PENALTY_RULE, "first_wait": "dropped (a forward recurrence time: the recording starts "
           "with the vibration, not at a reconfiguration)", "alpha_reference": dict(alpha_reference or {})}
    nan = math.nan
    if not used:
        left = "; ".join(f"{v} {k}" for k, v in out["series_left_out"].items())
        out.update(jumps=0, waits=0, censored=0, alpha_wait=nan, alpha_wait_ci=[nan, nan], tail_complete=0,
                   alpha_by_t_min={}, event_counts=[], jitter=nan, jump_size=nan, jitter_over_jump=nan, psi=None,
                   note=f"no finite (frames, N_phi) arch series of at least {MIN_FRAMES} frames"
                   + (f" (left out: {left})" if left else ""))
        return out
    jumps = detect_all(used, workers=workers, log=log)
    pieces = [waiting_times(j, len(s), first="drop") for j, s in zip(jumps, used)]
    waits = np.concatenate([w for w, _ in pieces]) if pieces else np.zeros(0, np.int64)
    cens = np.concatenate([c for _, c in pieces]) if pieces else np.zeros(0, bool)
    out.update(jumps=int(sum(len(j) for j in jumps)), waits=int(waits.size), censored=int(cens.sum()))
    jitter = jitter_of(used)
    size = jump_size_of(used, jumps) if out["jumps"] else nan
    out["residual_lag1"] = _residual_lag1(used, jumps)
    out.update(jitter=jitter, jump_size=size, jitter_over_jump=jitter / size if size and math.isfinite(size) else nan)
    if waits.size:
        km = wait_distribution(waits, cens, confidence=confidence)
        out["psi"] = {"t": km.time.tolist(), "survival": km.survival.tolist(), "lower": km.lower.tolist(),
                      "upper": km.upper.tolist(), "last_time": km.last_time,
                      "censored_t": np.unique(waits[cens]).astype(float).tolist()}
        a, lo, hi = pareto_tail_mle(waits, cens, t_min=t_min, confidence=confidence)
        out["tail_complete"] = int(((waits >= math.ceil(t_min)) & ~cens).sum())
        out["alpha_by_t_min"] = {f"{k * t_min:g}": pareto_tail_mle(waits, cens, t_min=k * t_min,
                                                                      confidence=confidence)[0] for k in (2, 5)}
    else:
        a = lo = hi = nan
        out.update(psi=None, tail_complete=0, alpha_by_t_min={})
    out.update(alpha_wait=a, alpha_wait_ci=[lo, hi])
    if not math.isfinite(a):
        out["note"] = f"no complete wait of at least t_min = {t_min:g} periods: no tail exponent"
    longest = max(len(s) for s in used)
    if T_values is None:
        T_values = [T for T in (50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000) if T <= longest]
    frames = np.array([len(s) for s in used])
    rows = []
    for T in T_values:
        ec = event_counts(jumps, int(T), frames=frames, alpha=a if math.isfinite(a) and 0 < a < 1 else None)
        row = {"T": int(T), "arches": int(ec.counts.size), "mean_events": float(ec.counts.mean()) if ec.counts.size
               else nan, "eb": ec.eb, "eb_se": ec.eb_se, "eb_limit_alpha_wait": ec.eb_limit}
        for name, alpha in (alpha_reference or {}).items():
            row[f"eb_limit_alpha_{name}"] = stats.eb_limit(alpha) if alpha and 0 < alpha < 1 else nan
        rows.append(row)
    out["event_counts"] = rows
    return out


def _residual_lag1(series_list, jumps_list) -> float:
    """sum_t r_t r_{t+1} / sum_t r_t^2 of the residuals r (angles minus their segment's mean, per angle), over
    consecutive frames of the same segment, pooled over the series and angles."""
    num = den = 0.0
    for x, j in zip(series_list, jumps_list):
        edges = np.concatenate([[0], np.asarray(j, dtype=np.int64), [len(x)]])
        for a, b in zip(edges[:-1], edges[1:]):
            seg = x[a:b]
            if len(seg) < 3:
                continue
            r = seg - seg.mean(axis=0)
            num += float(np.sum(r[:-1] * r[1:]))
            den += float(np.sum(r * r))
    return num / den if den > 0 else math.nan


def draw(result: dict, axes, *, title: str = "") -> list[str]:
    """Draw :func:`measure`'s ``result`` into two matplotlib axes (``warpgran analyze`` saves them,
    :class:`warpgran.analyze.FigureFolder`): the waits' Kaplan-Meier survival P(wait > t) on log-log axes, from
    one period to the longest wait (where S falls to 0, its last positive step drawn on up to there; the curves of
    :func:`warpgran.stats.survival_steps`), with its pointwise band and a tick "|" on the curve at each censored
    wait length; the fitted tail with its interval above t_min,

        P(wait > t) = S(m - 1) (t / tau)^(-alpha),   m = ceil(t_min), tau = m - 1/2   (t >= tau),

    S(m - 1) = P(wait >= m) the share of the waits in the tail the fit rests on (:func:`pareto_tail_mle`), drawn
    dashed for alpha and shaded between its interval's ends; and the EB of the event counts n(T) against T, with
    its bootstrap standard error as a bar (a hollow point without one below :data:`EB_SE_MIN_SERIES` arches or
    where it measures nothing) and the number of arches behind each point written beside it (the arches that
    lasted T: fewer as T grows), beside the renewal limits. Returns the notes drawn (a panel without data says
    so); the caller draws only a result with waits (``result["psi"]``)."""
    a1, a2 = axes
    said = []
    psi = result["psi"]
    t, s = np.asarray(psi["t"], dtype=np.float64), np.asarray(psi["survival"], dtype=np.float64)
    lower = np.asarray(psi["lower"], dtype=np.float64)
    upper = np.asarray(psi["upper"], dtype=np.float64)
    tc = np.asarray(psi["censored_t"], dtype=np.float64)
    last = float(psi["last_time"])

    def surv(x):  # S(x), right-continuous, 1 before the first event
        return np.concatenate([[1.0], s])[np.searchsorted(t, np.asarray(x, dtype=np.float64), side="right")]

    # the steps from one period (the shortest wait) to the longest wait, cut where S falls to 0 (no place on a
    # log axis) with the last positive step drawn on up to there, as the unclogging CCDF is drawn
    vt, vs, vlo, vhi = stats.positive_steps(*stats.survival_steps(t, s, lower, upper, last, start=1.0))
    line, = a1.step(vt, vs, where="post", label=f"Kaplan-Meier of {result['waits']} waits")
    a1.fill_between(vt, vlo, vhi, step="post", color=line.get_color(),
                    alpha=0.2, lw=0, label=f"{100 * result['confidence']:g} % pointwise band")
    if tc.size:
        a1.plot(tc, surv(tc), "|", color=line.get_color(), ms=8, label=f"censored ({result['censored']} waits)")
    if not t.size:
        said.append("no complete wait: S(t) = 1 up to the censored waits")
        a1.text(0.5, 0.5, said[-1], ha="center", transform=a1.transAxes)
    a = result["alpha_wait"]
    if math.isfinite(a) and a > 0:
        tm = result["t_min"]
        m = math.ceil(tm)
        tau = m - 0.5
        x = np.geomspace(tau, max(last, tau * 1.01), 50)
        s0 = float(surv(m - 1))
        lo, hi = result["alpha_wait_ci"]
        a1.plot(x, s0 * (x / tau) ** -a, "k--", lw=1, label=f"tail above t_min = {tm:g}: alpha = {a:.3f} "
                                                           f"[{lo:.3f}, {hi:.3f}]")
        if math.isfinite(lo) and math.isfinite(hi):
            a1.fill_between(x, s0 * (x / tau) ** -lo, s0 * (x / tau) ** -hi, color="k", alpha=0.1, lw=0)
    a1.set_xscale("log")
    a1.set_yscale("log")
    a1.set_xlabel("wait t (periods)")
    a1.set_ylabel("P(wait > t)")
    a1.legend(fontsize=7)
    rows = [r for r in result["event_counts"] if math.isfinite(r["eb"])]
    if rows:
        line, = a2.plot([r["T"] for r in rows], [r["eb"] for r in rows], "-", label="EB of n(T); n = the arches "
                        "that lasted T")
        sure = [r for r in rows if math.isfinite(r["eb_se"])]
        bare = [r for r in rows if not math.isfinite(r["eb_se"])]
        if sure:
            a2.errorbar([r["T"] for r in sure], [r["eb"] for r in sure], yerr=[r["eb_se"] for r in sure], fmt="o",
                        capsize=3, color=line.get_color(), label="+- bootstrap se over the arches")
        if bare:  # hollow: a value without a measured uncertainty, not a sure one
            a2.plot([r["T"] for r in bare], [r["eb"] for r in bare], "o", mfc="none", color=line.get_color(),
                    label=f"no error: fewer than {EB_SE_MIN_SERIES} arches, or no spread among them")
        for r in rows:
            a2.annotate(f"n={r['arches']}", (r["T"], r["eb"]), textcoords="offset points", xytext=(4, 4), fontsize=7)
        keys = ["eb_limit_alpha_wait"] + [k for k in rows[0] if k.startswith("eb_limit_alpha_")
                                          and k != "eb_limit_alpha_wait"]
        for n, key in enumerate(keys):
            v = rows[0].get(key, math.nan)
            if v is not None and math.isfinite(v):
                a2.axhline(v, ls="--" if n == 0 else ":", color="k" if n == 0 else f"C{n}", lw=1,
                           label=f"renewal limit at alpha_{key.rsplit('_', 1)[-1]}")
        a2.set_xscale("log")
        a2.legend(fontsize=7)
    else:
        said.append("no EB of n(T): fewer than 2 arches lasted any T, or none had an event"
                    if result["event_counts"] else "no event counts (no arch lasted the shortest T)")
        a2.text(0.5, 0.5, said[-1], ha="center", transform=a2.transAxes)
    a2.set_xlabel("T (periods)")
    a2.set_ylabel("EB_n = Var n(T) / <n(T)>^2")
    a1.figure.suptitle(title or "waiting times between arch reconfigurations, measured directly", fontsize=10)
    return said
