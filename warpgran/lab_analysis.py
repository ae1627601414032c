"""Statistics and figures of the unclogging-protocol lab: which wall waveform unclogs fastest, and at what cost.

A lab run vibrates every clogged state of a pool (``pool_state``, an integer id) under every one of several wall
waveforms (``waveform``, an index into the list of waveforms), until it unclogs or is right-censored. The data
are *paired*: the same states under every waveform, so waveforms are compared state by state (a stratified
log-rank test with the pool states as strata, and a sign test on which of a pair unclogged first), which takes
the spread between states (some arches are far stronger than others) out of the comparison.

Units: times in vibration periods (as the results give them), wall work in the simulation's energy unit
m1 g d1, accelerations in g, velocities in sqrt(g d1).

Every replica is an observation, right-censored unless it unclogged:

* unclogged (none of the flags below): an event at ``unclog_time``;
* ``censored`` (ran to its protocol's t_max without unclogging), ``failed`` (stopped by the numerical watch;
  followed up to its last sound look, ``healthy_until``, or without that column ``t_max``: OPTIONAL_COLUMNS) and
  ``running`` (still running when the run stopped; ``t_max`` the time it had run): censored there. The counts are
  disjoint, failed before running before censored (a row with two flags counts once, under the first); all three are
  censored alike in every estimate.

Per waveform (:func:`analyze_lab`): the Kaplan-Meier median unclogging time with its confidence interval (a median
not reached is a lower bound, never a number); the restricted mean RMST up to one horizon tau common to every
waveform (:func:`common_horizon`); the median wall work to unclog from the Kaplan-Meier estimate on the work
scale; the probability of unclogging within a budget of wall work (:func:`probability_within`). Then a ranking
of the waveforms by each of the three (a median not reached and a probability not estimated are bounds, ordered
against an estimate only where they pass it and marked undetermined where they do not), and for every pair of
waveforms a stratified log-rank test (:func:`stratified_logrank`) and a paired sign test
(:func:`paired_sign_test`), their p-values adjusted over the pairs by Holm's method (:func:`holm`). Figures: the
efficiency frontier (probability of unclogging against wall work) and the median time against the RMS and peak
acceleration of the waveforms.

Pure numpy: no function reads a file or modifies its inputs; :func:`analyze_lab` writes only into ``out_dir``,
and imports matplotlib (Agg) only to draw there.
"""

import dataclasses
import json
import math
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from . import stats
from .analyze import FigureFolder, json_ready  # analyze's conventions: null NaN
from .io import write_whole
from .errors import ConfigError

__all__ = [
    "DEFAULT_BUDGET_QUANTILES",
    "MEDIAN_BUDGET_QUANTILE",
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "WAVEFORM_KEYS",
    "LogRank",
    "SignTest",
    "WithinBudget",
    "analyze_lab",
    "binomial_two_sided_p",
    "common_horizon",
    "holm",
    "paired_sign_test",
    "probability_within",
    "stratified_logrank",
]

REQUIRED_COLUMNS = ("waveform", "pool_state", "unclog_time", "censored", "failed", "t_max", "wall_work",
                    "rms_acceleration", "peak_acceleration", "peak_velocity")
"""Columns of ``replicas`` that :func:`analyze_lab` needs, one value per replica: ``waveform`` (int, index into
the waveforms), ``pool_state`` (int), ``unclog_time`` (periods, NaN unless unclogged), ``censored`` and
``failed`` (bool), ``t_max`` (periods: the time a replica that did not unclog was followed), ``wall_work``
(m1 g d1, done by the walls on the grains up to the unclogging or censoring), ``rms_acceleration`` and
``peak_acceleration`` (g) and ``peak_velocity`` (sqrt(g d1)) of the wall motion up to then (NaN allowed)."""

OPTIONAL_COLUMNS = ("running", "healthy_until")
"""Columns of ``replicas`` that may be missing: ``running`` (bool; all False when missing) and ``healthy_until``
(periods, a results file's: a failed replica's last sound look, :func:`warpgran.io.observations`). With
``healthy_until`` a failed row is followed up to it (its ``t_max``, the planned limit in a results file, is not
read), and one where it is NaN (a file written before the column) is left out, counted in ``n_failed_left_out``;
without the column a failed row's ``t_max`` is the time it was followed."""

WAVEFORM_KEYS = ("name", "kind", "rms_acceleration", "peak_acceleration")
"""Keys every waveform dict needs: ``name`` (str, unique), ``kind`` (str: sine, trapezoid, pulse, ramp,
two_frequency, noise), the nominal ``rms_acceleration`` and ``peak_acceleration`` (g; NaN or None where the
waveform has none, e.g. a ramp). Other keys are ignored."""

DEFAULT_BUDGET_QUANTILES = (0.25, 0.5, 0.75)
"""Quantiles of the observed unclogging work, pooled over the waveforms, at which the probability of unclogging
within a budget is reported when no ``work_budgets`` are given."""

MEDIAN_BUDGET_QUANTILE = 0.5
"""The budget of the ranking by probability: the median of the observed unclogging work pooled over the
waveforms (the wall work of every unclogged replica; a choice of budget, not an estimate of anything)."""

FIGURE_DPI = 110
NOTE_WIDTH = 60
"""Characters per line of a note drawn in a figure's axes."""

LOWER_BOUND_ARROW = 1.6
"""Length of a lower-bound arrow on the log time axis: from the bound B up to LOWER_BOUND_ARROW x B."""

LEGEND_INSIDE_MAX = 5
"""Most legend entries drawn inside the axes; a longer legend goes beside them."""


# -- the estimators -----------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class LogRank:
    """A (stratified) two-sample log-rank test of arm a against arm b: ``observed_a``, ``expected_a`` (events of
    arm a and their expectation under H0, summed over strata), ``observed_b``, ``expected_b`` the same for arm b
    (O_a - E_a = -(O_b - E_b)), ``variance`` V of O_a - E_a under H0, ``statistic`` X^2 = (O_a - E_a)^2 / V and
    its two-sided ``p_value`` from chi2(1) (both NaN where V = 0: no event with both arms at risk), ``strata``
    the number of strata. O_a > E_a: arm a unclogs faster (a higher hazard) than b."""

    observed_a: float
    expected_a: float
    observed_b: float
    expected_b: float
    variance: float
    statistic: float
    p_value: float
    strata: int


def _chi2_1_sf(x: float) -> float:
    """P(X > x) for X ~ chi2(1): P(|Z| > sqrt(x)) = erfc(sqrt(x / 2)) for Z standard normal."""
    return math.erfc(math.sqrt(x / 2.0)) if math.isfinite(x) else math.nan


def stratified_logrank(times, events, group, strata=None) -> LogRank:
    """Stratified log-rank test (Mantel, Cancer Chemother. Rep. 50, 163, 1966; stratified: Collett, Modelling
    Survival Data in Medical Research, 3rd ed., CRC 2015, §2.8; Klein & Moeschberger, Survival Analysis, 2nd ed.,
    Springer 2003, §7.3 and §7.5) of arm a (``group`` True) against arm b (False): ``times`` (>= 0, periods or
    any scale), ``events`` True where the time is an unclogging (else right-censored there, at risk up to and
    including it), ``strata`` labels (ints; None: one stratum). Within stratum s, at each distinct event time
    t_j, with n_j at risk (time >= t_j) of whom n_aj in arm a, and d_j events of which d_aj in arm a:

        O_a - E_a = sum_s sum_j (d_aj - d_j n_aj / n_j),
        V = sum_s sum_j d_j (n_aj / n_j) (1 - n_aj / n_j) (n_j - d_j) / (n_j - 1)   (0 where n_j = 1),

    X^2 = (O_a - E_a)^2 / V ~ chi2(1) under H0 (the same hazard in both arms within every stratum; the
    hypergeometric variance with its correction for tied events). With one stratum this is the ordinary
    log-rank test (lifelines' ``logrank_test``).

    Matched pairs (one replica per arm per stratum) reduce it to counts: a pair contributes only if its earlier
    time is an unclogging with the other replica still at risk then (later, or censored at a time >= it); then
    n_j = 2, n_aj = 1, d_j = 1 and the pair adds +-1/2 to O_a - E_a and 1/4 to V (a tie of two unclogging times
    adds 0 to both, as n_j = d_j), so X^2 = (A - B)^2 / (A + B) with A (B) the pairs in which a (b) unclogged
    first: McNemar's form (Psychometrika 12, 153, 1947) of the sign test of :func:`paired_sign_test` on the same
    pairs."""
    t = np.asarray(times, dtype=np.float64).ravel()
    e = np.asarray(events, dtype=bool).ravel()
    g = np.asarray(group, dtype=bool).ravel()
    s = np.zeros(t.size, dtype=np.int64) if strata is None else np.asarray(strata).ravel()
    for name, a in (("events", e), ("group", g), ("strata", s)):
        if a.shape != t.shape:
            raise ConfigError(f"{name}: {a.size} values for {t.size} times")
    if not (np.isfinite(t).all() and (t >= 0).all()):
        raise ConfigError("times: every time must be finite and >= 0")
    if t.size == 0:
        return LogRank(0.0, 0.0, 0.0, 0.0, 0.0, math.nan, math.nan, 0)
    codes = np.unique(s, return_inverse=True)[1].ravel().astype(np.int64)
    ranks = np.unique(t, return_inverse=True)[1].ravel().astype(np.int64)
    width = int(ranks.max()) + 2
    key = codes * width + ranks  # (stratum, time) as one integer, ordered stratum first
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    in_a = np.concatenate([[0], np.cumsum(g[order])])  # arm-a rows among the first k in that order
    event_key, inverse, d = np.unique(key[e], return_inverse=True, return_counts=True)
    d_a = np.bincount(inverse.ravel(), weights=g[e].astype(np.float64), minlength=event_key.size)
    first = np.searchsorted(sorted_key, event_key, side="left")  # first row at risk at (s, t_j)
    end = np.searchsorted(sorted_key, (event_key // width + 1) * width, side="left")  # end of stratum s
    n = (end - first).astype(np.float64)
    n_a = (in_a[end] - in_a[first]).astype(np.float64)
    d = d.astype(np.float64)
    p_a = n_a / n
    expected_a = float(np.sum(d * p_a))
    with np.errstate(divide="ignore", invalid="ignore"):
        ties = np.where(n > 1, (n - d) / (n - 1), 0.0)
    variance = float(np.sum(d * p_a * (1.0 - p_a) * ties))
    observed_a = float(d_a.sum())
    observed_b, expected_b = float(d.sum()) - observed_a, float(d.sum()) - expected_a
    u = observed_a - expected_a
    statistic = u * u / variance if variance > 0 else math.nan
    return LogRank(observed_a, expected_a, observed_b, expected_b, variance, statistic, _chi2_1_sf(statistic),
                   int(codes.max()) + 1)


@dataclasses.dataclass(frozen=True)
class SignTest:
    """Paired sign test of which of a pair unclogged first: ``a_first`` and ``b_first`` the pairs whose order is
    determined under censoring, ``ties`` pairs that unclogged at the same time, ``undetermined`` pairs whose
    order censoring hides, ``p_value`` the exact two-sided binomial p of a_first among a_first + b_first (NaN
    when no pair is determined)."""

    a_first: int
    b_first: int
    ties: int
    undetermined: int
    p_value: float


def binomial_two_sided_p(k: int, n: int) -> float:
    """Exact two-sided p of k successes in n Bernoulli(1/2) trials (the sign test; Dixon & Mood, J. Am. Stat.
    Assoc. 41, 557, 1946): the probability of an outcome at most as likely as k, which for p = 1/2 is

        p = min(1, 2 sum_{i <= min(k, n - k)} C(n, i) / 2^n),

    computed in integers (exact up to the final rounding to a float); NaN for n = 0. scipy's
    ``binomtest(k, n).pvalue`` is the same number."""
    k, n = int(k), int(n)
    if not 0 <= k <= n:
        raise ConfigError(f"k = {k}, n = {n}: need 0 <= k <= n")
    if n == 0:
        return math.nan
    m = min(k, n - k)
    c, total = 1, 1
    for i in range(m):
        c = c * (n - i) // (i + 1)
        total += c
    return min(1.0, 2 * total / 2**n)


def paired_sign_test(time_a, event_a, time_b, event_b) -> SignTest:
    """Sign test on pairs (time_a[i], time_b[i]) of the same pool state under two waveforms, each time an
    unclogging where its ``event`` is True and a censoring otherwise. Arm a is first in pair i when

        event_a[i] and (time_a[i] < time_b[i] or (time_a[i] == time_b[i] and not event_b[i])),

    i.e. a unclogged while b was still clogged (b unclogged later or was censored at a time >= a's), and b first
    the same way round; two unclogging times equal are a tie; every other pair (the earlier time censored, so
    that nothing says which would have unclogged first) is undetermined. Under H0 (no waveform unclogs first
    more often) a_first ~ Binomial(a_first + b_first, 1/2), conditionally on the determined pairs: the p-value
    is :func:`binomial_two_sided_p`."""
    ta, tb = (np.asarray(x, dtype=np.float64).ravel() for x in (time_a, time_b))
    ea, eb = (np.asarray(x, dtype=bool).ravel() for x in (event_a, event_b))
    if not (ta.shape == tb.shape == ea.shape == eb.shape):
        raise ConfigError(f"paired_sign_test: {ta.size}, {ea.size}, {tb.size}, {eb.size} values; one per pair each")
    a_first = ea & ((ta < tb) | ((ta == tb) & ~eb))
    b_first = eb & ((tb < ta) | ((tb == ta) & ~ea))
    ties = ea & eb & (ta == tb)
    na, nb, nt = int(a_first.sum()), int(b_first.sum()), int(ties.sum())
    return SignTest(na, nb, nt, int(ta.size) - na - nb - nt, binomial_two_sided_p(na, na + nb))


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjustment of a family of p-values (Holm, Scand. J. Statist. 6, 65, 1979): with the m
    finite p-values sorted, p_(1) <= ... <= p_(m),

        p~_(i) = min(1, max_{j <= i} (m - j + 1) p_(j)),

    returned in the input's order; rejecting where p~ < alpha controls the family-wise error rate at alpha under
    any dependence. NaN entries (tests that could not be made) are not in the family (m counts the others) and
    stay NaN."""
    p = np.asarray(p_values, dtype=np.float64).ravel()
    ok = np.isfinite(p)
    if ((p[ok] < 0) | (p[ok] > 1)).any():
        raise ConfigError("p_values: every p-value must be in [0, 1] (or NaN)")
    out = np.full(p.size, np.nan)
    idx = np.flatnonzero(ok)
    order = idx[np.argsort(p[idx], kind="stable")]
    m = order.size
    out[order] = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    return out


@dataclasses.dataclass(frozen=True)
class WithinBudget:
    """Probability of unclogging within a budget of wall work, at each of ``budget`` (m1 g d1): ``probability``
    P(W_unclog <= budget), ``lower``/``upper`` its pointwise confidence interval, all NaN where the budget lies
    beyond the largest observed work while the survival is still above 0 there (not estimated); ``at_least``
    1 - S(largest observed work), a lower bound that holds there (P is nondecreasing in the budget), and equal to
    ``probability`` elsewhere. Arrays of shape (budgets,)."""

    budget: np.ndarray
    probability: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    at_least: np.ndarray


def probability_within(km: stats.KaplanMeier, budgets) -> WithinBudget:
    """P(unclogged within budget W) = 1 - S_W(W) from ``km``, the Kaplan-Meier estimate on the work scale (each
    replica's "time" its wall work at the unclogging, or so far where censored: a valid clock while the walls'
    cumulative work grows along a run, and censoring independent of the work still needed), with the interval

        [1 - upper(W), 1 - lower(W)]

    from its pointwise Greenwood band on the log(-log S) scale (Kalbfleisch & Prentice, The Statistical Analysis
    of Failure Time Data, 2nd ed., Wiley 2002, §1.4; ``km``'s confidence level). S is right-continuous, so work
    exactly W counts as within W; before the first event P = 0 with a degenerate interval [0, 0] (the band
    needs an event). Not estimated (NaN, with the bound ``at_least``) beyond the largest observed work unless
    S has fallen to 0 by then. Where S has fallen to 0 (no replica left at risk) P = 1 and its lower limit is
    undefined (NaN): Greenwood's band is 0 there only as a placeholder, and [1, 1] would claim certainty."""
    w = np.asarray(budgets, dtype=np.float64).ravel()
    k = np.searchsorted(km.time, w, side="right")
    s = np.concatenate([[1.0], km.survival])[k]
    lo = np.concatenate([[1.0], km.lower])[k]
    hi = np.concatenate([[1.0], km.upper])[k]
    s_end = float(km.survival[-1]) if km.survival.size else 1.0
    beyond = (w > km.last_time) & (s_end > 0.0)
    p = np.where(beyond, np.nan, 1.0 - s)
    return WithinBudget(w, p, np.where(beyond | (s <= 0.0), np.nan, 1.0 - hi), np.where(beyond, np.nan, 1.0 - lo),
                        np.where(beyond, 1.0 - s_end, p))


def common_horizon(kms: Sequence[stats.KaplanMeier]) -> tuple[float, str]:
    """The horizon tau (periods) of the restricted means, one for every waveform so that they compare: the
    largest time up to which every waveform's Kaplan-Meier curve is estimated,

        tau = min over waveforms w with S_w(t_w) > 0 of t_w,   t_w the largest observed time of w (event or
                                                               censoring),

    i.e. the smallest maximum follow-up, the largest time at which every waveform still has a replica at risk
    (the default window of Tian et al., Biometrics 76, 1157, 2020, and of R's survRM2). A waveform whose curve
    has fallen to 0 (its last replica unclogged) sets no limit: its S is known to be 0 from there on. Where
    every curve has fallen to 0, tau is the largest t_w, and every RMST is the whole mean. Returns (tau, how it
    was chosen); NaN with no curve."""
    kms = list(kms)
    if not kms:
        return math.nan, "no waveform with a replica"
    open_ends = [km.last_time for km in kms if not (km.survival.size and km.survival[-1] == 0.0)]
    if open_ends:
        return float(min(open_ends)), ("the smallest, over the waveforms whose Kaplan-Meier curve stays above 0, of "
                                       "the largest observed time: the largest time at which all of them still have "
                                       "a replica at risk")
    return float(max(km.last_time for km in kms)), ("the largest observed time: every waveform's Kaplan-Meier "
                                                    "curve falls to 0 (the RMST is the whole mean)")


# -- input --------------------------------------------------------------------------------------------------------

def _column(replicas: Mapping, name: str, n: int | None):
    a = np.asarray(replicas[name])
    if a.ndim != 1:
        raise ConfigError(f"replicas[{name!r}]: shape {a.shape}, need one value per replica (1-D)")
    if n is not None and a.size != n:
        raise ConfigError(f"replicas[{name!r}]: {a.size} rows, but replicas['waveform'] has {n}")
    return a


def _ints(a: np.ndarray, name: str) -> np.ndarray:
    if a.dtype == bool or not np.issubdtype(a.dtype, np.number):
        raise ConfigError(f"replicas[{name!r}]: dtype {a.dtype}, need integers")
    if not np.issubdtype(a.dtype, np.integer):
        bad = np.flatnonzero(~np.isfinite(a) | (a != np.round(a)))
        if bad.size:
            raise ConfigError(f"replicas[{name!r}]: row {bad[0]} is {float(a[bad[0]]):g}, need an integer")
    return a.astype(np.int64)


def _bools(a: np.ndarray, name: str) -> np.ndarray:
    if a.dtype == bool:
        return a
    if not np.issubdtype(a.dtype, np.number) or not np.isin(a, (0, 1)).all():
        raise ConfigError(f"replicas[{name!r}]: need booleans (True/False or 0/1), got dtype {a.dtype}")
    return a.astype(bool)


def _floats(a: np.ndarray, name: str) -> np.ndarray:
    if a.dtype == bool or not np.issubdtype(a.dtype, np.number):
        raise ConfigError(f"replicas[{name!r}]: dtype {a.dtype}, need numbers")
    return a.astype(np.float64)


def _level(v, where: str) -> float:
    if v is None:
        return math.nan
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: {v!r} is no number (NaN or None where the waveform has none)") from None
    if math.isfinite(x) and x <= 0:
        raise ConfigError(f"{where}: {x:g} g, must be > 0 (NaN or None where the waveform has none)")
    return x


def _validate_waveforms(waveforms) -> list[dict]:
    if isinstance(waveforms, (str, bytes, Mapping)) or not isinstance(waveforms, Sequence) or not waveforms:
        raise ConfigError("waveforms: need a non-empty list of dicts, one per waveform id")
    out, seen = [], {}
    for i, w in enumerate(waveforms):
        if not isinstance(w, Mapping):
            raise ConfigError(f"waveforms[{i}]: {type(w).__name__}, need a dict with keys {', '.join(WAVEFORM_KEYS)}")
        for key in WAVEFORM_KEYS:
            if key not in w:
                raise ConfigError(f"waveforms[{i}]: no {key!r} (need {', '.join(WAVEFORM_KEYS)})")
        name, kind = w["name"], w["kind"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"waveforms[{i}]['name']: {name!r}, need a non-empty string")
        if not isinstance(kind, str) or not kind:
            raise ConfigError(f"waveforms[{i}]['kind']: {kind!r}, need a non-empty string")
        if name in seen:
            raise ConfigError(f"waveforms[{i}]['name']: {name!r} is also waveforms[{seen[name]}]'s; names must differ")
        seen[name] = i
        out.append({"id": i, "name": name, "kind": kind,
                    "rms_acceleration": _level(w["rms_acceleration"], f"waveforms[{i}]['rms_acceleration']"),
                    "peak_acceleration": _level(w["peak_acceleration"], f"waveforms[{i}]['peak_acceleration']")})
    return out


def _validate(replicas, waveforms) -> tuple[dict, list[dict]]:
    """The columns as arrays of their types, checked (one-line ConfigError naming the column otherwise), and the
    waveforms as dicts with float levels."""
    wfs = _validate_waveforms(waveforms)
    if not isinstance(replicas, Mapping):
        raise ConfigError(f"replicas: {type(replicas).__name__}, need a dict of columns")
    missing = [c for c in REQUIRED_COLUMNS if c not in replicas]
    if missing:
        raise ConfigError(f"replicas: no column {', '.join(repr(c) for c in missing)} "
                          f"(need {', '.join(REQUIRED_COLUMNS)})")
    n = _column(replicas, "waveform", None).size
    if n == 0:
        raise ConfigError("replicas['waveform']: no rows; a lab needs at least one replica")
    raw = {c: _column(replicas, c, n) for c in REQUIRED_COLUMNS + OPTIONAL_COLUMNS if c in replicas}
    cols = {"waveform": _ints(raw["waveform"], "waveform"), "pool_state": _ints(raw["pool_state"], "pool_state")}
    for c in ("censored", "failed", "running"):
        cols[c] = _bools(raw[c], c) if c in raw else np.zeros(n, dtype=bool)
    for c in ("unclog_time", "t_max", "wall_work", "rms_acceleration", "peak_acceleration", "peak_velocity"):
        cols[c] = _floats(raw[c], c)
    cols["follow_up_unknown"] = np.zeros(n, dtype=bool)
    if "healthy_until" in raw:  # a failed row is followed to its last sound look (OPTIONAL_COLUMNS)
        healthy = _floats(raw["healthy_until"], "healthy_until")
        cols["follow_up_unknown"] = cols["failed"] & ~np.isfinite(healthy)
        cols["t_max"] = np.where(cols["failed"] & np.isfinite(healthy), healthy, cols["t_max"])

    wf = cols["waveform"]
    bad = np.flatnonzero((wf < 0) | (wf >= len(wfs)))
    if bad.size:
        raise ConfigError(f"replicas['waveform']: id {wf[bad[0]]} at row {bad[0]} outside the {len(wfs)} waveforms "
                          f"given (0 .. {len(wfs) - 1})")
    pairs = np.stack([cols["pool_state"], wf], axis=1)
    _, first, counts = np.unique(pairs, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        row = int(first[np.flatnonzero(counts > 1)[0]])
        again = np.flatnonzero((pairs == pairs[row]).all(axis=1))
        raise ConfigError(f"replicas['pool_state']: pool state {pairs[row, 0]} under waveform {pairs[row, 1]} "
                          f"({wfs[pairs[row, 1]]['name']!r}) counted twice (rows {again[0]} and {again[1]})")

    flagged = cols["censored"] | cols["failed"] | cols["running"]
    ut, tm, work = cols["unclog_time"], cols["t_max"], cols["wall_work"]
    bad = np.flatnonzero(~flagged & ~(np.isfinite(ut) & (ut >= 0)))
    if bad.size:
        raise ConfigError(f"replicas['unclog_time']: row {bad[0]} is {ut[bad[0]]:g} but the row is not censored, "
                          "failed nor running: an unclogged replica needs a finite time >= 0")
    bad = np.flatnonzero(flagged & ~np.isnan(ut))
    if bad.size:
        raise ConfigError(f"replicas['unclog_time']: row {bad[0]} is {ut[bad[0]]:g} but the row is flagged censored, "
                          "failed or running: a replica that did not unclog has NaN")
    bad = np.flatnonzero(flagged & ~cols["follow_up_unknown"] & ~(np.isfinite(tm) & (tm >= 0)))
    if bad.size:
        raise ConfigError(f"replicas['t_max']: row {bad[0]} is {tm[bad[0]]:g}: a replica that did not unclog "
                          "(censored, failed or running) needs the finite time >= 0 it was followed")
    bad = np.flatnonzero(~np.isfinite(work) & ~cols["failed"])
    if bad.size:
        raise ConfigError(f"replicas['wall_work']: row {bad[0]} is {work[bad[0]]:g}: the walls' work up to the "
                          "unclogging or censoring must be finite (non-finite only for a failed row)")
    # the net work can be below 0 (walls that took energy from the grains, an unclogging within a fraction of a
    # period): such a replica spent nothing, and counts at work 0 on the work scale (the clock must be >= 0)
    cols["wall_work"] = np.where(np.isfinite(work), np.maximum(work, 0.0), work)
    return cols, wfs


def _options(confidence, alpha, work_budgets):
    for name, v in (("confidence", confidence), ("alpha", alpha)):
        if not (isinstance(v, (int, float)) and 0.0 < float(v) < 1.0):
            raise ConfigError(f"{name} = {v!r}: must be in (0, 1)")
    if work_budgets is None:
        return None
    try:
        w = np.asarray(work_budgets, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ConfigError(f"work_budgets = {work_budgets!r}: need numbers (m1 g d1)") from None
    if w.size == 0 or not (np.isfinite(w) & (w > 0)).all():
        raise ConfigError(f"work_budgets = {work_budgets!r}: need one or more finite budgets > 0 (m1 g d1)")
    return w


# -- the analysis -------------------------------------------------------------------------------------------------

def _num(v) -> float:
    return float(v) if v is not None and math.isfinite(v) else math.nan


def _median_numbers(km: stats.KaplanMeier | None, prefix: str, unit: str, out: dict, notes: list) -> None:
    """The Kaplan-Meier median of ``km`` into ``out``: ``<prefix>`` (NaN where not reached), ``_reached``,
    ``_lower_bound`` (the largest observed value where not reached: S stays above 1/2 up to it, so the median
    lies beyond), ``_ci`` [lo, hi] (Brookmeyer-Crowley reading of the band, :meth:`KaplanMeier.median_ci`; NaN
    where a band never falls to 1/2, and an upper limit NaN, undefined, with a note, where the upper band would
    fall to 1/2 only at the time S falls to 0: no replica left at risk, Greenwood's variance undefined)."""
    if km is None:
        out.update({prefix: math.nan, f"{prefix}_reached": False, f"{prefix}_lower_bound": math.nan,
                    f"{prefix}_ci": [math.nan, math.nan]})
        return
    m = km.median()
    out[prefix] = _num(m)
    out[f"{prefix}_reached"] = bool(math.isfinite(m))
    out[f"{prefix}_lower_bound"] = math.nan if math.isfinite(m) else float(km.last_time)
    out[f"{prefix}_ci"] = [_num(v) for v in km.median_ci()]
    if km.median_ci_undefined()[1]:
        notes.append(f"{prefix} upper CI limit undefined: no replica left at risk after {unit} {km.last_time:.4g}, "
                     "where S falls to 0 before the upper band falls to 0.5 (Greenwood's variance is undefined "
                     "there): not a limit the data give")
    if not math.isfinite(m):
        notes.append(f"{prefix} not reached: S stays above 0.5 up to the largest observed {unit} {km.last_time:.4g} "
                     f"({km.n - km.n_censored} of {km.n} unclogged): > {km.last_time:.4g}, a lower bound")


def _waveform_numbers(wf: dict, rows: np.ndarray, cols: dict, unclogged: np.ndarray, observed: np.ndarray,
                      confidence: float):
    """Counts, measured levels and the Kaplan-Meier estimates (time, work) of one waveform's rows."""
    out = {"id": wf["id"], "name": wf["name"], "kind": wf["kind"],
           "nominal_rms_acceleration": wf["rms_acceleration"], "nominal_peak_acceleration": wf["peak_acceleration"]}
    f, r, c = cols["failed"][rows], cols["running"][rows], cols["censored"][rows]
    out.update(n=int(rows.size), n_unclogged=int(unclogged[rows].sum()), n_failed=int(f.sum()),
               n_running=int((r & ~f).sum()), n_censored=int((c & ~r & ~f).sum()))
    for key, col in (("measured_rms_acceleration_median", "rms_acceleration"),
                     ("measured_peak_acceleration_median", "peak_acceleration"),
                     ("measured_peak_velocity_median", "peak_velocity")):
        v = cols[col][rows]
        v = v[np.isfinite(v)]
        out[key] = float(np.median(v)) if v.size else math.nan
    notes = []
    km_t = km_w = None
    work = cols["wall_work"][rows]
    usable = np.isfinite(work)
    out["n_work_left_out"] = int((~usable).sum())
    if rows.size:
        km_t = stats.kaplan_meier(observed[rows], ~unclogged[rows], confidence=confidence)
        if usable.any():
            km_w = stats.kaplan_meier(work[usable], ~unclogged[rows][usable], confidence=confidence)
    else:
        notes.append("no replica under this waveform")
    if out["n_work_left_out"]:
        notes.append(f"{out['n_work_left_out']} failed replica(s) with no finite wall work left out of the work scale")
    out["largest_observed_time"] = float(km_t.last_time) if km_t is not None else math.nan
    out["largest_observed_work"] = float(km_w.last_time) if km_w is not None else math.nan
    _median_numbers(km_t, "median_time", "time", out, notes)
    _median_numbers(km_w, "median_work", "work", out, notes)
    out["notes"] = notes
    return out, km_t, km_w


def _rank(ids, value, key_first, reverse=False):
    """``ids`` sorted by ``value`` (ascending, or descending with ``reverse``; ties by id), those for which
    ``key_first`` is False after the others in the same order."""
    sign = -1.0 if reverse else 1.0
    return sorted(ids, key=lambda i: (not key_first(i), sign * value(i), i))


def _rank_bounded(ids, interval, tiebreak=lambda i: 0.0):
    """Rank ``ids`` by a score, higher better, that is estimated for some and only bounded for others.
    ``interval(i)`` = (lo, hi), the values the score of i can have: lo = hi for an estimate; (b, 1) for a
    probability known only to be at least b; (-inf, -L) for a median time not reached, scored as -median (the
    median lies beyond L). i is *determined* at least as good as j when

        lo_i >= hi_j   (whatever the unknown values are),

    and a pair for which neither is determined is *undetermined* (a bound that does not pass the other's
    estimate, or two bounds). Returns (order, undetermined, groups): ``order``, the ids sorted by lo descending
    (each at its worst case; ties by hi descending, then ``tiebreak`` ascending, then id), an order that agrees
    with every determined comparison (lo_i >= hi_j gives lo_i >= lo_j, and at equal lo either both are
    estimates of one value, a tie, or i has the larger hi); ``undetermined``, the pairs (a, b) with a before b
    in ``order`` and neither determined; ``groups``, the finest split of ``order`` into consecutive runs such
    that every member of a run is determined at least as good as every member of every later run and no two
    equal estimates are split (a run of more than one holds an undetermined pair or a tie; equal estimates are
    neighbours in ``order``: at equal lo a bound, with the larger hi, comes first)."""
    iv = {i: tuple(float(v) for v in interval(i)) for i in ids}
    order = sorted(ids, key=lambda i: (-iv[i][0], -iv[i][1], tiebreak(i), i))

    def ahead(a, b):
        return iv[a][0] >= iv[b][1]

    undetermined = [(a, b) for k, a in enumerate(order) for b in order[k + 1:] if not ahead(a, b)]
    def tie(a, b):  # one estimate: each is determined at least as good as the other
        return iv[a][0] == iv[a][1] == iv[b][0] == iv[b][1]

    groups, run = [], []
    for k, i in enumerate(order):
        run.append(i)
        if (all(ahead(a, b) for a in order[:k + 1] for b in order[k + 1:])
                and not (k + 1 < len(order) and tie(i, order[k + 1]))):
            groups.append(run)
            run = []
    return order, undetermined, groups


def _ties(order, interval):
    """The neighbours (a, b) of ``order`` whose scores are one estimate (``interval`` (lo, hi) with lo = hi and
    equal for both): each is determined at least as good as the other, and a summary writes ``a = b``, not
    ``a > b``."""
    iv = {i: tuple(float(v) for v in interval(i)) for i in order}
    return [(a, b) for a, b in zip(order, order[1:]) if iv[a][0] == iv[a][1] == iv[b][0] == iv[b][1]]


def _p_interval(p: float, at_least: float) -> tuple[float, float]:
    """The values a probability can have: (p, p) where estimated, (at_least, 1) where only bounded."""
    return (p, p) if math.isfinite(p) else (at_least, 1.0)


def _best_within(within: Mapping[int, WithinBudget], budgets: int):
    """The best waveform at each of ``budgets`` budgets, from ``within`` (waveform id -> :class:`WithinBudget`
    at those budgets): the highest P, a waveform whose P is not estimated there counting by its lower bound
    ``at_least`` (P is nondecreasing in the budget; :func:`_rank_bounded`, a bound equal to an estimate
    ahead of it). Returns (best id or None, its P or bound, whether that is a bound, the ids of the other
    waveforms whose bound lies below it: the best is undetermined against them, the ids of those with the
    same estimate: tied with it), one per budget. The value, max over waveforms of ``at_least``, is
    nondecreasing in the budget (each ``at_least`` is)."""
    ids, values, bounds = [], np.full(budgets, np.nan), np.zeros(budgets, dtype=bool)
    open_ids, tied_ids = [], []
    for k in range(budgets):
        cand = [i for i, wb in within.items() if math.isfinite(wb.at_least[k])]
        if not cand:
            ids.append(None)
            open_ids.append([])
            tied_ids.append([])
            continue

        def interval(i):
            return _p_interval(within[i].probability[k], within[i].at_least[k])

        order, open_pairs, _ = _rank_bounded(cand, interval)
        best = order[0]
        ids.append(best)
        values[k] = within[best].at_least[k]
        bounds[k] = not math.isfinite(within[best].probability[k])
        open_ids.append([b for a, b in open_pairs if a == best])
        lo, hi = interval(best)
        tied_ids.append([j for j in order[1:] if lo == hi and interval(j) == (lo, hi)])
    return ids, values, bounds, open_ids, tied_ids


def _pairs(cols, observed, unclogged, wfs, present, alpha):
    """Every pair (a, b), a < b, of the waveforms with replicas: the stratified log-rank test on the pool states
    that both ran, the sign test, and the Holm-adjusted p-values of both over the pairs."""
    state, wf = cols["pool_state"], cols["waveform"]
    out = []
    for i, a in enumerate(present):
        for b in present[i + 1:]:
            ra, rb = np.flatnonzero(wf == a), np.flatnonzero(wf == b)
            common, ia, ib = np.intersect1d(state[ra], state[rb], return_indices=True)
            ra, rb = ra[ia], rb[ib]
            lr = stratified_logrank(np.concatenate([observed[ra], observed[rb]]),
                                    np.concatenate([unclogged[ra], unclogged[rb]]),
                                    np.concatenate([np.ones(ra.size, bool), np.zeros(rb.size, bool)]),
                                    np.concatenate([common, common]))
            st = paired_sign_test(observed[ra], unclogged[ra], observed[rb], unclogged[rb])
            u = lr.observed_a - lr.expected_a
            out.append({"a": wfs[a]["name"], "b": wfs[b]["name"], "a_id": a, "b_id": b, "n_states": int(common.size),
                        "logrank_statistic": lr.statistic, "logrank_p": lr.p_value,
                        "logrank_observed_minus_expected_a": u, "logrank_variance": lr.variance,
                        "sign_a_first": st.a_first, "sign_b_first": st.b_first, "sign_ties": st.ties,
                        "sign_undetermined": st.undetermined, "sign_p": st.p_value,
                        "faster": wfs[a]["name"] if u > 0 else wfs[b]["name"] if u < 0 else None})
    for test in ("logrank", "sign"):
        adjusted = holm([p[f"{test}_p"] for p in out])
        for p, v in zip(out, adjusted):
            p[f"{test}_p_holm"] = float(v)
    for p in out:
        p["resolved"] = bool(p["logrank_p_holm"] < alpha)  # NaN < alpha is False: no test, not resolved
    return out


def analyze_lab(replicas: dict, waveforms: list, *, out_dir=None, work_budgets=None, confidence: float = 0.95,
                alpha: float = 0.05) -> dict:
    """The numbers, text report and (with ``out_dir``) figures and ``lab.json`` of a lab run.

    ``replicas``: dict of equal-length 1-D columns, one row per replica (:data:`REQUIRED_COLUMNS`,
    :data:`OPTIONAL_COLUMNS`; a replica is censored at ``t_max`` unless it unclogged, see the module's doc);
    ``waveforms``: list of dicts indexed by waveform id (:data:`WAVEFORM_KEYS`); ``work_budgets``: budgets of wall
    work (m1 g d1) at which P(unclogged within W) is reported (default: :data:`DEFAULT_BUDGET_QUANTILES` of the
    observed unclogging work pooled over the waveforms); ``confidence``: level of every interval; ``alpha``: the
    family-wise level at which a pair's difference counts as resolved. Bad input raises a one-line
    :class:`~warpgran.errors.ConfigError` naming the column or option.

    Per waveform (``waveforms``, a list by id): counts; the Kaplan-Meier median unclogging time with its
    interval (``median_time``, NaN where not reached, with ``median_time_lower_bound``, the largest observed
    time, beyond which it lies); RMST(tau) = int_0^tau S(t) dt with its Greenwood-type standard error
    (:func:`warpgran.stats.restricted_mean`) at the common tau of :func:`common_horizon` (``rmst_horizon``); the
    median wall work to unclog, read from the Kaplan-Meier estimate on the work scale (each replica's wall work
    at the unclogging, or so far where censored; failed rows without a finite work are left out, counted in
    ``n_work_left_out``); P(unclogged within W) at each budget and at the median budget
    (:func:`probability_within`); the medians of the measured wall-motion levels.

    ``ranking``: waveform names, fastest first, by the median time, by RMST (ascending), and by P(unclogged
    within the median budget) (descending). A median not reached and a P not estimated are bounds, and a bound is
    compared with an estimate only where it passes it (:func:`_rank_bounded`): a median not reached, beyond its
    bound L (the largest observed time), is slower than a reached median m where L >= m; a P known to be at
    least b is ahead of an estimate p where b >= p; every other pair with a bound (a bound that does not pass the
    other's estimate, or two bounds) is *undetermined*, listed in ``<key>_undetermined`` ([a, b] with a before
    b) and split into ``<key>_groups`` (consecutive runs, each determined ahead of every later one, equal
    estimates kept together); equal estimates are listed in ``<key>_ties`` (also ``rmst_ties``). The order
    itself places each bound at its worst case: a median not reached after every reached one (those sharing a
    bound in the order of their RMST), a P bound at its bound (after every estimate above it), so it agrees with
    every determined comparison. ``best_at_budget``: the waveform with the highest P at each budget, a P not
    estimated counting by its lower bound (``best_at_budget_p`` the value, ``best_at_budget_is_bound`` whether it
    is a bound, ``best_at_budget_undetermined`` the waveforms whose bound lies below it and so might be better,
    ``best_at_budget_tied`` those with the same estimate, as good as it);
    ``frontier`` the same at every vertex of the work-scale curves (``work``, ``p``, ``is_bound``, ``best``):
    the best-achievable curve, nondecreasing in W. ``pairs``: per pair of
    waveforms a < b, on the pool states that both ran, the stratified log-rank test (:func:`stratified_logrank`,
    strata = pool states) and the sign test (:func:`paired_sign_test`), their p-values Holm-adjusted over the
    pairs (:func:`holm`, each test its own family), ``resolved`` (Holm-adjusted log-rank p < alpha) and
    ``faster`` (the waveform with more unclogging events than expected, O - E > 0; reported whether resolved or
    not).

    Returns a dict (numbers NaN where there is none; lab.json writes them as null) with the keys ``waveforms``,
    ``n_replicas``, ``n_pool_states``, ``confidence``, ``alpha``, ``rmst_horizon``, ``rmst_horizon_method``,
    ``work_budgets``, ``work_budgets_method``, ``median_budget``, ``best_at_budget``, ``best_at_budget_p``,
    ``best_at_budget_is_bound``, ``best_at_budget_undetermined``, ``frontier``, ``ranking``, ``pairs``,
    ``methods``, ``figures``, ``figure_lower_bounds``, ``figure_notes`` and ``text``. With ``out_dir``:
    lab.json and lab.txt first, then the figures lab_frontier.png and lab_median_vs_acceleration.png, then
    lab.json again with the figures listed (a figure that fails cannot cost the numbers)."""
    budgets_given = _options(confidence, alpha, work_budgets)
    cols, wfs = _validate(replicas, waveforms)
    unknown = cols.pop("follow_up_unknown")  # failed rows of a file without their follow-up: no observation
    left_out = cols["waveform"][unknown]
    if unknown.all():
        raise ConfigError(f"replicas: every one of the {unknown.size} replicas failed in a file that does not say how "
                          "long they were followed (no replicas/healthy_until): nothing to analyse")
    cols = {k: v[~unknown] for k, v in cols.items()}
    confidence, alpha = float(confidence), float(alpha)
    unclogged = ~(cols["censored"] | cols["failed"] | cols["running"])
    observed = np.where(unclogged, cols["unclog_time"], cols["t_max"])

    per, kms_t, kms_w = [], [], []
    for wf in wfs:
        row, km_t, km_w = _waveform_numbers(wf, np.flatnonzero(cols["waveform"] == wf["id"]), cols, unclogged,
                                            observed, confidence)
        row["n_failed_left_out"] = int((left_out == wf["id"]).sum())
        if row["n_failed_left_out"]:
            row["notes"].append(f"{row['n_failed_left_out']} failed replica(s) left out: a file written before the "
                                "healthy_until column does not say how long they were followed")
        per.append(row)
        kms_t.append(km_t)
        kms_w.append(km_w)
    present = [w["id"] for w in wfs if kms_t[w["id"]] is not None]

    tau, tau_how = common_horizon([kms_t[i] for i in present])
    for i, row in enumerate(per):
        row["rmst"], row["rmst_se"] = math.nan, math.nan
        if kms_t[i] is not None and tau > 0:
            row["rmst"], row["rmst_se"] = stats.restricted_mean(kms_t[i], tau)
            if not math.isfinite(row["rmst_se"]):
                row["notes"].append(f"no RMST standard error: fewer than {stats.RMST_MIN_EVENTS} unclogging events "
                                    f"up to tau = {tau:.4g}")

    pooled = cols["wall_work"][unclogged]
    median_budget = float(np.quantile(pooled, MEDIAN_BUDGET_QUANTILE)) if pooled.size else math.nan
    if budgets_given is not None:
        budgets, budgets_how = budgets_given, "given"
    elif pooled.size:
        budgets = np.quantile(pooled, DEFAULT_BUDGET_QUANTILES)
        budgets_how = (f"quantiles {', '.join(f'{q:g}' for q in DEFAULT_BUDGET_QUANTILES)} of the wall work of the "
                       f"{pooled.size} unclogged replicas pooled over the waveforms")
    else:
        budgets, budgets_how = np.zeros(0), "none: no replica unclogged"
    within_budget = {}  # waveform id -> WithinBudget at the budgets
    for i, row in enumerate(per):
        for key, w in (("p_within_budget", budgets), ("p_within_median_budget", np.array([median_budget]))):
            if kms_w[i] is None or not np.isfinite(w).all():
                nan = np.full(w.size, np.nan)
                wb = WithinBudget(w, nan, nan, nan, nan)
            else:
                wb = probability_within(kms_w[i], w)
            p, ci, least = (wb.probability.tolist(), np.stack([wb.lower, wb.upper], axis=1).tolist(),
                            wb.at_least.tolist())
            if key == "p_within_budget" and i in present:
                within_budget[i] = wb
            if key == "p_within_median_budget":
                p, ci, least = p[0], ci[0], least[0]
            row[key], row[f"{key}_ci"], row[f"{key}_at_least"] = p, ci, least
    # the best at each budget, and the frontier (the best at every vertex of the curves): a waveform whose P is
    # not estimated there counts by its lower bound, so that the best-achievable curve is nondecreasing
    with_work = [i for i in present if kms_w[i] is not None]
    ids, best_p, best_is_bound, best_open, best_tied = _best_within(within_budget, budgets.size)
    best_at_budget = [per[i]["name"] if i is not None else None for i in ids]
    best_undetermined = [[per[j]["name"] for j in js] for js in best_open]
    best_tied = [[per[j]["name"] for j in js] for js in best_tied]
    grid = (np.unique(np.concatenate([np.concatenate([kms_w[i].time, [kms_w[i].last_time]]) for i in with_work]))
            if with_work else np.zeros(0))
    f_ids, f_p, f_bound, _, _ = _best_within({i: probability_within(kms_w[i], grid) for i in with_work}, grid.size)
    frontier = {"work": grid.tolist(), "p": f_p.tolist(), "is_bound": f_bound.tolist(),
                "best": [per[i]["name"] if i is not None else None for i in f_ids]}

    def name(ids):
        return [wfs[i]["name"] for i in ids]

    def pairs_of(ids):
        return [[wfs[a]["name"], wfs[b]["name"]] for a, b in ids]

    # by the median time, fastest first: a median not reached lies beyond its bound L (the largest observed
    # time), so it is determined slower than a reached median m only where L >= m; medians not reached after the
    # others (their worst case), those sharing a bound in the order of their RMST
    def median_interval(i):
        return ((-per[i]["median_time"],) * 2 if per[i]["median_time_reached"]
                else (-math.inf, -per[i]["median_time_lower_bound"]))

    by_median, median_open, median_groups = _rank_bounded(
        present, median_interval,
        lambda i: (math.inf if per[i]["median_time_reached"] or not math.isfinite(per[i]["rmst"])
                   else per[i]["rmst"]))
    with_rmst = [i for i in present if math.isfinite(per[i]["rmst"])]
    p_known = [i for i in present if math.isfinite(per[i]["p_within_median_budget"])]
    p_bound = [i for i in present if i not in p_known and math.isfinite(per[i]["p_within_median_budget_at_least"])]
    # by P(W <= W50), highest first: a lower bound b is determined ahead of an estimate p where b >= p, and
    # undetermined against a larger estimate (and against another bound); each placed at its worst case
    def p_interval(i):
        return _p_interval(per[i]["p_within_median_budget"], per[i]["p_within_median_budget_at_least"])

    by_p, p_open, p_groups = _rank_bounded(p_known + p_bound, p_interval)
    by_rmst = _rank(with_rmst, lambda i: per[i]["rmst"], lambda i: True)
    ranking = {
        "median_time": name(by_median),
        "median_time_lower_bounds": name([i for i in by_median if not per[i]["median_time_reached"]]),
        "median_time_undetermined": pairs_of(median_open),
        "median_time_groups": [name(g) for g in median_groups],
        "median_time_ties": pairs_of(_ties(by_median, median_interval)),
        "rmst": name(by_rmst),
        "rmst_ties": pairs_of(_ties(by_rmst, lambda i: (per[i]["rmst"],) * 2)),
        "p_within_median_budget": name(by_p),
        "p_within_median_budget_not_estimated": name(p_bound),
        "p_within_median_budget_undetermined": pairs_of(p_open),
        "p_within_median_budget_groups": [name(g) for g in p_groups],
        "p_within_median_budget_ties": pairs_of(_ties(by_p, p_interval)),
        "not_ranked": name([w["id"] for w in wfs if w["id"] not in present]),
    }
    pairs = _pairs(cols, observed, unclogged, wfs, present, alpha)

    result = {
        "waveforms": per,
        "n_replicas": int(unclogged.size),
        "n_pool_states": int(np.unique(cols["pool_state"]).size),
        "confidence": confidence,
        "alpha": alpha,
        "rmst_horizon": tau,
        "rmst_horizon_method": tau_how,
        "work_budgets": budgets.tolist(),
        "work_budgets_method": budgets_how,
        "median_budget": median_budget,
        "best_at_budget": best_at_budget,
        "best_at_budget_p": best_p.tolist(),
        "best_at_budget_is_bound": best_is_bound.tolist(),
        "best_at_budget_undetermined": best_undetermined,
        "best_at_budget_tied": best_tied,
        "frontier": frontier,
        "ranking": ranking,
        "pairs": pairs,
        "methods": {
            "censoring": ("censored and running replicas are right-censored at t_max (the time they ran), failed "
                          "ones at their last sound look (healthy_until; left out where a file lacks it)"),
            "median": "Kaplan-Meier median; not reached: a lower bound (the largest observed value), no number; "
                      f"{confidence:.0%} interval from the Greenwood log(-log) band (Brookmeyer-Crowley reading)",
            "rmst": "area under the Kaplan-Meier curve up to rmst_horizon, Greenwood-type standard error (Klein & "
                    "Moeschberger 2003, §4.5)",
            "work": "Kaplan-Meier on the wall-work scale (work at unclogging, or so far where censored); P(unclogged "
                    "within W) = 1 - S_W(W) with the log(-log) band",
            "ranking": "a bound is ordered against an estimate only where it passes it: a median not reached "
                       "(> L) after a reached median m where L >= m, a P >= b ahead of an estimate p where b >= p; "
                       "other pairs with a bound are undetermined (ranking.*_undetermined, *_groups); "
                       "best_at_budget and the frontier count a P not estimated by its lower bound",
            "pairs": "stratified log-rank (strata = pool states both waveforms ran; Collett 2015 §2.8), chi2(1); "
                     "sign test on the pairs whose order censoring leaves determined, exact binomial; Holm over the "
                     f"pairs, each test its own family; resolved: Holm-adjusted log-rank p < alpha = {alpha:g}",
        },
        "figures": [],
        "figure_lower_bounds": [],
        "figure_notes": {},
    }
    result["text"] = _text(result)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        doc = {k: v for k, v in result.items() if k != "text"}
        doc["figures_note"] = "not written yet: the numbers come first, the figures after them"
        write_whole(out / "lab.json", json.dumps(json_ready(doc), indent=1, allow_nan=False))
        write_whole(out / "lab.txt", result["text"])
        figures, lower_bounds, notes = _figures(out, result, kms_w, cols, unclogged, present)
        result.update(figures=figures, figure_lower_bounds=lower_bounds, figure_notes=notes)
        doc = {k: v for k, v in result.items() if k != "text"}
        write_whole(out / "lab.json", json.dumps(json_ready(doc), indent=1, allow_nan=False))
    return result


# -- output -------------------------------------------------------------------------------------------------------

def _fmt(v, spec: str = ".4g") -> str:
    """``v`` formatted, or "-" where there is no number (None, NaN, inf)."""
    return format(v, spec) if v is not None and math.isfinite(v) else "-"


def _median_text(row: dict, prefix: str) -> str:
    lo, hi = row[f"{prefix}_ci"]
    ci = f"[{_fmt(lo)},{_fmt(hi)}]"
    if row[f"{prefix}_reached"]:
        return f"{_fmt(row[prefix])} {ci}"
    bound = row[f"{prefix}_lower_bound"]
    return f">{_fmt(bound)} {ci}" if math.isfinite(bound) else "-"


def _text(result: dict) -> str:
    """The report: a line per waveform, the rankings, the table of pairs ("-" where there is no number; a median
    not reached as ">bound")."""
    tau, w50 = result["rmst_horizon"], result["median_budget"]
    level = f"{result['confidence']:.0%}"
    lines = [(f"lab: {len(result['waveforms'])} waveforms, {result['n_pool_states']} pool states, "
              f"{result['n_replicas']} replicas; RMST up to tau = {_fmt(tau)} periods; median budget "
              f"W50 = {_fmt(w50)} m1 g d1; intervals {level}"),
             (f"{'waveform':<16} {'kind':<13} {'n':>4} {'uncl':>4} {'cens':>4} {'fail':>4} {'run':>4} "
              f"{'median_t [CI]':>24} {'RMST±se':>16} {'median_W [CI]':>24} {'P(W<=W50) [CI]':>22}")]
    for row in result["waveforms"]:
        p, (plo, phi) = row["p_within_median_budget"], row["p_within_median_budget_ci"]
        least = row["p_within_median_budget_at_least"]
        p_text = (f"{_fmt(p, '.3f')} [{_fmt(plo, '.3f')},{_fmt(phi, '.3f')}]" if math.isfinite(p)
                  else f">={_fmt(least, '.3f')}" if math.isfinite(least) else "-")
        rmst = f"{_fmt(row['rmst'])}±{_fmt(row['rmst_se'], '.2g')}" if math.isfinite(row["rmst"]) else "-"
        lines.append(f"{row['name']:<16} {row['kind']:<13} {row['n']:>4} {row['n_unclogged']:>4} "
                     f"{row['n_censored']:>4} {row['n_failed']:>4} {row['n_running']:>4} "
                     f"{_median_text(row, 'median_time'):>24} {rmst:>16} {_median_text(row, 'median_work'):>24} "
                     f"{p_text:>22}")
    r = result["ranking"]
    bounds, not_estimated = set(r["median_time_lower_bounds"]), set(r["p_within_median_budget_not_estimated"])

    def chain(names, sep, open_pairs, bounded, mark, tied=()):
        """The ranking, ``sep`` between neighbours whose order is determined, " = " between equal estimates
        (``tied``) and " ? " where the order is undetermined."""
        if not names:
            return "-"
        undetermined, tied = {tuple(p) for p in open_pairs}, {tuple(p) for p in tied}
        out = names[0] + (mark if names[0] in bounded else "")
        for a, b in zip(names, names[1:]):
            between = " ? " if (a, b) in undetermined else " = " if (a, b) in tied else sep
            out += between + b + (mark if b in bounded else "")
        return out

    def undetermined(open_pairs):
        return ("      order undetermined (a bound that does not pass the other's value, or two bounds): "
                + ", ".join(f"{a} ? {b}" for a, b in open_pairs)) if open_pairs else None

    lines += ["", "ranking (fastest first; ' = ': equal estimates; ' ? ': order undetermined):",
              "  by median time:      " + chain(r["median_time"], " < ", r["median_time_undetermined"], bounds,
                                                " (>bound)", r["median_time_ties"]),
              undetermined(r["median_time_undetermined"]),
              "  by RMST:             " + chain(r["rmst"], " < ", (), (), "", r["rmst_ties"]),
              f"  by P(W<={_fmt(w50)}): " + chain(r["p_within_median_budget"], " > ",
                                                 r["p_within_median_budget_undetermined"], not_estimated,
                                                 " (>=bound)", r["p_within_median_budget_ties"]),
              undetermined(r["p_within_median_budget_undetermined"])]
    lines = [line for line in lines if line is not None]
    best = [f"W = {_fmt(w)}: " + (" = ".join([b, *t]) + f" (P {'>=' if bound else '='} {_fmt(p, '.3f')}"
                                  + (f"; undetermined against {', '.join(u)}" if u else "") + ")" if b else "-")
            for w, b, p, bound, u, t in zip(result["work_budgets"], result["best_at_budget"],
                                            result["best_at_budget_p"], result["best_at_budget_is_bound"],
                                            result["best_at_budget_undetermined"], result["best_at_budget_tied"])]
    if best:
        lines.append("  best within a budget: " + "; ".join(best))
    if r["not_ranked"]:
        lines.append("  not ranked (no replica): " + ", ".join(r["not_ranked"]))
    lines += ["", (f"pairs: stratified log-rank on the pool states both ran, sign test on who unclogged first; "
                   f"Holm over the pairs; resolved: Holm log-rank p < {result['alpha']:g}"),
              (f"{'a':<16} {'b':<16} {'states':>6} {'a1st':>4} {'b1st':>4} {'tie':>4} {'chi2':>7} {'p':>9} "
               f"{'p_holm':>9} {'sign_p':>9} {'sign_holm':>9} {'resolved':>8}  faster(est.)")]
    for p in result["pairs"]:
        lines.append(f"{p['a']:<16} {p['b']:<16} {p['n_states']:>6} {p['sign_a_first']:>4} {p['sign_b_first']:>4} "
                     f"{p['sign_ties']:>4} {_fmt(p['logrank_statistic'], '.3g'):>7} {_fmt(p['logrank_p'], '.3g'):>9} "
                     f"{_fmt(p['logrank_p_holm'], '.3g'):>9} {_fmt(p['sign_p'], '.3g'):>9} "
                     f"{_fmt(p['sign_p_holm'], '.3g'):>9} {'yes' if p['resolved'] else 'no':>8}  {p['faster'] or '-'}")
    if not result["pairs"]:
        lines.append("(no pair: fewer than two waveforms with replicas)")
    return "\n".join(lines) + "\n"


def _steps(km: stats.KaplanMeier, start: float):
    """1 - S of ``km`` as a right-continuous step curve from ``start`` to the largest observed value, the
    vertices that ``drawstyle="steps-post"`` draws (value i holds on [x_i, x_{i+1})), with the band as
    1 - upper, 1 - lower at the same vertices; NaN (no band drawn) where S has fallen to 0, where Greenwood's
    band is undefined (:class:`~warpgran.stats.KaplanMeier` stores 0 there as a placeholder, which drawn would be
    a band [1, 1]: certainty resting on the last replicas at risk)."""
    after = km.time > start
    x = np.concatenate([[start], km.time[after], [max(km.last_time, start)]])
    k = int(np.searchsorted(km.time, start, side="right"))

    def curve(values):
        v = np.concatenate([[1.0 if k == 0 else float(values[k - 1])], values[after]])
        return 1.0 - np.concatenate([v, v[-1:]])

    p = curve(km.survival)
    undefined = p >= 1.0
    lo, hi = curve(km.upper), curve(km.lower)
    lo[undefined], hi[undefined] = np.nan, np.nan
    return x, p, lo, hi


def _finish(ax, drawn: bool, said: list, notes=(), *, xlog=False, ylog=False, **labels):
    """Labels, scales (log only where something positive was drawn), the legend, and the notes written into
    the axes (kept in ``said``)."""
    ax.set(**labels)
    if drawn:
        ax.set(xscale="log" if xlog else "linear", yscale="log" if ylog else "linear")
        entries = len(ax.get_legend_handles_labels()[1])
        if 0 < entries <= LEGEND_INSIDE_MAX:
            ax.legend(fontsize=7, loc="best")
        elif entries:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    text = [n for n in notes if n]
    if text:
        said.extend(text)
        ax.text(0.5, 0.04 if drawn else 0.5, "\n".join(textwrap.fill(n, NOTE_WIDTH) for n in text), ha="center",
                va="bottom" if drawn else "center", transform=ax.transAxes, fontsize=7,
                bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0})


def _figures(out: Path, result: dict, kms_w, cols, unclogged, present):
    """lab_frontier.png and lab_median_vs_acceleration.png into ``out``; returns (names written, names of the
    waveforms drawn with a lower-bound marker, {figure: notes drawn in it})."""
    folder = FigureFolder(out, dpi=FIGURE_DPI)
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    written, notes_by_fig, lower_bounds = folder.written, folder.notes, []
    per = result["waveforms"]
    colors = plt.get_cmap("tab10")

    def figure(name, ncols=1, size=(6.5, 4.5)):
        return folder(name, ncols, size)

    with figure("lab_frontier.png", size=(10.0, 5.0)) as (ax, said):
        work = cols["wall_work"]
        positive = work[np.isfinite(work) & (work > 0)]
        start = 0.5 * float(positive.min()) if positive.size else 1.0
        drawn, why, grid = False, [], []
        for i in present:
            km = kms_w[i]
            if km is None:
                why.append(f"{per[i]['name']}: no replica with a finite wall work")
                continue
            x, p, lo, hi = _steps(km, start)
            undefined_band = "no band where a curve reaches 1 (no replica left at risk: the band is undefined)"
            if np.isnan(lo).any() and undefined_band not in why:
                why.append(undefined_band)
            color = colors(i % 10)
            ax.plot(x, p, drawstyle="steps-post", lw=1.3, color=color,
                    label=f"{per[i]['name']} ({per[i]['kind']}): N = {km.n}, {km.n_censored} censored")
            ax.fill_between(x, lo, hi, step="post", color=color, alpha=0.15, lw=0)
            rows = np.flatnonzero((cols["waveform"] == i) & ~unclogged & np.isfinite(work))
            wc = work[rows]
            wc = wc[wc > start]
            if wc.size:
                ax.plot(wc, 1.0 - km(wc), "+", color=color, ms=7, mew=1.0)
            grid.append(x)
            drawn = True
        if drawn:
            # the frontier: at each budget the best P of any waveform, where a curve has ended (censored, above
            # 0) counting by its lower bound 1 - S(largest observed work) (P is nondecreasing in W), so that the
            # frontier, a best-achievable curve, is nondecreasing; where the best is only a bound it is dashed
            xs = np.unique(np.concatenate(grid))
            cand = [i for i in present if kms_w[i] is not None]
            within = {i: probability_within(kms_w[i], xs) for i in cand}
            _, best, best_bound, _, _ = _best_within(within, xs.size)
            bound_label = "beyond a curve's largest observed work: P >= its last value (a bound)"
            for i in cand:
                wb = within[i]
                beyond = np.flatnonzero(np.isnan(wb.probability))
                if beyond.size:  # the bound that holds beyond the curve's end, dotted
                    ax.hlines(wb.at_least[beyond[0]], kms_w[i].last_time, xs[-1], colors=[colors(i % 10)], lw=1.0,
                              linestyles=":", label=bound_label)
                    bound_label = None
            ok = np.isfinite(best)
            ax.plot(xs[ok], best[ok], drawstyle="steps-post", color="0.3", lw=4, alpha=0.25, zorder=0,
                    label="frontier: best waveform at each W")
            k = np.flatnonzero(best_bound[:-1])
            if k.size:  # where the best is only a bound: dashed over the band
                ax.hlines(best[k], xs[k], xs[k + 1], colors="0.2", lw=1.5, linestyles="--", zorder=1,
                          label="frontier resting on a lower bound (P >= it)")
            if best_bound.any():
                why.append("dashed: the frontier rests on a lower bound there (the best waveform's curve ended, "
                           "censored, above 0 at a smaller work)")
            if math.isfinite(result["median_budget"]) and result["median_budget"] > 0:
                ax.axvline(result["median_budget"], color="0.5", ls=":", lw=1,
                           label=f"median budget W50 = {result['median_budget']:.3g}")
            ax.plot([], [], "k+", ls="none", label="censored (at the wall work so far)")
            ax.set_ylim(-0.02, 1.02)
        else:
            why.append("no replica with a finite wall work")
        _finish(ax, drawn, said, why, xlog=True, xlabel="wall work W (m1 g d1)",
                ylabel="P(unclogged within W) = 1 - S_W(W)",
                title=f"efficiency frontier: Kaplan-Meier on the work scale, {result['confidence']:.0%} band")

    with figure("lab_median_vs_acceleration.png", ncols=2, size=(11.0, 4.6)) as (axes, said):
        handles = {}
        for ax, level in zip(axes, ("rms", "peak")):
            drawn, why, ys = False, [], []
            seen: list = []  # x of the points drawn so far: a waveform at the same level is drawn beside them
            for i in present:
                row = per[i]
                x, measured = row[f"nominal_{level}_acceleration"], False
                if not math.isfinite(x):
                    x, measured = row[f"measured_{level}_acceleration_median"], True
                if not math.isfinite(x):
                    why.append(f"{row['name']}: no {level} acceleration (nominal or measured)")
                    continue
                same = sum(1 for v in seen if abs(v - x) <= 2e-3 * abs(x))
                seen.append(x)
                x = x * (1.0 + 4e-3 * same)  # coincident levels (matched waveforms) side by side, 0.4 % apart
                color = colors(i % 10)
                face = "none" if measured else color
                lo, hi = row["median_time_ci"]
                if row["median_time_reached"]:
                    y = row["median_time"]
                    below = y - lo if math.isfinite(lo) else 0.0
                    if math.isfinite(hi):
                        ax.errorbar([x], [y], yerr=[[below], [hi - y]], fmt="o", color=color, mfc=face, ms=6,
                                    capsize=3)
                    else:  # upper limit not reached or undefined: the bar runs up to the largest observed
                        # time, open-ended
                        top = row["largest_observed_time"]
                        ax.errorbar([x], [y], yerr=[[below], [0.0]], fmt="o", color=color, mfc=face, ms=6, capsize=3)
                        ax.errorbar([x], [y], yerr=[[0.0], [max(top - y, (LOWER_BOUND_ARROW - 1) * y)]], lolims=True,
                                    fmt="none", ecolor=color, capsize=3)
                        handles.setdefault("upper", Line2D([], [], color="0.3", marker="^", ls="-",
                                                           label="upper CI limit not reached or undefined"))
                    ys.append(y)
                else:
                    y = row["median_time_lower_bound"]
                    if not (math.isfinite(y) and y > 0):
                        why.append(f"{row['name']}: median not reached and no positive bound to draw")
                        continue
                    ax.plot([x], [y], "_", color=color, ms=12, mew=2)
                    if measured:
                        ax.plot([x], [y], "o", color=color, mfc="none", ms=6)
                    ax.errorbar([x], [y], yerr=[[0.0], [(LOWER_BOUND_ARROW - 1) * y]], lolims=True, fmt="none",
                                ecolor=color, elinewidth=1.5, capsize=4)
                    if math.isfinite(lo) and lo < y:
                        ax.errorbar([x], [y], yerr=[[y - lo], [0.0]], fmt="none", ecolor=color, capsize=3)
                    handles.setdefault("bound", Line2D([], [], color="0.3", marker="^", ls="-",
                                                       label="median not reached: lower bound (arrow up)"))
                    if row["name"] not in lower_bounds:
                        lower_bounds.append(row["name"])
                    ys.extend([y, LOWER_BOUND_ARROW * y])
                if measured:
                    handles.setdefault("measured", Line2D([], [], color="0.3", marker="o", mfc="none", ls="none",
                                                          label="open: measured level (no nominal)"))
                handles.setdefault(f"w{i}", Line2D([], [], color=color, marker="o", ls="none",
                                                   label=f"{row['name']} ({row['kind']})"))
                drawn = True
            positive = all(v > 0 for v in ys)
            ax.margins(y=0.08)  # room above the arrow heads
            if not drawn:
                why.append("no waveform to draw")
            _finish(ax, drawn, said, why, ylog=drawn and positive,
                    xlabel=f"{level.upper() if level == 'rms' else 'peak'} acceleration of the wall (g)",
                    ylabel="Kaplan-Meier median unclogging time (periods)",
                    title=f"median against {level} acceleration, {result['confidence']:.0%} CI")
            if ax.get_legend() is not None:
                ax.get_legend().remove()
        if handles:
            order = [h for k, h in handles.items() if k.startswith("w")] + [h for k, h in handles.items()
                                                                           if not k.startswith("w")]
            axes[1].legend(handles=order, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                           borderaxespad=0.0)
    return written, lower_bounds, notes_by_fig

