"""Statistics of unclogging times and arch-shape trajectories (pure numpy; SPEC §5).

Unclogging times (one per replica, in vibration periods; censored replicas had not unclogged at T_max):

* :func:`ccdf` -- the paper's estimator P(t >= tau) of the uncensored times;
* :func:`kaplan_meier` -- the survival function with right-censoring and a Greenwood confidence band, its
  median with a confidence interval (:meth:`KaplanMeier.median_ci`);
* :func:`restricted_mean` -- the restricted mean survival time (area under the Kaplan-Meier curve up to tau)
  with its Greenwood-type standard error (small-sample factor m / (m - 1), m events): the mean that censoring allows
  (the plain mean of the unclogged replicas is biased low);
* :func:`log_binned_pdf` -- p(t) on logarithmic bins of the uncensored times (the paper's estimator);
* :func:`kaplan_meier_density` -- the censoring-aware density -dS/dt from the Kaplan-Meier increments on
  logarithmic bins at least one vibration period wide (:func:`whole_period_log_edges`).

Arch-angle trajectories (arrays of shape (frames, N_phi), one per arch, of different lengths; one frame per
vibration period):

* :func:`ensemble_msd` -- <phi^2(t)> over the arches alive at t;
* :func:`tamsd` -- the time-averaged MSD delta^2(Delta, T) of one trajectory by FFT, O(n log n), with the
  direct O(n Delta) twin :func:`tamsd_direct`;
* :func:`ergodicity_breaking` -- xi = delta^2 / <delta^2> and EB = <xi^2> - <xi>^2;
* :func:`ctrw` -- continuous-time random walks with power-law waiting times, sampled on frames, to set the
  data beside the model; :func:`ctrw_events` gives the same walks as jump lists and :func:`tamsd_piecewise`
  their frame TAMSD exactly in O(jumps), so that T = 1e6 .. 1e8 frames cost nothing.

No function modifies its inputs.
"""

import dataclasses
import math
import statistics

import numpy as np

__all__ = [
    "ccdf",
    "KaplanMeier",
    "kaplan_meier",
    "RMST_MIN_EVENTS",
    "restricted_mean",
    "log_binned_pdf",
    "whole_period_log_edges",
    "KaplanMeierDensity",
    "kaplan_meier_density",
    "ensemble_msd",
    "tamsd",
    "tamsd_direct",
    "tamsd_grid",
    "ergodicity_breaking",
    "ergodicity_breaking_brownian",
    "ctrw",
    "ctrw_events",
    "tamsd_piecewise",
    "TamsdEnsemble",
    "ensemble_tamsd",
    "eb_by_ratio",
    "fit_alpha_tamsd",
    "fit_alpha_msd",
    "BOOTSTRAP_MIN_ITEMS",
    "BOOTSTRAP_MIN_FINITE_FRACTION",
    "BOOTSTRAP_ROUNDOFF",
    "eb_limit",
    "ctrw_eb",
    "xi_distribution",
]


def _times(times) -> np.ndarray:
    t = np.asarray(times, dtype=np.float64).ravel()
    if t.size == 0:
        raise ValueError("times: empty; at least one time is needed")
    if not np.isfinite(t).all() or (t < 0).any():
        raise ValueError("times: every time must be finite and >= 0")
    return t


def ccdf(times) -> tuple[np.ndarray, np.ndarray]:
    """The paper's complementary CDF of measured (uncensored) times: for each recorded time tau_i (sorted
    ascending), the fraction of times >= tau_i,

        P(t >= tau_i) = #{j : t_j >= tau_i} / n.

    Returns (tau sorted, P); ties share the value of their first occurrence.
    """
    t = np.sort(_times(times))
    n = t.size
    first = np.searchsorted(t, t, side="left")
    return t, (n - first) / n


@dataclasses.dataclass(frozen=True)
class KaplanMeier:
    """Kaplan-Meier estimate (Kaplan & Meier, J. Am. Stat. Assoc. 53, 457, 1958) at the distinct event
    times ``time``: ``survival`` S(t) = P(T > t) = prod_{t_j <= t} (1 - d_j / n_j) with d_j events among n_j
    at risk; ``standard_error`` Greenwood's S sqrt(sum d_j / (n_j (n_j - d_j))); ``lower``/``upper`` the
    pointwise band from Greenwood's variance on the log(-log S) scale (Kalbfleisch & Prentice, 2002, §1.4);
    ``at_risk`` n_j and ``events`` d_j; ``last_time`` the largest observed time, event or censoring (S is
    estimated up to there and not beyond, unless it has fallen to 0). Times in vibration periods; the arrays
    are all of shape (distinct event times,), empty when nothing is observed to happen.

    Where S falls to 0 (every replica still at risk unclogs, n_j = d_j) Greenwood's variance is undefined; the
    band is set to 0 there, as lifelines does (the lower band is <= S = 0 in any case; the upper one there is a
    placeholder, which :meth:`quantile_ci` does not read as a limit) and ``standard_error`` to 0."""

    time: np.ndarray
    survival: np.ndarray
    standard_error: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    at_risk: np.ndarray
    events: np.ndarray
    n: int
    n_censored: int
    last_time: float = math.nan

    def __call__(self, t) -> np.ndarray:
        """S(t) = P(T > t) at any times (right-continuous step function, 1 before the first event)."""
        k = np.searchsorted(self.time, np.asarray(t, dtype=np.float64), side="right")
        return np.concatenate([[1.0], self.survival])[k]

    def ccdf(self, t) -> np.ndarray:
        """P(T >= t) = S(t-), the quantity the paper's estimator :func:`ccdf` gives without censoring."""
        k = np.searchsorted(self.time, np.asarray(t, dtype=np.float64), side="left")
        return np.concatenate([[1.0], self.survival])[k]

    def quantile(self, q: float) -> float:
        """Smallest event time with S(t) <= 1 - q (the q-quantile of the unclogging time); NaN if the survival
        never falls that low (too many censored replicas to tell)."""
        k = np.flatnonzero(self.survival <= 1.0 - q + 1e-12)
        return float(self.time[k[0]]) if k.size else math.nan

    def median(self) -> float:
        """:meth:`quantile` (0.5)."""
        return self.quantile(0.5)

    def quantile_ci(self, q: float) -> tuple[float, float]:
        """Confidence interval of the q-quantile read from the pointwise band, the reading of Brookmeyer &
        Crowley (Biometrics 38, 29, 1982) that R's ``survfit`` and lifelines'
        ``median_survival_times(kmf.confidence_interval_)`` make: the lower limit is the first event time
        where the lower band falls to 1 - q, the upper limit the first where the upper band does,

            t_lo = min{t_j : lower(t_j) <= 1 - q},   t_hi = min{t_j : upper(t_j) <= 1 - q}

        (periods; the confidence level is the band's). Either is NaN where its band never falls that low:
        t_hi is then "not reached" (too few events, or too many censored, after the quantile), a bound the
        data cannot give, not a number to report.

        t_hi is NaN too, *undefined*, where the upper band would first fall to 1 - q only at the time S falls to
        0 (:meth:`quantile_ci_undefined`): no replica is left at risk after it (n_j = d_j), Greenwood's variance
        is undefined there, and the band's 0 at that time is a placeholder, not a limit. lifelines reads t_hi
        at that time, which makes e.g. one replica unclogged at 7 a 95 % interval [7, 7], and several
        identical replicas one of zero width. t_lo needs no such care: a lower band is <= S = 0 whatever the
        variance, so the lower band falls to 1 - q at that time as a fact."""
        def first(band):
            k = np.flatnonzero(band <= 1.0 - q + 1e-12)
            return int(k[0]) if k.size else None

        lo, hi = first(self.lower), first(self.upper)
        t_lo = float(self.time[lo]) if lo is not None else math.nan
        t_hi = float(self.time[hi]) if hi is not None and self.survival[hi] > 0.0 else math.nan
        return t_lo, t_hi

    def quantile_ci_undefined(self, q: float) -> tuple[bool, bool]:
        """Which limits of :meth:`quantile_ci` (q) are NaN because they are undefined, rather than not reached:
        (False, True) where the upper band stays above 1 - q up to the time S falls to 0, so that t_hi could be
        read only at the time no replica is left at risk (:attr:`last_time`); the lower limit is never
        undefined (see :meth:`quantile_ci`)."""
        k = np.flatnonzero(self.upper <= 1.0 - q + 1e-12)
        return False, bool(k.size and not self.survival[k[0]] > 0.0)

    def median_ci(self) -> tuple[float, float]:
        """:meth:`quantile_ci` (0.5): the interval of the median."""
        return self.quantile_ci(0.5)

    def median_ci_undefined(self) -> tuple[bool, bool]:
        """:meth:`quantile_ci_undefined` (0.5)."""
        return self.quantile_ci_undefined(0.5)


def kaplan_meier(times, censored=None, *, confidence: float = 0.95) -> KaplanMeier:
    """Kaplan-Meier survival of ``times`` where ``censored[i]`` marks a replica still clogged at ``times[i]``
    (right-censored: it is at risk up to and including that time, as is standard)."""
    t = _times(times)
    c = np.zeros(t.size, dtype=bool) if censored is None else np.asarray(censored, dtype=bool).ravel()
    if c.shape != t.shape:
        raise ValueError(f"censored: {c.size} flags for {t.size} times")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence}: must be in (0, 1)")
    order = np.argsort(t, kind="stable")
    t, c = t[order], c[order]
    uniq = np.unique(t[~c])
    at_risk = t.size - np.searchsorted(t, uniq, side="left")
    events = np.searchsorted(t[~c], uniq, side="right") - np.searchsorted(t[~c], uniq, side="left")
    surv = np.cumprod(1.0 - events / at_risk)
    with np.errstate(divide="ignore", invalid="ignore"):
        green = np.cumsum(events / (at_risk * (at_risk - events)))
        z = statistics.NormalDist().inv_cdf(0.5 + 0.5 * confidence)
        log_s = np.log(surv)
        se = np.sqrt(green) / np.abs(log_s)
        lo = np.exp(-np.exp(np.log(-log_s) + z * se))
        hi = np.exp(-np.exp(np.log(-log_s) - z * se))
    lo = np.where(surv > 0, lo, 0.0)
    hi = np.where(surv > 0, hi, 0.0)
    lo = np.where(np.isfinite(lo), lo, surv)
    hi = np.where(np.isfinite(hi), hi, surv)
    with np.errstate(invalid="ignore"):
        se_s = np.where(surv > 0, surv * np.sqrt(green), 0.0)
    return KaplanMeier(uniq, surv, se_s, lo, hi, at_risk, events, int(t.size), int(c.sum()), float(t[-1]))


RMST_MIN_EVENTS = 2
"""Fewest events (unclogged replicas) up to tau for a standard error of the restricted mean: the Greenwood-type
variance is a sum over the events; with none it is 0 by construction (S = 1 on [0, tau] is then a bound from
the censoring, not a measured spread), and with one it rests on a single term, d / (n (n - d)), whatever the
spread of the times (and its small-sample factor m / (m - 1) is infinite)."""


def survival_steps(time, survival, lower, upper, last_time: float, start: float = 0.0):
    """A Kaplan-Meier survival S(t) = P(T > t) (``time`` the event times, ``survival``, ``lower``, ``upper`` at
    them, :class:`KaplanMeier`'s arrays; ``last_time`` its largest observed time) as a right-continuous step
    function for ``drawstyle="steps-post"``: vertices

        t = [start, t_1, ..., t_k, t_end],   s = [S(start), S(t_1), ..., S(t_k), S(t_k)]

    (t_j the event times after ``start``, t_end the largest observed time, event or censoring: the curve
    stops where the estimate does) and the pointwise band at the same vertices, so that s[i] holds on
    [t[i], t[i+1]). S(start) = 1 unless events came at or before ``start``. No event: the flat line S = 1 up
    to the last censoring time. Returns (t, s, lower, upper), arrays of shape (k + 2,)."""
    time = np.asarray(time, dtype=np.float64)
    survival, lower, upper = (np.asarray(v, dtype=np.float64) for v in (survival, lower, upper))
    after = time > start
    end = max(float(last_time), float(time[-1]) if time.size else start, start)
    t = np.concatenate([[start], time[after], [end]])
    k = int(np.searchsorted(time, start, side="right"))  # events at or before start

    def steps(values):
        v = np.concatenate([[1.0 if k == 0 else float(values[k - 1])], values[after]])
        return np.concatenate([v, v[-1:]])

    return t, steps(survival), steps(lower), steps(upper)


def positive_steps(t, *ys):
    """A step curve (:func:`survival_steps`) cut for a log axis: at its first vertex with y <= 0 (the survival
    has fallen to 0) the last positive step is drawn on up to that time and the curve ends there."""
    s = ys[0]
    zero = np.flatnonzero(~(s > 0))
    if not zero.size:
        return (t, *ys)
    k = int(zero[0])
    if k == 0:
        return tuple(np.array([]) for _ in (t, *ys))
    return (t[: k + 1], *(np.concatenate([y[:k], y[k - 1:k]]) for y in ys))


def restricted_mean(km: KaplanMeier, tau: float) -> tuple[float, float]:
    """Restricted mean survival time up to ``tau`` (periods) and its standard error (Klein & Moeschberger,
    Survival Analysis, 2nd ed., Springer 2003, §4.5):

        RMST(tau) = int_0^tau S(t) dt = sum_{j=0}^{k} S(t_j) (min(t_{j+1}, tau) - t_j),
        Var = m / (m - 1) sum_{t_j <= tau} A_j^2 d_j / (n_j (n_j - d_j)),   A_j = int_{t_j}^tau S(t) dt,

    with t_0 = 0, S(t_0) = 1 and t_1 < ... < t_k the event times <= tau (a Greenwood-type variance; a term with
    n_j = d_j has A_j = 0, as S = 0 after it), and m = sum_{t_j <= tau} d_j the number of events up to tau.
    RMST(tau) is E[min(T, tau)]: the mean unclogging time that censoring allows, unbiased up to tau, where the
    plain mean of the unclogged replicas is biased low. For an exponential law of mean mu it is
    mu (1 - exp(-tau / mu)).

    The factor m / (m - 1) is the small-sample correction Klein & Moeschberger suggest (§4.5). Without censoring and
    with tau at or beyond the largest time (m = n), the Greenwood-type sum is the ddof = 0 variance of the times over n,
    and the factor makes it s^2 / n with the unbiased s^2 (ddof = 1), the textbook variance of a sample mean. Without it
    the 95 % intervals RMST +- 1.96 se undercovered at small n. Coverage measured over 20 000 samples per entry
    (whole-period exponential times of mean 40 periods, censored at 60 periods; docs/statistics.md has the table), at
    n = 12 / 30 / 100, before -> with it: tau = 60, 22 % censored: 0.914 / 0.936 / 0.947 -> 0.927 / 0.940 / 0.948; tau =
    30: 0.907 / 0.931 / 0.944 -> 0.933 / 0.939 / 0.946; with uniform(0, 90) censoring times as well (41 % censored),
    tau = 60: 0.882 / 0.932 / 0.941 -> 0.908 / 0.940 / 0.943, tau = 30: 0.907 / 0.928 / 0.947 -> 0.939 / 0.938 / 0.951.
    At n = 12 the intervals still cover 1-4 points short of 0.95.

    The standard error is NaN with fewer than :data:`RMST_MIN_EVENTS` events up to tau. ``tau`` beyond
    ``km.last_time`` while S > 0 there is an error: the curve is not estimated there, and an RMST would rest
    on extending it flat."""
    tau = float(tau)
    if not (math.isfinite(tau) and tau > 0.0):
        raise ValueError(f"tau = {tau}: must be finite and > 0")
    inside = km.time <= tau
    t, s = km.time[inside], km.survival[inside]
    s_end = float(s[-1]) if s.size else 1.0
    if math.isfinite(km.last_time) and tau > km.last_time and s_end > 0.0:
        raise ValueError(f"tau = {tau:g} beyond the last observed time {km.last_time:g} with S = {s_end:.3g} > 0 "
                         "there: the Kaplan-Meier curve is not estimated beyond it")
    starts = np.concatenate([[0.0], t])
    values = np.concatenate([[1.0], s])
    pieces = values * np.diff(np.concatenate([starts, [tau]]))  # S(t_j) over [t_j, min(t_{j+1}, tau))
    rmst = float(pieces.sum())
    d, n = km.events[inside].astype(np.float64), km.at_risk[inside].astype(np.float64)
    if d.sum() < RMST_MIN_EVENTS:
        return rmst, math.nan
    area_after = np.cumsum(pieces[::-1])[::-1][1:]  # A_j = int_{t_j}^tau S, j = 1 .. m
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(n > d, area_after**2 * d / (n * (n - d)), 0.0)
    m = float(d.sum())
    return rmst, float(math.sqrt(m / (m - 1.0) * terms.sum()))


def log_binned_pdf(times, *, bins_per_decade: int = 5, lo: float | None = None, hi: float | None = None):
    """Probability density p(t) on logarithmic bins: counts / (n * bin width), with n all the times given
    (so a censored tail simply has no mass). Returns (geometric bin centres, density, counts, edges); times
    <= 0 are left out."""
    t = _times(times)
    t = t[t > 0]
    lo = t.min() if lo is None else lo
    hi = t.max() if hi is None else hi
    decades = math.log10(hi / lo)
    nb = max(1, int(math.ceil(decades * bins_per_decade)))
    edges = lo * 10.0 ** (np.arange(nb + 1) * decades / nb)
    edges[-1] = hi * (1 + 1e-12)
    counts, _ = np.histogram(t, bins=edges)
    dens = counts / (t.size * np.diff(edges))
    return np.sqrt(edges[:-1] * edges[1:]), dens, counts, edges


def whole_period_log_edges(first: float, last: float, *, bins_per_decade: int = 5, period: float = 1.0):
    """Logarithmic bin edges (periods) for times measured in whole vibration periods: every edge at a whole
    number of periods plus one half, so that no whole-period time ever sits on an edge; every bin at least one
    period wide, so that none can fall between two whole-period times (log bins narrower than a period hold a
    whole-period time or none, a sawtooth of full and empty bins); otherwise the edges grow by
    10^(1/bins_per_decade), rounded to the half-period points h(x) = period (floor(x / period) + 1/2):

        e_0 = h(first - period) (0 if that is < 0),   e_{k+1} = max(h(r e_k), h(e_k + period)),

    until an edge exceeds ``last``. Returns the edges, shape (bins + 1,)."""
    if not (math.isfinite(first) and math.isfinite(last) and 0.0 <= first <= last):
        raise ValueError(f"first = {first}, last = {last}: need 0 <= first <= last, finite")
    if bins_per_decade < 1 or not period > 0.0:
        raise ValueError("bins_per_decade must be >= 1 and period > 0")

    def half(x):
        return period * (math.floor(x / period) + 0.5)

    r = 10.0 ** (1.0 / bins_per_decade)
    edges = [max(0.0, half(first - period))]
    while edges[-1] <= last:
        edges.append(max(half(r * edges[-1]), half(edges[-1] + period)))
    return np.array(edges)


@dataclasses.dataclass(frozen=True)
class KaplanMeierDensity:
    """The density of the unclogging time from the Kaplan-Meier increments, on bins (edges[k], edges[k+1]]
    (periods; S is right-continuous, and whole-period times never sit on the half-period edges): ``density``
    (1/periods), ``standard_error`` (1/periods), ``centres`` (geometric; the middle of a first bin that starts
    at 0), all of shape (bins,); ``edges`` (bins + 1,); ``mass`` = sum density x width = 1 - S(edges[-1]), 1
    only when nothing is left unclogged after the last event."""

    centres: np.ndarray
    density: np.ndarray
    standard_error: np.ndarray
    edges: np.ndarray
    mass: float


def kaplan_meier_density(km: KaplanMeier, *, bins_per_decade: int = 5, period: float = 1.0,
                         edges=None) -> KaplanMeierDensity:
    """Censoring-aware probability density of the unclogging time: the Kaplan-Meier probability of unclogging
    in each bin over its width,

        p_k = (S(a_k) - S(b_k)) / (b_k - a_k),

    on :func:`whole_period_log_edges` from the first to the last event (or on ``edges``, periods). Where the
    curve ends above 0 (the last observation censored), the last edge is cut to the first half-period point
    after the last observed time (and merged with the one before if that leaves a bin narrower than a period):
    S is not estimated beyond it, and a bin reaching past it would spread its mass over unobserved time. Without
    censoring it is the ordinary histogram density counts / (n width) (S(a) = #{t_i > a} / n); with it, the
    censored replicas carry their share of the mass to later bins instead of being dropped, and the total is
    1 - S(t_last), not 1. The standard error is from Greenwood's covariance of the Kaplan-Meier estimator,
    Cov(S(a), S(b)) = S(a) S(b) G(a) for a <= b (G the Greenwood sum; Kalbfleisch & Prentice, 2002, §1.4):

        Var(S(a) - S(b)) = se(a)^2 (1 - 2 S(b) / S(a)) + se(b)^2,

    which without censoring is the multinomial p (1 - p) / n of the bin's probability p. Needs an event."""
    if km.time.size == 0:
        raise ValueError("no event: a density needs at least one unclogged replica")
    if edges is None:
        edges = whole_period_log_edges(float(km.time[0]), float(km.time[-1]), bins_per_decade=bins_per_decade,
                                       period=period)
        end = period * (math.ceil(km.last_time / period - 0.5) + 0.5)  # first half-period point >= last_time
        if km.survival[-1] > 0.0 and math.isfinite(end) and edges[-1] > end:
            edges = np.append(edges[:-1], end)
            if edges.size > 2 and edges[-1] - edges[-2] < period:
                edges = np.delete(edges, -2)
    e = np.asarray(edges, dtype=np.float64)
    if e.ndim != 1 or e.size < 2 or (np.diff(e) <= 0).any():
        raise ValueError("edges: need at least 2, strictly increasing")
    k = np.searchsorted(km.time, e, side="right")
    s = np.concatenate([[1.0], km.survival])[k]
    se = np.concatenate([[0.0], km.standard_error])[k]
    sa, sb, ea, eb = s[:-1], s[1:], se[:-1], se[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        var = np.where(sa > 0, ea**2 * (1.0 - 2.0 * sb / sa) + eb**2, 0.0)
    width = np.diff(e)
    centres = np.where(e[:-1] > 0, np.sqrt(np.abs(e[:-1] * e[1:])), 0.5 * (e[:-1] + e[1:]))
    return KaplanMeierDensity(centres, (sa - sb) / width, np.sqrt(np.maximum(var, 0.0)) / width, e,
                              float(s[0] - s[-1]))


def _traj(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] < 1:
        raise ValueError(f"trajectory of shape {np.shape(x)}: expected (frames, dims)")
    return a


def ensemble_msd(trajectories) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ensemble MSD <phi^2(t)> = (1/N(t)) sum_i |phi_i(t) - phi_i(0)|^2 over the N(t) trajectories that have a
    frame t (paper SI, Eq. S1). Returns (t in frames, MSD, N(t))."""
    trajs = [_traj(x) for x in trajectories]
    n = max(len(x) for x in trajs)
    total = np.zeros(n)
    count = np.zeros(n, dtype=np.int64)
    for x in trajs:
        d = ((x - x[0]) ** 2).sum(axis=1)
        total[: len(x)] += d
        count[: len(x)] += 1
    return np.arange(n), total / count, count


def _check_lags(lags, frames):
    lags = np.asarray(lags, dtype=np.int64).ravel()
    if (lags < 1).any() or (lags >= frames).any():
        raise ValueError(f"lags must be in 1 .. {frames - 1} (frames - 1)")
    return lags


def tamsd_direct(x, lags, T: int | None = None) -> np.ndarray:
    """Time-averaged MSD of one trajectory over frames 0..T (T + 1 frames; default all):

        delta^2(Delta, T) = 1/(T - Delta + 1) sum_{t=0}^{T-Delta} |x(t + Delta) - x(t)|^2

    (the frame sum of the integral of Lubelski, Sokolov & Klafter, PRL 100, 250602, 2008). Direct O(T) per lag.
    """
    a = _traj(x)
    a = a[: (len(a) if T is None else T + 1)]
    lags = _check_lags(lags, len(a))
    return np.array([((a[k:] - a[:-k]) ** 2).sum(axis=1).mean() for k in lags])


def tamsd(x, lags, T: int | None = None) -> np.ndarray:
    """:func:`tamsd_direct` by FFT in O(T log T) for all lags at once (Kneller et al., J. Chem. Phys. 135,
    2011, 'nMoldyn'): sum_t |x(t+k) - x(t)|^2 = S_k - 2 A_k with A the autocorrelation by FFT and S_k the
    running sums of |x|^2 from both ends, of the series less its mean (a shift changes no TAMSD, and a large
    offset would otherwise cancel all accuracy away)."""
    a = _traj(x)
    a = a[: (len(a) if T is None else T + 1)]
    n = len(a)
    lags = _check_lags(lags, n)
    # S_k - 2 A_k cancels sum |x|^2 against itself: with a constant offset c it loses the digits of c^2
    # (angles near 180 deg moving by 1e-5 deg: every digit). The TAMSD is blind to a shift, so the mean of
    # each coordinate, which makes sum |x|^2 smallest, is taken out first.
    a = a - a.mean(axis=0)
    sq = (a * a).sum(axis=1)
    csum = np.concatenate([[0.0], np.cumsum(sq)])
    size = 1 << int(math.ceil(math.log2(2 * n)))
    f = np.fft.rfft(a, n=size, axis=0)
    acf = np.fft.irfft((f * f.conj()).real.sum(axis=1), n=size)[:n]
    k = lags
    m = n - k
    s = (csum[n] - csum[k]) + csum[m]  # sum_{t=k}^{n-1} |x_t|^2 + sum_{t=0}^{m-1} |x_t|^2
    return (s - 2.0 * acf[k]) / m


def tamsd_grid(x, lags, T_values) -> np.ndarray:
    """:func:`tamsd_direct` on a whole grid at once: (len(T_values), len(lags)), NaN where Delta > T. For each
    lag one cumulative sum of the squared increments gives every T in O(frames), so a grid of n_lags lags
    and any number of T costs O(n_lags * frames) per trajectory (the FFT of :func:`tamsd` costs
    O(frames log frames) per T)."""
    a = _traj(x)
    lags = np.asarray(lags, dtype=np.int64).ravel()
    Ts = np.asarray(T_values, dtype=np.int64).ravel()
    if (Ts >= len(a)).any() or (Ts < 1).any():
        raise ValueError(f"T_values must be in 1 .. {len(a) - 1} (frames - 1)")
    out = np.full((Ts.size, lags.size), np.nan)
    for j, k in enumerate(lags):
        if k < 1:
            raise ValueError("lags must be >= 1")
        if k > Ts.max():
            continue
        inc = ((a[k:] - a[:-k]) ** 2).sum(axis=1)
        csum = np.concatenate([[0.0], np.cumsum(inc)])
        ok = Ts >= k
        m = Ts[ok] - k + 1
        out[ok, j] = csum[m] / m
    return out


def ergodicity_breaking(delta2) -> tuple[np.ndarray, float]:
    """xi_i = delta_i^2 / <delta^2> over an ensemble (last axis) and EB = <xi^2> - <xi>^2 (He, Burov,
    Metzler & Barkai, PRL 101, 058101, 2008). Returns (xi, EB) with EB as an array if delta2 is 2D."""
    d = np.asarray(delta2, dtype=np.float64)
    xi = d / d.mean(axis=-1, keepdims=True)
    return xi, (xi * xi).mean(axis=-1) - xi.mean(axis=-1) ** 2


def ergodicity_breaking_brownian(delta: int, T: int, *, continuous: bool = False) -> float:
    """EB of the TAMSD of a discrete Gaussian random walk over frames 0..T at lag ``delta`` (exact: with
    M = T - delta + 1 terms, EB = 2 / (M^2 delta^2) sum_{s,t} max(0, delta - |s - t|)^2), or with
    ``continuous`` the Brownian-motion result EB = 4 Delta / (3 tau) - Delta^2 / (3 tau^2), tau = T - Delta,
    for Delta <= T / 2 (SPEC §5; Deng & Barkai, PRE 79, 011112, 2009 give its leading term)."""
    if continuous:
        tau = T - delta
        return 4.0 * delta / (3.0 * tau) - delta**2 / (3.0 * tau**2)
    m = T - delta + 1
    lag = np.arange(m)
    weight = np.where(lag == 0, m, 2 * (m - lag))  # pairs (s, t) with |s - t| = lag
    c = np.maximum(0, delta - lag).astype(np.float64)
    return float(2.0 * (weight * c * c).sum() / (m * m * delta * delta))


def _jump_times(T, alpha, rng, t0, cutoff) -> np.ndarray:
    """Renewal times up to T of Pareto waits w = t0 U^(-1/alpha) (truncated at ``cutoff`` if given)."""
    chunks, total = [], 0.0
    while total <= T:
        block = t0 * rng.random(64) ** (-1.0 / alpha)
        if cutoff is not None:
            block = np.minimum(block, cutoff)
        cum = total + np.cumsum(block)
        chunks.append(cum)
        total = cum[-1]
    times = np.concatenate(chunks)
    return times[times <= T]


def ctrw(walkers: int, T: int, alpha: float, rng: np.random.Generator, *, dims: int = 1, t0: float = 1.0,
         cutoff: float | None = None, jump: float = 1.0, bounds: float | None = None) -> np.ndarray:
    """Continuous-time random walks sampled at frames 0..T: (walkers, T + 1, dims) positions.

    Waiting times are Pareto, w = t0 U^(-1/alpha) (psi(w) ~ w^(-1-alpha), 0 < alpha < 1), optionally
    truncated at ``cutoff``; each jump moves one random dimension by +-``jump``. With ``bounds`` the walk
    reflects at +-bounds. The walk starts at 0 at t = 0 with a fresh waiting time (non-equilibrium start),
    as the arches do when the vibration starts.
    """
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha = {alpha}: must be in (0, 1)")
    if walkers < 1 or T < 1 or dims < 1:
        raise ValueError("walkers, T and dims must be >= 1")
    out = np.zeros((walkers, T + 1, dims))
    frames = np.arange(T + 1, dtype=np.float64)
    for w in range(walkers):
        jt = _jump_times(T, alpha, rng, t0, cutoff)
        k = jt.size
        steps = np.zeros((k, dims))
        steps[np.arange(k), rng.integers(0, dims, k)] = rng.choice([-jump, jump], k)
        if bounds is None:
            pos = np.cumsum(steps, axis=0)
        else:
            pos = np.zeros((k, dims))
            cur = np.zeros(dims)
            for j in range(k):
                cur = cur + steps[j]
                over = np.abs(cur) > bounds
                cur[over] = np.sign(cur[over]) * (2 * bounds - np.abs(cur[over]))
                pos[j] = cur
        idx = np.searchsorted(jt, frames, side="right")
        out[w] = np.vstack([np.zeros((1, dims)), pos])[idx]
    return out


def ctrw_events(walkers: int, T: float, alpha: float, rng: np.random.Generator, *, t0: float = 1.0,
                cutoff: float | None = None, jump: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """1D CTRWs up to time T as events: per walker (jump times, positions after each jump), Pareto waits
    w = t0 U^(-1/alpha) (optionally truncated at ``cutoff``), jumps +-``jump``; the walker is at 0 before its
    first jump. The same law as :func:`ctrw`."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha = {alpha}: must be in (0, 1)")
    out = []
    for _ in range(walkers):
        times = _jump_times(T, alpha, rng, t0, cutoff)
        out.append((times, np.cumsum(rng.choice([-jump, jump], times.size))))
    return out


def tamsd_piecewise(jump_times: np.ndarray, positions: np.ndarray, lags, T: int, *,
                    continuous: bool = False) -> np.ndarray:
    """Exact TAMSD of a path that is 0 before ``jump_times[0]`` and ``positions[k]`` from ``jump_times[k]`` on.

    Frames (default): :func:`tamsd_direct`'s definition over frames 0..T; the frame values change only at
    c_k = ceil(jump_times[k]), so the increment x(t + D) - x(t) is constant between consecutive points of
    {0, c_k, c_k - D}. ``continuous``: the integral 1/(T - D) int_0^{T-D} (x(t + D) - x(t))^2 dt of SPEC §5,
    with breakpoints {0, tau_k, tau_k - D}. O(jumps log jumps) per lag instead of O(T).
    """
    tau = np.asarray(jump_times, dtype=np.float64)
    c = tau if continuous else np.ceil(tau)
    vals = np.concatenate([[0.0], np.asarray(positions, dtype=np.float64)])

    out = []
    for lag in np.asarray(lags, dtype=np.float64).ravel():
        if not 1 <= lag <= T - 1:
            raise ValueError(f"lag = {lag}: must be in 1 .. T - 1 = {T - 1}")
        if not continuous and lag != math.floor(lag):
            raise ValueError(f"lag = {lag}: frame lags are whole frames (or pass continuous=True)")
        span = (T - lag) if continuous else (T - lag + 1)  # integral length, or number of frame pairs
        shifted = c - lag
        b = np.concatenate([[0.0], c, shifted])
        b = np.unique(b[(b >= 0) & (b < span)])
        widths = np.diff(np.concatenate([b, [span]]))
        # x(b + lag) counts the jumps with c_k <= b + lag, i.e. c_k - lag <= b, compared against the very
        # floats c - lag that the breakpoints were made of: (c_k - lag) + lag may round below c_k, and
        # searchsorted(c, b + lag) then read the value before the jump on a whole piece
        inc = vals[np.searchsorted(shifted, b, side="right")] - vals[np.searchsorted(c, b, side="right")]
        out.append(float((widths * inc * inc).sum() / span))
    return np.array(out)


@dataclasses.dataclass(frozen=True)
class TamsdEnsemble:
    """TAMSDs of an ensemble of arches on a grid of measurement times T and lags Delta (frames).

    ``delta2[k]`` (n_k, len(lags)) holds delta^2_i(Delta, T_k) of the n_k arches in the ensemble at T_k
    (``members[k]`` their indices), NaN where Delta >= ``max_lag_fraction`` T_k; ``mean`` (len(T), len(lags))
    is <delta^2(Delta, T)> (NaN where no arch or no valid lag); ``count`` n_k.
    """

    T: np.ndarray
    lags: np.ndarray
    delta2: list
    members: list
    mean: np.ndarray
    count: np.ndarray


def ensemble_tamsd(trajectories, lifetimes, T_values, lags, *, margin: int = 100,
                   max_lag_fraction: float = 0.5) -> TamsdEnsemble:
    """The paper's protocol (SI, "TAMSD: averaging protocol"): at each measurement time T the ensemble holds
    the arches whose lifetime (unclogging time, frames) is at least T + ``margin``, so that every T ends
    ``margin`` periods before the arch breaks; lags are restricted to Delta < max_lag_fraction T; the TAMSD of
    each arch over frames 0..T on the whole grid at once (:func:`tamsd_grid`); <delta^2> = (1/N(T)) sum_i
    delta_i^2."""
    trajs = [_traj(x) for x in trajectories]
    life = np.asarray(lifetimes, dtype=np.float64).ravel()
    if life.size != len(trajs):
        raise ValueError(f"lifetimes: {life.size} values for {len(trajs)} trajectories")
    Ts = np.asarray(T_values, dtype=np.int64).ravel()
    lags = np.asarray(lags, dtype=np.int64).ravel()
    d2, members, mean, count = [], [], np.full((Ts.size, lags.size), np.nan), np.zeros(Ts.size, dtype=np.int64)
    # every arch's whole (T, lag) grid once (tamsd_grid), then the ensembles per T pick their rows
    grids = {}
    for i, x in enumerate(trajs):
        usable = Ts[(life[i] >= Ts + margin) & (len(x) > Ts)]
        if usable.size:
            grids[i] = dict(zip(usable.tolist(), tamsd_grid(x, lags, usable)))
    for k, T in enumerate(Ts):
        idx = [i for i in grids if int(T) in grids[i]]
        ok = lags < max_lag_fraction * T
        rows = np.full((len(idx), lags.size), np.nan)
        for r, i in enumerate(idx):
            rows[r, ok] = grids[i][int(T)][ok]
        d2.append(rows)
        members.append(np.array(idx, dtype=np.int64))
        count[k] = len(idx)
        if idx:
            mean[k, ok] = rows[:, ok].mean(axis=0)
    return TamsdEnsemble(Ts, lags, d2, members, mean, count)


def eb_by_ratio(ens: TamsdEnsemble, ratio_edges) -> tuple[np.ndarray, np.ndarray, list]:
    """EB versus Delta/T: xi = delta^2 / <delta^2> at each (Delta, T) of the ensemble, pooled over all
    (Delta, T) whose ratio falls in each bin of ``ratio_edges`` (the paper's "averaged phi(xi)"), and
    EB = <xi^2> - <xi>^2 of the pooled xi. Returns (bin centres, EB, pooled xi per bin for phi(xi))."""
    edges = np.asarray(ratio_edges, dtype=np.float64)
    pooled = [[] for _ in range(edges.size - 1)]
    for k, T in enumerate(ens.T):
        rows = ens.delta2[k]
        if rows.shape[0] < 2:
            continue
        for j, lag in enumerate(ens.lags):
            col = rows[:, j]
            # xi = delta^2 / <delta^2> is undefined where no arch moved at this (Delta, T) (<delta^2> = 0)
            if np.isnan(col).any() or not col.mean() > 0.0:
                continue
            b = np.searchsorted(edges, lag / T, side="right") - 1
            if 0 <= b < len(pooled):
                pooled[b].append(col / col.mean())
    xi = [np.concatenate(p) if p else np.array([]) for p in pooled]
    eb = np.array([x.var() if x.size else np.nan for x in xi])
    return np.sqrt(edges[:-1] * edges[1:]), eb, xi


BOOTSTRAP_MIN_ITEMS = 2
"""Fewest items (arches) a bootstrap error is given for: a resample of one item is that item again, so the
spread over resamples would be 0 by construction, not an uncertainty."""

BOOTSTRAP_MIN_FINITE_FRACTION = 0.5
"""Fewest resamples, as a fraction of those drawn, whose statistic must be finite (at least 2 in any case, for
a standard deviation with ddof = 1). A resample's statistic is undefined when it lacks what the fit needs (e.g.
no arch alive long enough for two T); those that succeed are then not a random subset, and when most fail the
spread of the rest understates the uncertainty."""

BOOTSTRAP_ROUNDOFF = 1e-9
"""Spread of the resamples, relative to their largest value, below which it is round-off of equal resamples
(identical items give ~1e-16), not an uncertainty: such a spread is treated as 0."""


def bootstrap_se(stat, n_items: int, rng, resamples: int) -> float:
    """Bootstrap standard error of ``stat`` (a function of item indices) over ``resamples`` resamplings with
    replacement; NaN, never 0, where it measures nothing: fewer than BOOTSTRAP_MIN_ITEMS items, too few finite
    resamples (BOOTSTRAP_MIN_FINITE_FRACTION), or a spread of 0 up to round-off (BOOTSTRAP_ROUNDOFF: every
    resample gave the same value, from identical items, or one item carries the statistic)."""
    if n_items < BOOTSTRAP_MIN_ITEMS:
        return math.nan
    draws = np.array([stat(rng.integers(0, n_items, n_items)) for _ in range(resamples)], dtype=np.float64)
    finite = draws[np.isfinite(draws)]
    if finite.size < max(2, math.ceil(BOOTSTRAP_MIN_FINITE_FRACTION * resamples)):
        return math.nan
    spread = float(np.std(finite, ddof=1))
    return spread if spread > BOOTSTRAP_ROUNDOFF * np.abs(finite).max() else math.nan


def fit_alpha_tamsd(trajectories, lifetimes, T_values, lag: int, *, margin: int = 100, resamples: int = 200,
                    rng=None) -> tuple[float, float]:
    """alpha from <delta^2(Delta, T)> ~ Delta / T^(1 - alpha) at a fixed lag Delta << T: the least-squares
    slope s of log <delta^2> against log T gives alpha = 1 + s (Lubelski et al. 2008; He et al. 2008). The
    uncertainty is the standard deviation over ``resamples`` bootstrap resamplings of the arches (NaN where
    that measures nothing, see :func:`bootstrap_se`); alpha is NaN with fewer than two T of a positive mean."""
    trajs = list(trajectories)
    life = np.asarray(lifetimes, dtype=np.float64)
    rng = np.random.default_rng(0) if rng is None else rng

    def stat(sel):
        ens = ensemble_tamsd([trajs[i] for i in sel], life[sel], T_values, [lag], margin=margin)
        m = ens.mean[:, 0]
        ok = np.isfinite(m) & (m > 0)
        if ok.sum() < 2:
            return np.nan
        return 1.0 + np.polyfit(np.log(ens.T[ok]), np.log(m[ok]), 1)[0]

    return stat(np.arange(len(trajs))), bootstrap_se(stat, len(trajs), rng, resamples)


def fit_alpha_msd(trajectories, t_range, *, resamples: int = 200, rng=None) -> tuple[float, float]:
    """alpha from the ensemble MSD ~ t^alpha: least-squares slope of log <phi^2(t)> on log t over frames
    t_range[0] <= t <= t_range[1]; uncertainty by bootstrap over the arches (NaN where that measures nothing,
    see :func:`bootstrap_se`); alpha is NaN with fewer than two frames of a positive MSD in the range."""
    trajs = [_traj(x) for x in trajectories]
    rng = np.random.default_rng(0) if rng is None else rng
    lo, hi = int(t_range[0]), int(t_range[1])

    def stat(sel):
        t, msd, n = ensemble_msd([trajs[i] for i in sel])
        ok = (t >= max(lo, 1)) & (t <= hi) & np.isfinite(msd) & (msd > 0)
        if ok.sum() < 2:  # a slope needs two points (short or still arches): undefined, not an error
            return np.nan
        return np.polyfit(np.log(t[ok]), np.log(msd[ok]), 1)[0]

    return stat(np.arange(len(trajs))), bootstrap_se(stat, len(trajs), rng, resamples)


def eb_limit(alpha: float) -> float:
    """EB of a power-law CTRW in the limit Delta/T -> 0: 2 Gamma(1+a)^2 / Gamma(1+2a) - 1 (He et al. 2008)."""
    return 2.0 * math.gamma(1.0 + alpha) ** 2 / math.gamma(1.0 + 2.0 * alpha) - 1.0


def ctrw_eb(alpha: float, T: float, ratios, *, walkers: int = 4000, rng=None, t0: float = 1.0) -> np.ndarray:
    """The model beside the data: EB of the continuous-time TAMSD of 1D Pareto CTRWs (exponent ``alpha``,
    scale t0) at measurement time T and each Delta/T in ``ratios``, by simulation with :func:`ctrw_events`
    (its relative standard error is about 1.5-4.6 / sqrt(walkers), SPEC §5)."""
    rng = np.random.default_rng(0) if rng is None else rng
    walks = ctrw_events(walkers, T, alpha, rng, t0=t0)
    lags = np.maximum(1.0, np.round(np.asarray(ratios, dtype=np.float64) * T))
    d2 = np.array([tamsd_piecewise(t, x, lags, int(T), continuous=True) for t, x in walks])
    return ergodicity_breaking(d2.T)[1]


def xi_distribution(xi, bins=None) -> tuple[np.ndarray, np.ndarray]:
    """phi(xi): the normalised histogram (density) of xi = delta^2 / <delta^2>; default 60 bins on [0, 6].
    Returns (bin centres, density)."""
    x = np.asarray(xi, dtype=np.float64).ravel()
    edges = np.linspace(0.0, 6.0, 61) if bins is None else np.asarray(bins, dtype=np.float64)
    dens, edges = np.histogram(x, bins=edges, density=False)
    dens = dens / (x.size * np.diff(edges)) if x.size else dens.astype(float)
    return 0.5 * (edges[:-1] + edges[1:]), dens
