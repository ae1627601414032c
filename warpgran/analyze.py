"""The paper's figures and numbers from a results file (``warpgran analyze RESULTS.h5 --out DIR``).

Per (Gamma, L) group of replicas: the Kaplan-Meier survival of the unclogging time with its band and the
censoring times marked (the paper's CCDF, Fig. 1b, with right-censoring handled), its median with a confidence
interval and its restricted mean up to tau with a standard error (the plain mean of the unclogged replicas,
biased low under censoring, is kept under the name ``mean_unclogged``), and the Kaplan-Meier density on log
bins at least one period wide (Fig. 5); per L the arch sizes N_phi of the clogged states (SI Fig. 4c); per
group and arch size N_phi with angle series: TAMSDs of single arches with their ensemble mean (Fig. 3a-d),
<delta^2> against T at fixed Delta (Fig. 3e-f) with the ensemble sizes N(T), phi(xi) and EB against Delta/T
beside the finite-T CTRW and the Delta/T -> 0 limit (Fig. 4), the ensemble MSD with alpha fitted over the
paper's T = 1500-50000 periods (SI Fig. 2). ``summary.json`` and ``summary.txt`` hold the numbers SPEC §6
lists. matplotlib is imported lazily (Agg backend: no display needed).

The last frame of an unclogged replica's angle series is the frame in which the collapse was detected: a
grain is already below the outlet, so it is no shape of the arch, and it is left out of every angle analysis
(frames at or after the unclogging time are dropped; a censored replica's series ends with the arch still
standing and is kept whole).

The numbers are written before the figures, so that a figure can never cost them. A small or odd ensemble
(few arches, short series, everything censored, ...) never stops the analysis: a number that cannot be
estimated is null in summary.json with its reason in the sibling key ``<key>_note``, an error estimate is
null rather than 0 where it would measure nothing, and a figure that has too little to draw says so in its
axes (the notes drawn are listed in summary.json's ``figure_notes``).
"""

import contextlib
import json
import math
import textwrap
import time
from pathlib import Path

import numpy as np

from . import stats
from .io import observations, read_ensemble, write_whole

__all__ = ["analyze", "summarize", "ccdf_curve", "arch_size_histogram"]

EB_RATIOS = (0.1, 0.4)
"""Delta/T range of the reported EB, ``eb_0.1_0.4``: the paper's plateau (main text and SI: "EB is roughly
constant in the range Delta/T = 0.1-0.4"). The reported value is the mean of the EB of the bins of
:data:`EB_RATIO_EDGES` that tile exactly [0.1, 0.4) (bins are half-open, as :func:`warpgran.stats.eb_by_ratio`
pools them)."""

EB_RATIO_EDGES = np.concatenate([np.geomspace(1e-3, EB_RATIOS[0], 11)[:-1], np.geomspace(*EB_RATIOS, 4), [0.5]])
"""Bins of Delta/T in which xi is pooled for EB and phi(xi): log-spaced by 10^0.2 below 0.1 and by 4^(1/3)
(nearly the same) from 0.1 to 0.4, so that both ends of :data:`EB_RATIOS` are edges (the bins of
geomspace(1e-3, 0.5, 13) used before ran from 0.106 to 0.5 for the "0.1-0.4" EB); lags stop below T/2, hence
the last edge."""

MSD_RANGE = (1500, 50000)
"""Frames t (periods) over which alpha_msd is fitted to <phi^2(t)> ~ t^alpha: the paper's T = 1500-50000 (SI,
Fig. 2). Series that end earlier are fitted up to their end, or, where that leaves too few frames, over what
there is (from a tenth of the first T of the grid), and the summary says so (``msd_fit_range_note``)."""

XI_RATIO = 0.1
"""Delta/T of the phi(xi) panel (the paper's Fig. 4a); the nearest bin that holds any xi is drawn."""

T_MIN = 10
"""Shortest measurement time T of the grid (periods). A TAMSD at T keeps only the lags Delta < T/2: at T = 2
(where the grid of a short series used to start) none is left, below 10 only one to three, too few for a
curve. Series too short for two T of at least T_MIN give no TAMSD, and a note says so."""

MIN_ARCHES_TAMSD = 2
"""Fewest arches at a T for an ensemble TAMSD <delta^2>, xi and EB: with one arch <delta^2> is that arch,
xi = 1 and EB = 0 by construction (:func:`warpgran.stats.eb_by_ratio` pools the same way)."""

MIN_FIT_POINTS = 3
"""Fewest points (T, or frames t) for a power-law fit of alpha: a line through two points fits exactly, so
nothing could show that the data follow a power law at all."""

FIT_RESAMPLES = 50
"""Bootstrap resamples of the arches per alpha fit: the standard deviation of 50 draws is known to about
10 %, enough for an error bar, and the TAMSD fit costs one ensemble pass per resample."""

MSD_FIT_START_MAX = 100
"""Latest first frame (periods) of the ensemble-MSD fit where the series are too short for :data:`MSD_RANGE`:
it then starts at a tenth of the first T."""

MIN_DISTINCT_TIMES_PDF = 2
"""Fewest distinct unclogging times for a density: equal times have no spread to bin, and a density of one
bin says nothing about its shape."""

PDF_BAR_MAX_RELATIVE_ERROR = 0.8
"""Largest relative standard error of a density bin drawn as an error bar (down to a fifth of the value on
the log axis); bins less certain are drawn as open markers."""

PDF_BINS_PER_DECADE = 5
"""Log bins per decade of the Kaplan-Meier density (widened where narrower than one period,
:func:`warpgran.stats.whole_period_log_edges`)."""

PERIOD = 1.0
"""One vibration period, the unit of every time here: unclogging times are measured in whole periods, so the
density's bins are at least this wide and their edges at whole periods + 1/2."""

ARCH_SIZE_MAIN = (3, 5)
"""N_phi range whose share of the clogged states is reported: "at L = 4.2, arches with N_phi = 3, 4 and 5
dominated the ensemble" (the paper, SPEC §4)."""

LEGEND_INSIDE_MAX = 4
"""Most legend entries drawn inside the axes (``loc="best"``); a longer legend goes beside the axes, off the
curves."""

SHOWN_ARCHES = 4
"""Arches (the longest series of an ensemble) whose angles are drawn one by one, Delta phi_i(t)."""

SINGLE_ARCH_CURVES = 40
"""Single-arch TAMSDs drawn in grey behind the mean (more only hide each other)."""

COLLAPSE_TOLERANCE = 1e-9
"""Periods by which an unclogging time may exceed a whole number from round-off (elapsed steps / steps per
period) and still be that whole number: the collapse frame is then frame k, not k + 1."""

CONFIDENCE = 0.95
"""Level of the Kaplan-Meier band and of the median's interval read from it."""

FIGURE_DPI = 110
NOTE_WIDTH = 60
"""Characters per line of a note drawn in a figure's axes."""


def _groups(rep):
    keys = sorted(set(zip(rep["gamma"].tolist(), rep["outlet_width"].tolist())))
    return [(g, L, np.flatnonzero((rep["gamma"] == g) & (rep["outlet_width"] == L))) for g, L in keys]


def _grid(n_frames: int, margin: int):
    """Measurement times T (periods: 10 log-spaced, from a tenth of the longest usable T but at most 15
    margins and at least T_MIN, up to the longest usable series, n_frames - 1 - margin) and lags (15
    log-spaced, 1 .. T_max / 2). Both empty where the series are too short for two T: that takes
    :func:`_frames_needed` frames."""
    t_hi = n_frames - 1 - margin
    t_lo = max(T_MIN, min(15 * margin, t_hi // 10))
    if t_hi <= t_lo:
        return np.array([], dtype=np.int64), np.array([], dtype=np.int64)
    Ts = np.unique(np.round(np.geomspace(t_lo, t_hi, 10)).astype(np.int64))
    lags = np.unique(np.round(np.geomspace(1, max(1, Ts[-1] // 2), 15)).astype(np.int64))
    return Ts, lags


def _frames_needed(margin: int) -> int:
    """Frames of the longest series for a T grid of :func:`_grid`: T_MIN + 1 and T_MIN, plus the margin and
    frame 0."""
    return margin + T_MIN + 2


def _null(out: dict, key: str, note: str) -> None:
    """``key`` is not estimated: null in summary.json, with the reason in ``<key>_note``."""
    out[key] = None
    out[f"{key}_note"] = note


def _error_note(n_arches: int) -> str:
    """Why a bootstrap error came back NaN (the rule is :func:`warpgran.stats.bootstrap_se`'s)."""
    if n_arches < stats.BOOTSTRAP_MIN_ITEMS:
        return (f"no error: a bootstrap over {n_arches} arch resamples nothing "
                f"(need >= {stats.BOOTSTRAP_MIN_ITEMS} arches)")
    return (f"no error: fewer than {stats.BOOTSTRAP_MIN_FINITE_FRACTION:.0%} of the {FIT_RESAMPLES} bootstrap "
            "resamples of the arches gave a finite alpha, or all gave the same one (a fit that rests on one "
            "arch, or identical arches): their spread would measure nothing")


def _usable_series(series, n_phi: int):
    """The angle series fit for the analysis: (frames, N_phi) float arrays cut before their first frame with a
    non-finite angle (a trajectory with a gap is none past it). Returns (series, their positions in
    ``series``, notes on those left out or cut)."""
    kept, where = [], []
    wrong, empty, cut = 0, 0, 0
    for j, x in enumerate(series):
        a = np.asarray(x, dtype=np.float64)
        a = a.reshape(len(a), -1) if a.ndim != 2 else a
        if a.shape[1] != n_phi:
            wrong += 1
            continue
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if bad.size:
            a = a[: bad[0]]
            cut += 1
        if len(a) == 0:
            empty += 1
            continue
        kept.append(a)
        where.append(j)
    notes = []
    if wrong:
        notes.append(f"{wrong} series left out: not {n_phi} finite angle columns (an all-NaN series has none)")
    if empty:
        notes.append(f"{empty} series left out: no angle in their first frame")
    if cut:
        notes.append(f"{cut} series cut before their first frame with a non-finite angle")
    return kept, where, notes


_FIT_KEYS = ("eb_0.1_0.4", "alpha_tamsd", "alpha_tamsd_err", "alpha_tamsd_single_lag", "alpha_tamsd_single_lag_err",
             "alpha_msd", "alpha_msd_err", "tamsd_ensemble_sizes")
"""Keys of an arch ensemble's numbers that are all null when there is no TAMSD at all."""


def _eb_plateau(eb) -> np.ndarray:
    """Which bins of :data:`EB_RATIO_EDGES` lie in :data:`EB_RATIOS` and have an EB."""
    lo, hi = EB_RATIO_EDGES[:-1], EB_RATIO_EDGES[1:]
    return (lo >= EB_RATIOS[0] * (1 - 1e-12)) & (hi <= EB_RATIOS[1] * (1 + 1e-12)) & np.isfinite(eb)


def _msd_fit_range(t, msd, longest: int, Ts, msd_range):
    """Frames (first, last) of the alpha_msd fit and a note where they are not ``msd_range``: the range cut at
    the last frame of the longest series, or, with fewer than MIN_FIT_POINTS frames of a positive MSD left,
    what there is (from a tenth of the first T, at most MSD_FIT_START_MAX, to the end)."""
    lo, hi = int(msd_range[0]), int(msd_range[1])
    end = min(hi, longest - 1)

    def points(a, b):
        return int(((t >= a) & (t <= b) & np.isfinite(msd) & (msd > 0)).sum())

    if points(lo, end) >= MIN_FIT_POINTS:
        if end < hi:
            return (lo, end), (f"series shorter than the fit range t = {lo}-{hi}: fitted over t = {lo}-{end}, the "
                               f"longest series ending at frame {end}")
        return (lo, hi), None
    start = min(MSD_FIT_START_MAX, max(1, int(Ts[0]) // 10))
    return (start, end), (f"series too short for the fit range t = {lo}-{hi} (the longest has {longest} frames, "
                          f"< {MIN_FIT_POINTS} frames of a positive MSD in it): fitted over what there is, "
                          f"t = {start}-{end}")


def _finite(v):
    return float(v) if np.isfinite(v) else None


class _Every:
    """A log that passes on a line at most every ``interval`` seconds, counted from ``since`` (a perf_counter
    time: the last line said; default none, so the first passes at once): progress of a loop whose passes may
    take a fraction of a second or ten seconds, in a log of a line every ten seconds or so."""

    def __init__(self, say, interval: float = 10.0, since: float = -math.inf):
        self.say, self.interval, self.last = say, interval, since

    def __call__(self, line: str) -> None:
        now = time.perf_counter()
        if now - self.last >= self.interval:
            self.last = now
            self.say(line)


def _arch_analysis(series, lifetimes, margin, rng, reference_batches, msd_range=MSD_RANGE, chosen_lags=(), n_phi=1,
                   log=None):
    """The numbers of one ensemble of arches (one N_phi of one group): EB on the plateau, alpha from both fits
    with bootstrap errors (alpha_msd over ``msd_range``, frames), the CTRW beside the data, the ensemble sizes
    N(T); and the data for its figures (``note``: why there is no TAMSD at all, None where there is one).
    ``log``: a callable given one line as each stage starts and at most every 10 s within the CTRW reference
    (a paper-sized ensemble's analysis takes minutes), or None."""
    say = log if log is not None else (lambda line: None)
    t0 = time.perf_counter()

    def stage(what):
        say(f"{what} [{time.perf_counter() - t0:.0f} s]")

    out = {"n_arches": len(series)}
    data = {"series": series, "ens": None, "note": None, "model": None, "model_note": None, "msd_fit_range": None}
    if not series:
        data["note"] = "no usable angle series"
        for key in _FIT_KEYS:
            _null(out, key, data["note"])
        return out, data
    longest = max(len(x) for x in series)
    Ts, lags = _grid(longest, margin)
    if Ts.size < 2:
        data["note"] = (f"series too short for a TAMSD: the longest has {longest} frames; two T >= {T_MIN} "
                        f"ending {margin} periods (the margin) before the unclogging need >= "
                        f"{_frames_needed(margin)}")
        for key in _FIT_KEYS:
            _null(out, key, data["note"])
        return out, data
    chosen = sorted({int(lag) for lag in chosen_lags})
    inside = [lag for lag in chosen if 1 <= lag <= Ts[-1] // 2]
    lags = np.union1d(lags, np.asarray(inside, dtype=np.int64)) if inside else lags
    stage(f"TAMSD of {len(series)} arches on {Ts.size} T x {lags.size} lags")
    ens = stats.ensemble_tamsd(series, lifetimes, Ts, lags, margin=margin)
    if chosen:
        # <delta^2> at the lags the user chose (--lags), at every T, with the ensemble size behind each mean
        out["tamsd_at_lags"] = {str(lag): {"T": ens.T.tolist(), "N": ens.count.tolist(),
                                           "mean": [None if not np.isfinite(v) else float(v)
                                                    for v in ens.mean[:, int(np.searchsorted(lags, lag))]]}
                                for lag in inside}
        if len(inside) < len(chosen):
            out["tamsd_at_lags_note"] = (f"lags {[lag for lag in chosen if lag not in inside]} left out: a lag must "
                                         f"be 1 .. T_max / 2 = {Ts[-1] // 2} periods")
    centres, eb, xi = stats.eb_by_ratio(ens, EB_RATIO_EDGES)
    data.update(ens=ens, centres=centres, eb=eb, xi=xi, lags=lags, Ts=Ts)
    # the paper's N(T) (SI: 704 arches at T = 1500 -> 303 at T = 5e4, N_phi = 5, Gamma = 2.8)
    out["tamsd_ensemble_sizes"] = {"T": ens.T.tolist(), "N": ens.count.tolist()}

    sel = _eb_plateau(eb)
    if sel.any():
        out["eb_0.1_0.4"] = float(np.mean(eb[sel]))
    else:
        _null(out, "eb_0.1_0.4", f"no (Delta, T) with Delta/T in {EB_RATIOS[0]}-{EB_RATIOS[1]} and >= "
                                 f"{MIN_ARCHES_TAMSD} arches that moved (most arches at a T: {ens.count.max()})")

    # alpha from the TAMSD: the exact finite-Delta/T form of <delta^2(Delta, T)> (SPEC §5) fitted over every
    # (Delta >= the fit's first lag, T) jointly, weighted by N(T) (ctrw_reference.fit_alpha_exact; on CTRWs its
    # bias is below its error), and the paper's reading beside it: <delta^2> ~ Delta / T^(1 - alpha) at one small
    # lag, which reads alpha = 0.38 for an exact 0.3 (docs/statistics.md)
    from .ctrw_reference import FIT_MIN_LAG, fit_alpha_exact, fit_alpha_scaling

    fit_lag = int(lags[min(np.searchsorted(lags, max(1, Ts[0] // 10)), lags.size - 1)])
    out["alpha_tamsd_single_lag_at"] = fit_lag
    col = ens.mean[:, int(np.searchsorted(lags, fit_lag))]
    fit_T = Ts[(ens.count >= MIN_ARCHES_TAMSD) & np.isfinite(col) & (col > 0)]
    if fit_T.size < MIN_FIT_POINTS:
        why = (f"too few T for a fit at Delta = {fit_lag}: {fit_T.size} with >= {MIN_ARCHES_TAMSD} arches and a "
               f"positive <delta^2>, need >= {MIN_FIT_POINTS}")
        for key in ("alpha_tamsd", "alpha_tamsd_err", "alpha_tamsd_single_lag", "alpha_tamsd_single_lag_err"):
            _null(out, key, why)
    else:
        first = min(FIT_MIN_LAG, fit_lag)
        stage(f"alpha_TAMSD fits, {FIT_RESAMPLES} bootstrap resamples each")
        out["alpha_tamsd_fit"] = (f"exact finite-Delta/T form over Delta >= {first}, Delta < T/2, T with >= "
                                  f"{MIN_ARCHES_TAMSD} arches, weights N(T); bootstrap error over arches")
        exact = fit_alpha_exact(ens, min_lag=first, min_arches=MIN_ARCHES_TAMSD, resamples=FIT_RESAMPLES, rng=rng)
        _set_fit(out, "alpha_tamsd", exact.alpha, exact.alpha_err, exact.note, len(series))
        single = fit_alpha_scaling(ens, fit_lag, min_arches=MIN_ARCHES_TAMSD, resamples=FIT_RESAMPLES, rng=rng)
        _set_fit(out, "alpha_tamsd_single_lag", single.alpha, single.alpha_err, single.note, len(series))

    stage("MSD and its fit")
    t, msd, _ = stats.ensemble_msd(series)
    t_range, range_note = _msd_fit_range(t, msd, longest, Ts, msd_range)
    out["msd_fit_range"] = list(t_range)
    data["msd_fit_range"] = t_range
    if range_note:
        out["msd_fit_range_note"] = range_note
    n_pts = int(((t >= t_range[0]) & (t <= t_range[1]) & np.isfinite(msd) & (msd > 0)).sum())
    if n_pts < MIN_FIT_POINTS:
        why = (f"too few frames for a fit of the MSD: {n_pts} in t = {t_range[0]}-{t_range[1]} with a positive "
               f"MSD, need >= {MIN_FIT_POINTS}")
        _null(out, "alpha_msd", why)
        _null(out, "alpha_msd_err", why)
        a_m = math.nan
    else:
        a_m, e_m = stats.fit_alpha_msd(series, t_range, resamples=FIT_RESAMPLES, rng=rng)
        _set_fit(out, "alpha_msd", a_m, e_m, None, len(series))

    # the CTRW reference built like the data (ctrw_reference.reference_eb): twins of these arches (frame counts,
    # lifetimes, N_phi angles), the same T grid, lags, margin, N(T) weights and Delta/T bins, at the alpha of the
    # exact TAMSD fit (else alpha_msd); jumps independent across the angles, and common (one clock for all)
    from .ctrw_reference import mittag_leffler_density, reference_eb, xi_density

    a_ref = out.get("alpha_tamsd") if out.get("alpha_tamsd") is not None else (a_m if np.isfinite(a_m) else None)
    if a_ref is None or not 0.0 < a_ref < 1.0:
        data["model_note"] = ("no CTRW reference: it needs 0 < alpha < 1 (alpha_tamsd, else alpha_msd), alpha = "
                              + (f"{a_ref:.3g}" if a_ref is not None else "none"))
    elif not np.isfinite(eb).any():
        data["model_note"] = "no CTRW reference: no EB of the data to set it beside"
    elif n_phi < 1:
        data["model_note"] = "no CTRW reference: no angle"
    else:
        out["eb_reference_alpha"] = float(a_ref)
        data["model"] = {"alpha": float(a_ref), "limit": stats.eb_limit(a_ref)}
        out["eb_reference"] = {}
        for jumps in ("independent", "common"):
            stage(f"CTRW reference, {jumps} jumps: {reference_batches} twins of every arch")
            every = _Every(lambda line, jumps=jumps: say(f"CTRW reference, {jumps} jumps: {line} "
                                                         f"[{time.perf_counter() - t0:.0f} s]"),
                           since=time.perf_counter())  # the stage's line has just been said
            ref = reference_eb(a_ref, [len(x) for x in series], lifetimes, Ts, lags, EB_RATIO_EDGES, n_phi=n_phi,
                               jumps=jumps, margin=margin, batches=reference_batches, rng=rng, log=every)
            data["model"][jumps] = ref
            ok = np.isfinite(ref.eb)
            out["eb_reference"][jumps] = {f"{r:.3g}": {"eb": float(e), "se": _finite(se), "spread": _finite(sp)}
                                          for r, e, se, sp in zip(ref.centres[ok], ref.eb[ok], ref.eb_se[ok],
                                                                  ref.eb_spread[ok])}
        centres_xi, density_xi, se_xi = xi_density(data["model"]["independent"])
        data["model"]["xi"] = (centres_xi, density_xi, se_xi)
        data["model"]["ml"] = (centres_xi, mittag_leffler_density(np.maximum(centres_xi, 1e-9), a_ref))
        out["eb_limit"] = data["model"]["limit"]  # Delta/T -> 0, one walk (and common jump times)
        out["eb_limit_independent_angles"] = data["model"]["limit"] / n_phi
        out["eb_reference_note"] = (f"{reference_batches} twins of every arch per variant; se: of the reference "
                                    "mean; spread: the scatter of one ensemble the size of the data's")
    if data["model"] is None:
        _null(out, "eb_reference", data["model_note"])
        _null(out, "eb_limit", data["model_note"])
    return out, data


def _set_fit(out, key, value, err, failed, n_arches):
    """alpha and its error into ``out`` (null with a note where not finite)."""
    if np.isfinite(value):
        out[key] = float(value)
    else:
        _null(out, key, failed or "the fit gave no finite alpha")
    if np.isfinite(value) and np.isfinite(err) and err > 0:
        out[f"{key}_err"] = float(err)
    else:
        _null(out, f"{key}_err", failed or ("no alpha" if not np.isfinite(value) else _error_note(n_arches)))


def _not_reached(q: float, n: int, n_censored: int) -> str:
    """Why the Kaplan-Meier q-quantile is null: the survival never falls to 1 - q, for too many replicas were
    censored (still clogged at their t_max) before it could."""
    if n_censored == n:
        return f"not reached: no replica unclogged (all {n} censored)"
    return (f"not reached: the Kaplan-Meier survival stays above {1 - q:g}, too many replicas censored "
            f"({n_censored} of {n}) for it to fall that low")


def _before_collapse(series, unclog_time: float):
    """The frames of an unclogged replica's angle series before its unclogging time: frame k is at k periods,
    and the collapse is detected in the first frame at or after the unclogging time (the protocol's last
    frame, ``unclog_time`` + 1 frames in all), where a grain is already below the outlet: no shape of the arch.
    Frames k < unclog_time are kept."""
    return series[: max(0, math.ceil(unclog_time - COLLAPSE_TOLERANCE))]


_UNCLOG_KEYS = ("mean_unclogged", "mean_unclog_time", "median_unclog_time", "median_ci", "restricted_mean_unclog_time",
                "restricted_mean_se", "restricted_mean_tmax")
"""The unclogging-time numbers of a group, all null where it has no observation."""


def rmst_horizon(km, t_max, running) -> tuple[float, str]:
    """tau of the restricted mean, periods, and how it was chosen.

    tau is the smallest t_max among the replicas that ran to their protocol's end (not left running by a
    ``--time-limit``): every such replica was followed up to tau (or unclogged before it), so S(t) on [0, tau]
    rests on the whole ensemble and needs no extrapolation, and groups run with the same T_max share the same
    tau and can be compared. The largest observed time would be the other choice, but there the Kaplan-Meier
    curve rests on the last few replicas at risk and its area on their luck. tau is cut at the largest
    observed time where the curve ends above 0 before it (only possible when replicas left running carry the
    tail); where every replica was left running it is the largest observed time."""
    planned = t_max[~running]
    if planned.size:
        tau, how = float(planned.min()), "the smallest t_max of the replicas run to their end"
    else:
        tau, how = km.last_time, "the largest observed time (every replica was left running)"
    if tau > km.last_time and float(km(km.last_time)) > 0.0:
        tau, how = km.last_time, how + f", cut at the largest observed time {km.last_time:g} (the curve ends there)"
    return tau, how


def _unclogging_numbers(row: dict, times, cens, t_max, running) -> "stats.KaplanMeier":
    """The unclogging-time numbers of one group into ``row`` (times: observed, periods, censored ones at their
    t_max): the Kaplan-Meier median with its interval, quantiles, the restricted mean with its standard error,
    and the plain mean of the unclogged replicas under a name that says what it is. Returns the estimate."""
    km = stats.kaplan_meier(times, cens, confidence=CONFIDENCE)
    n, n_cens = km.n, km.n_censored
    unclogged = times[~cens]
    mean = float(np.mean(unclogged)) if unclogged.size else None
    row.update(mean_unclogged=mean, mean_unclog_time=mean,
               mean_censoring="mean over unclogged replicas only (censored ones left out: a lower bound, biased "
                              "low whenever any is censored; restricted_mean_unclog_time is the censoring-aware "
                              "mean); mean_unclog_time is the same number under its old name")
    if mean is None:
        for key in ("mean_unclogged", "mean_unclog_time"):
            row[f"{key}_note"] = f"no replica unclogged (all {n} censored)"

    median = km.median()
    row["median_unclog_time"] = median if np.isfinite(median) else None
    row["median_method"] = "Kaplan-Meier (censoring handled)"
    if row["median_unclog_time"] is None:
        row["median_unclog_time_note"] = "median " + _not_reached(0.5, n, n_cens)
    lo, hi = km.median_ci()
    row["median_ci"] = [v if np.isfinite(v) else None for v in (lo, hi)]
    row["median_ci_level"] = CONFIDENCE
    row["median_ci_method"] = ("first times where the lower / upper pointwise Kaplan-Meier band (Greenwood, "
                               "log(-log)) falls to 0.5 (Brookmeyer-Crowley reading); a limit that only the "
                               "time S falls to 0 would give is undefined (null)")
    undefined = km.median_ci_undefined()
    missing = [name for name, v, u in zip(("lower", "upper"), row["median_ci"], undefined) if v is None and not u]
    notes = []
    if missing:
        both = len(missing) == 2
        notes.append(f"{' and '.join(missing)} limit{'s' if both else ''} not reached: the "
                     f"{' and '.join(missing)} band{'s stay' if both else ' stays'} above 0.5 up to "
                     f"the last observed time {km.last_time:g} (too few unclogged replicas, "
                     f"{n - n_cens} of {n}, or too many censored before)")
    for name, u in zip(("lower", "upper"), undefined):
        if u:
            notes.append(f"{name} limit undefined: no replica left at risk after t = {km.last_time:g}, where "
                         f"the Kaplan-Meier curve falls to 0 before the {name} band falls to 0.5 (every "
                         f"replica still at risk unclogged there, and Greenwood's variance is undefined): "
                         f"reading the limit at that time, as lifelines does, would report "
                         f"{km.last_time:g} as a 95 % limit that no spread of the data supports")
    if notes:
        row["median_ci_note"] = "; ".join(notes)

    quantiles = {f"{q:g}": km.quantile(q) for q in (0.1, 0.25, 0.5, 0.75, 0.9)}
    row["quantiles_unclog_time"] = {k: (v if np.isfinite(v) else None) for k, v in quantiles.items()}
    missing = [k for k, v in row["quantiles_unclog_time"].items() if v is None]
    if missing:
        row["quantiles_unclog_time_note"] = f"quantiles {', '.join(missing)} " + _not_reached(
            float(missing[0]), n, n_cens)

    tau, how = rmst_horizon(km, t_max, running)
    row["restricted_mean_tmax"] = tau
    row["restricted_mean_method"] = (f"area under the Kaplan-Meier curve up to tau = restricted_mean_tmax "
                                     f"({how}), E[min(T, tau)]; Greenwood-type standard error with the "
                                     "small-sample factor m/(m-1), m the events up to tau (Klein & "
                                     "Moeschberger 2003, §4.5)")
    if not tau > 0.0:
        why = f"no restricted mean: tau = {tau:g}, every observation at t = 0"
        for key in ("restricted_mean_unclog_time", "restricted_mean_se"):
            _null(row, key, why)
        return km
    rmst, se = stats.restricted_mean(km, tau)
    row["restricted_mean_unclog_time"] = rmst
    row["restricted_mean_se"] = se if np.isfinite(se) and se > 0 else None
    if row["restricted_mean_se"] is None:
        events = int(km.events[km.time <= tau].sum())
        if events >= stats.RMST_MIN_EVENTS:  # a variance of 0: every replica unclogged at one time
            row["restricted_mean_se_note"] = ("no standard error: its Greenwood-type variance is 0, every event "
                                              "at the one time where S falls to 0 (identical replicas?)")
        else:
            row["restricted_mean_se_note"] = (f"no standard error: {events} unclogging event(s) up to tau = "
                                              f"{tau:g}, need >= {stats.RMST_MIN_EVENTS}"
                                              + (" (S = 1 on [0, tau]: the restricted mean is tau, a bound from "
                                                 "the censoring)" if events == 0 else ""))
    return km


def arch_size_histogram(rep) -> tuple[dict, list]:
    """Arch sizes N_phi = arch_size - 2 of the clogged states per outlet width L (the paper's SI Fig. 4c): one
    count per clogged state, not per replica (a state is vibrated at every Gamma), the states told apart by
    (fill seed, L) across the parts of an ensemble. Every state counts, whatever became of its replicas (the
    arch is the clogged state's). Returns ({L: {N_phi: count}} sorted, notes)."""
    first = {}
    conflicts = 0
    for seed, L, size in zip(rep["seed"].tolist(), rep["outlet_width"].tolist(), rep["arch_size"].tolist()):
        key = (int(seed), float(L))
        if key in first and first[key] != int(size):
            conflicts += 1
        first.setdefault(key, int(size))
    hist = {}
    for (_, L), size in first.items():
        per_L = hist.setdefault(L, {})
        per_L[size - 2] = per_L.get(size - 2, 0) + 1
    notes = [f"{conflicts} replica rows give another arch size than the first row of their clogged state (seed, "
             "L): the first is counted"] if conflicts else []
    return {L: dict(sorted(hist[L].items())) for L in sorted(hist)}, notes


COX_EVENTS_PER_COVARIATE = 10
"""Fewest unclogging events per covariate for the proportional-hazards fit: the usual rule for a Cox model
(Peduzzi et al., J Clin Epidemiol 49, 1373, 1996: below ~10 events per variable the coefficients are biased and
their intervals wrong)."""


def arch_geometry_hazard(times, unclogged, angles, n_phi) -> dict:
    """Arch geometry as a predictor of the unclogging (beyond the paper): a Cox proportional-hazards model
    h(t | z) = h0(t) exp(b . z) of the unclogging times (periods; censored ones included as such) on the clogging
    arch's largest opening angle (per 10 degrees; the larger, the weaker the arch: Lozano et al., PRL 109, 068001,
    2012) and its N_phi (left out when all arches of the group have the same). Fitted with lifelines'
    ``CoxPHFitter``, a well-kept, tested implementation of the partial likelihood, which handles tied times
    (common here: unclogging times are whole periods) with Efron's approximation (Efron, J. Am. Stat. Assoc. 72,
    557, 1977; Breslow's method is only its estimator of the baseline hazard). Returns the
    hazard ratios exp(b) with 95 % intervals and p-values, Harrell's concordance index, the counts, or the
    reason there is no fit (fewer than COX_EVENTS_PER_COVARIATE events per covariate, lifelines missing, no
    convergence)."""
    import warnings

    t = np.asarray(times, dtype=np.float64)
    e = np.asarray(unclogged, dtype=bool)
    a = np.asarray(angles, dtype=np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows (no angle stored) give NaN, dropped below
        max_angle = np.nanmax(np.where(np.isfinite(a), a, -np.inf), axis=1) if a.ndim == 2 and a.size else \
            np.full(len(t), np.nan)
    max_angle = np.where(np.isfinite(max_angle), max_angle, np.nan)
    z = {"max_angle_per_10deg": max_angle / 10.0, "n_phi": np.asarray(n_phi, dtype=np.float64)}
    keep = np.isfinite(t) & np.isfinite(z["max_angle_per_10deg"]) & np.isfinite(z["n_phi"])
    covariates = [k for k in z if np.unique(z[k][keep]).size > 1]
    out = {"covariates": covariates, "n": int(keep.sum()), "events": int(e[keep].sum()),
           "model": "Cox proportional hazards (lifelines CoxPHFitter, Efron's method for ties), unclogging "
                    "time in periods"}
    need = COX_EVENTS_PER_COVARIATE * max(1, len(covariates))
    if not covariates or out["events"] < need:
        out["note"] = (f"no fit: {out['events']} unclogging events with an arch's angles, need >= {need} "
                       f"({COX_EVENTS_PER_COVARIATE} per covariate)" if covariates else
                       "no fit: every arch of the group has the same largest angle and N_phi")
        return out
    try:
        import pandas as pd
        from lifelines import CoxPHFitter
    except ImportError:
        out["note"] = "no fit: lifelines is not installed (pip install lifelines)"
        return out
    df = pd.DataFrame({"t": t[keep], "e": e[keep], **{k: z[k][keep] for k in covariates}})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cph = CoxPHFitter().fit(df, duration_col="t", event_col="e")
    except Exception as exc:  # lifelines' ConvergenceError and the linear algebra below it
        out["note"] = f"no fit: the partial likelihood did not converge ({type(exc).__name__})"
        return out
    summ = cph.summary
    out["hazard_ratio"] = {k: float(summ.loc[k, "exp(coef)"]) for k in covariates}
    out["hazard_ratio_ci95"] = {k: [float(summ.loc[k, "exp(coef) lower 95%"]),
                                    float(summ.loc[k, "exp(coef) upper 95%"])] for k in covariates}
    out["p"] = {k: float(summ.loc[k, "p"]) for k in covariates}
    out["concordance"] = float(cph.concordance_index_)
    return out


def _unclog_modes(row: dict, gap: np.ndarray, censored: np.ndarray) -> None:
    """How the group's clogs ended (:func:`warpgran.arches.unclog_mode` on ``replicas/unclog_gap``): counts of
    collapse, slide and not recorded among the unclogged, and the quartiles of the gap (d1)."""
    from .arches import CHAIN_GAP, UnclogMode, unclog_mode

    g = np.asarray(gap, dtype=np.float64)[~censored]
    mode = unclog_mode(g)
    row["unclog_modes"] = {m.name.lower(): int((mode == m).sum()) for m in UnclogMode}
    row["unclog_modes_rule"] = (f"slide: every pair of chain neighbours of the clogging arch within {CHAIN_GAP:g} d1 "
                                "of touching at the look that saw the first grain below the outlet; collapse: not")
    rec = g[np.isfinite(g)]
    row["unclog_gap_quartiles"] = ([float(v) for v in np.quantile(rec, (0.25, 0.5, 0.75))] if rec.size else None)
    if not rec.size:
        row["unclog_gap_quartiles_note"] = "no unclogged replica with a recorded gap (files before the column)"


def summarize(results: dict, *, margin: int = 100, reference_batches: int = 8, rng=None, msd_range=MSD_RANGE,
              lags=(), waiting_times: bool = False, log=None, workers: int | None = 1):
    """Numbers per (Gamma, L) group (and per N_phi for the angle analyses), with the data for the figures;
    ``msd_range``: frames of the alpha_msd fit; ``waiting_times``: also the waits between the arches'
    reconfigurations, measured directly (:func:`warpgran.waiting_times.measure`, key ``waiting_times`` of each
    N_phi's numbers); ``log``: a callable given one line as each group and each arch size starts (the angle
    analyses of a large ensemble take minutes), and the jump detection's progress, or None; ``workers``: the jump
    detection's processes (:func:`warpgran.waiting_times.detect_all`: 1 this process, None one per core).

    Every row is an observation as :func:`warpgran.io.observations` reads it: a replica stopped by the numerical
    watch is censored at its last sound look, and enters no angle analysis but the waiting times (its series up
    to that look, the wait running there censored); one of an older file without that
    follow-up is left out (``n_failed_left_out``), and a group of such replicas only is a row with n = 0 and a
    note (and no figure data); replicas with no finite time are left out (``n_invalid``). The collapse frame (the
    last of an unclogged replica's series) is dropped from the angle series."""
    rng = np.random.default_rng(0) if rng is None else rng
    rep = results["replicas"]
    summary, figdata = [], []
    failed_all = rep["failed"].astype(bool) if "failed" in rep else np.zeros(len(rep["gamma"]), dtype=bool)
    running_all = rep["running"].astype(bool) if "running" in rep else np.zeros(len(rep["gamma"]), dtype=bool)
    obs = observations(rep)  # failed replicas censored at their last sound look (io.observations)
    censored = ~obs["event"]
    say = log if log is not None else (lambda line: None)
    for gamma, L, idx in _groups(rep):
        say(f"Gamma = {gamma:g}  L = {L:g}: {idx.size} replicas")
        n_failed = int(failed_all[idx].sum())
        n_failed_left_out = int(obs["failed_left_out"][idx].sum())
        idx = idx[~obs["failed_left_out"][idx]]
        valid = obs["usable"][idx]
        n_invalid = int((~valid).sum())
        idx = idx[valid]
        row = {"gamma": gamma, "outlet_width": L, "n": int(idx.size), "n_censored": int(censored[idx].sum()),
               "n_failed": n_failed, "n_failed_censored": int(failed_all[idx].sum()),
               "n_running": int(running_all[idx].sum())}
        if n_failed:
            row["n_failed_note"] = ("failed replicas (stopped by the numerical watch) are censored at their last sound "
                                    "look (replicas/healthy_until), counted in n and n_censored")
        if n_failed_left_out:
            row["n_failed_left_out"] = n_failed_left_out
            row["n_failed_left_out_note"] = ("failed replicas of a file written before replicas/healthy_until: how "
                                             "long they were followed is not recorded, so they are left out")
        if n_invalid:
            row["n_invalid"] = n_invalid
            row["n_invalid_note"] = "left out: neither a finite unclogging time nor a finite t_max"
        if idx.size == 0:
            why = ("every replica failed (stopped by the numerical watch) in a file without their follow-up: no "
                   "observation" if n_failed_left_out else "no replica with a finite time")
            row["note"] = why
            for key in _UNCLOG_KEYS:
                _null(row, key, why)
            row["quantiles_unclog_time"] = {f"{q:g}": None for q in (0.1, 0.25, 0.5, 0.75, 0.9)}
            row["quantiles_unclog_time_note"] = why
            row["arches"] = {}
            summary.append(row)
            continue
        cens = censored[idx]
        times = obs["time"][idx]
        km = _unclogging_numbers(row, times, cens, rep["t_max"][idx], running_all[idx])
        _unclog_modes(row, rep["unclog_gap"][idx] if "unclog_gap" in rep else np.full(idx.size, np.nan), cens)
        row["arch_geometry_hazard"] = arch_geometry_hazard(times, ~cens, results["arch_angles"][idx],
                                                           rep["arch_size"][idx] - 2)
        row["arches"] = {}
        fd = {"gamma": gamma, "L": L, "times": times, "censored": cens, "km": km, "arches": {},
              "n_failed": n_failed}
        # a failed replica's series ends in its numerical trouble: it enters no angle analysis but the waiting
        # times (up to its last sound look), so with those its arch size is analysed even where no sound replica
        # has it
        with_series = [i for i in idx if int(i) in results["series"] and not failed_all[i]]
        failed_series = [i for i in idx if failed_all[i] and int(i) in results["series"]] if waiting_times else []
        sizes = sorted({int(rep["arch_size"][i]) - 2 for i in with_series + failed_series})
        for n_phi in sizes:
            rows = np.array([i for i in with_series if int(rep["arch_size"][i]) - 2 == n_phi], dtype=np.int64)
            raw = [results["series"][int(i)] if censored[i]
                   else _before_collapse(results["series"][int(i)], float(rep["unclog_time"][i])) for i in rows]
            if n_phi < 1:
                # an arch of fewer than 3 grains has no inner angle: nothing to analyse
                grains = f"{n_phi + 2} grain" + ("s" if n_phi + 2 != 1 else "")
                why = f"N_phi = {n_phi}: an arch of {grains} has no angle to follow"
                numbers = {"n_arches": len(raw), "note": why}
                for key in _FIT_KEYS:
                    _null(numbers, key, why)
                data = {"series": [], "ens": None, "note": why, "model": None, "model_note": None,
                        "msd_fit_range": None}
            else:
                before = [len(x) > 0 for x in raw]
                collapse_only = len(raw) - sum(before)
                rows, raw = rows[np.array(before, dtype=bool)], [x for x, b in zip(raw, before) if b]
                series, kept, notes = _usable_series(raw, n_phi)
                if collapse_only:
                    notes.insert(0, f"{collapse_only} series left out: no frame before the collapse frame")
                rows = rows[kept]
                here = f"Gamma = {gamma:g}  L = {L:g}  N_phi = {n_phi}: "

                def say_here(line, here=here):  # this arch size's lines
                    say(here + line)

                say_here(f"{len(series)} arch series (TAMSD, fits, CTRW reference x {reference_batches}"
                         + (", waiting times)" if waiting_times else ")"))
                life = np.where(censored[rows], rep["t_max"][rows], rep["unclog_time"][rows])

                numbers, data = _arch_analysis(series, life, margin, rng, reference_batches, msd_range, lags, n_phi,
                                               log=say_here)
                if waiting_times:
                    from .waiting_times import measure

                    # a failed replica's waits up to its last sound look are observations too, the one running
                    # there censored at it (frames k <= healthy_until; idx holds no failed row without it)
                    sound, _, sound_notes = _usable_series([
                        results["series"][int(i)][: math.floor(float(rep["healthy_until"][i]) + COLLAPSE_TOLERANCE)
                                                  + 1]
                        for i in failed_series if int(rep["arch_size"][i]) - 2 == n_phi], n_phi)
                    notes += [f"failed replicas' series: {n}" for n in sound_notes]
                    numbers["waiting_times"] = data["waiting_times"] = measure(
                        series + sound,
                        alpha_reference={"tamsd": numbers.get("alpha_tamsd"), "msd": numbers.get("alpha_msd")},
                        workers=workers, log=say_here)
                    if sound:
                        numbers["waiting_times"]["series_failed"] = len(sound)
                        numbers["waiting_times"]["series_failed_note"] = (
                            "failed replicas' series up to their last sound look (replicas/healthy_until), the wait "
                            "running there censored; they enter no other angle analysis")
                if notes:
                    numbers["series_note"] = "; ".join(notes)
                if data["note"] is not None:
                    numbers["note"] = data["note"]
            row["arches"][str(n_phi)] = numbers
            fd["arches"][n_phi] = data
        summary.append(row)
        figdata.append(fd)
    return summary, figdata


def ccdf_curve(km, start: float = 0.0):
    """The Kaplan-Meier survival S(t) = P(T > t) (periods) of ``km`` as the CCDF figure draws it
    (:func:`warpgran.stats.survival_steps`, with ``drawstyle="steps-post"``): returns (t, s, lower, upper)."""
    return stats.survival_steps(km.time, km.survival, km.lower, km.upper, km.last_time, start)


def _positive(x, y):
    """The points of (x, y) a log-log axis can show: both finite and > 0."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    return x[ok], y[ok]


def _line(ax, x, y, *args, **kwargs) -> bool:
    """Plot the points of (x, y) a log-log axis can show; whether there were any."""
    x, y = _positive(x, y)
    if x.size:
        ax.plot(x, y, *args, **kwargs)
    return bool(x.size)


LOG_MINOR_LABEL_DECADES = 1.5
"""Widest span (decades) of a log axis whose minor ticks get labels, at 2 and 5 only: matplotlib labels every
minor tick of an axis spanning about a decade, and 2x10^2 .. 9x10^2 then run into each other; wider axes have
enough powers of ten."""


def _readable_log_labels(axis) -> None:
    """Minor tick labels of a log axis at 2 and 5 x 10^k only, or none where it spans more than
    LOG_MINOR_LABEL_DECADES."""
    from matplotlib.ticker import FuncFormatter, LogFormatterSciNotation, NullFormatter

    lo, hi = axis.get_view_interval()
    if not (lo > 0 and hi > lo) or math.log10(hi / lo) > LOG_MINOR_LABEL_DECADES:
        axis.set_minor_formatter(NullFormatter())
        return
    full = LogFormatterSciNotation(labelOnlyBase=False, minor_thresholds=(math.inf, math.inf))
    full.set_axis(axis)

    def label(v, pos):
        mantissa = v / 10.0 ** math.floor(math.log10(v) + 1e-9)
        return full(v, pos) if round(mantissa) in (2, 5) and abs(mantissa - round(mantissa)) < 1e-6 else ""

    axis.set_minor_formatter(FuncFormatter(label))


def _finish(ax, drawn: bool, said: list, notes=(), *, xlog=True, ylog=True, legend_size=7, **labels):
    """Labels; log scales only where something was drawn (matplotlib fails, or warns, on a log axis without
    positive data); the legend where lines are labelled; the notes written into the axes (and kept in
    ``said``): in the middle of an empty axes, at the bottom of one with data."""
    ax.set(**labels)
    if drawn:
        ax.set(xscale="log" if xlog else "linear", yscale="log" if ylog else "linear")
        for axis, log in ((ax.xaxis, xlog), (ax.yaxis, ylog)):
            if log:
                _readable_log_labels(axis)
        entries = len(ax.get_legend_handles_labels()[1])
        if 0 < entries <= LEGEND_INSIDE_MAX:
            ax.legend(fontsize=legend_size, loc="best")
        elif entries:
            ax.legend(fontsize=legend_size, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    text = [n for n in notes if n]
    if text:
        said.extend(text)
        ax.text(0.5, 0.04 if drawn else 0.5, "\n".join(textwrap.fill(n, NOTE_WIDTH) for n in text), ha="center",
                va="bottom" if drawn else "center", transform=ax.transAxes, fontsize=7,
                bbox=dict(facecolor="white", alpha=0.8, linewidth=0))


def _panel_T(ens) -> tuple:
    """Indices of the first and last T for the TAMSD panels: those with an ensemble mean if any, else those
    with any arch; () if no arch is alive for T + margin at any T."""
    for least in (MIN_ARCHES_TAMSD, 1):
        k = np.flatnonzero(ens.count >= least)
        if k.size:
            return int(k[0]), int(k[-1])
    return ()


class FigureFolder:
    """The figures of one analysis, written into ``out``: ``with folder(name, ncols, size) as (axes, said)`` draws
    one (matplotlib, Agg) and saves it as ``out / name`` at ``dpi``; ``said`` collects the notes drawn into its
    axes. ``written`` lists the names written, ``notes`` {name: its notes, once each}. A figure whose drawing
    raises is closed and not listed."""

    def __init__(self, out, *, dpi: int = FIGURE_DPI):
        import matplotlib

        matplotlib.use("Agg")
        self.out, self.dpi, self.written, self.notes = Path(out), dpi, [], {}

    @contextlib.contextmanager
    def __call__(self, name: str, ncols: int = 1, size=(5, 4)):
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, ncols, figsize=size)
        said = []
        try:
            yield axes, said
            fig.tight_layout()
            # "tight": the saved area holds everything drawn (a title over axes narrowed by a legend outside
            # them ran past the figure's edge and was cut)
            fig.savefig(self.out / name, dpi=self.dpi, bbox_inches="tight")
        finally:
            plt.close(fig)  # also when drawing failed: no figure left open behind an error
        self.written.append(name)
        if said:
            self.notes[name] = list(dict.fromkeys(said))  # once each, though several panels may draw it


def _figures(figdata, out: Path, arch_sizes=None, arch_notes=()):
    """Every figure into ``out`` (``arch_sizes``: :func:`arch_size_histogram`'s counts); returns (names
    written, {name: notes drawn in its axes})."""
    figure = FigureFolder(out)
    written, figure_notes = figure.written, figure.notes

    with figure("ccdf.png", size=(7, 4.5)) as (ax, said):
        # a log axis starts above 0: at half the smallest positive observed time, S = 1 before any event
        positive = [fd["times"][fd["times"] > 0] for fd in figdata]
        start = 0.5 * min((float(p.min()) for p in positive if p.size), default=1.0)
        drawn, why, lowest = False, [], 1.0
        for fd in figdata:
            km, name = fd["km"], f"Γ={fd['gamma']:g}, L={fd['L']:g}"
            failed = f" ({fd['n_failed']} failed)" if fd.get("n_failed") else ""
            t, s, lo, hi = stats.positive_steps(*ccdf_curve(km, start))
            if not t.size:
                why.append(f"{name}: every replica unclogged at t <= {start:g}: nothing on a log axis")
                continue
            (line,) = ax.plot(t, s, drawstyle="steps-post", lw=1.2,
                              label=f"{name}: N = {km.n}, {km.n_censored} censored{failed}")
            drawn = True
            lowest = min(lowest, float(s.min()))
            band = (lo > 0) & (hi > lo)
            if band.any():
                ax.fill_between(t, np.where(band, lo, s), np.where(band, hi, s), where=band, step="post",
                                color=line.get_color(), alpha=0.2, lw=0)
            elif km.time.size:
                why.append(f"{name}: no confidence band (no unclogging with replicas left at risk after it)")
            tc = fd["times"][fd["censored"]]
            tc = tc[tc > start]
            if tc.size:  # censoring times on the curve, as lifelines marks them
                ax.plot(tc, km(tc), "+", color=line.get_color(), ms=7, mew=1.0)
            if km.n_censored == km.n:
                why.append(f"{name}: no replica unclogged (all {km.n} censored): S = 1 up to t = {km.last_time:g}")
        if drawn:
            ax.set_ylim(bottom=0.5 * lowest, top=1.3)
        if not figdata:
            why.append("no replica with an observation (all failed)")
        _finish(ax, drawn, said, why, xlabel="t (periods)", ylabel="S(t) = P(T > t)",
                title=f"Kaplan-Meier survival, {CONFIDENCE:.0%} band, + censored")

    with figure("pdf.png", size=(7, 4.5)) as (ax, said):
        drawn, why = False, []
        for fd in figdata:
            name = f"Γ={fd['gamma']:g}, L={fd['L']:g}"
            distinct = np.unique(fd["times"][~fd["censored"]]).size
            if distinct < MIN_DISTINCT_TIMES_PDF:
                why.append(f"{name}: too few distinct unclogging times for a PDF (n = {distinct}, "
                           f"need >= {MIN_DISTINCT_TIMES_PDF})")
                continue
            dens = stats.kaplan_meier_density(fd["km"], bins_per_decade=PDF_BINS_PER_DECADE, period=PERIOD)
            ok = (dens.density > 0) & (dens.centres > 0)
            if not ok.any():
                continue
            (line,) = ax.plot(dens.centres[ok], dens.density[ok], "-", lw=1.0, label=f"{name}: total {dens.mass:.3g}")
            drawn = True
            # a bar down to ~0 has no place on a log axis: the points too uncertain for one are drawn open
            bars = ok & (dens.standard_error <= PDF_BAR_MAX_RELATIVE_ERROR * dens.density)
            vague = ok & ~bars
            c = line.get_color()
            if bars.any():
                ax.errorbar(dens.centres[bars], dens.density[bars], yerr=dens.standard_error[bars], fmt="o", ms=3,
                            color=c, ecolor=c, elinewidth=0.8)
            if vague.any():
                ax.plot(dens.centres[vague], dens.density[vague], "o", ms=4, mfc="none", color=c)
                why.append(f"open markers: relative error > {PDF_BAR_MAX_RELATIVE_ERROR:.0%} (no error bar)")
        if not figdata:
            why.append("no replica with an observation (all failed)")
        _finish(ax, drawn, said, list(dict.fromkeys(why)), xlabel="t (periods)", ylabel="p(t) = -ΔS/Δt (1/period)",
                title="Kaplan-Meier density (total 1 - S(t_last): < 1 when censored)\n"
                      "log bins >= 1 period, edges at whole periods + 1/2")

    with figure("arch_sizes.png") as (ax, said):
        hist = arch_sizes or {}
        n_L = max(1, len(hist))
        for j, (L, counts) in enumerate(hist.items()):
            total = sum(counts.values())
            x = np.array(list(counts), dtype=np.float64) + (j - 0.5 * (n_L - 1)) * 0.8 / n_L
            ax.bar(x, np.array(list(counts.values())) / total, width=0.8 / n_L,
                   label=f"L = {L:g} ({total} states)")
        if hist:
            ax.set_xticks(sorted({k for c in hist.values() for k in c}))
        _finish(ax, bool(hist), said, list(arch_notes or []) + ([] if hist else ["no clogged state"]),
                xlog=False, ylog=False, xlabel="N_φ = arch size - 2", ylabel="fraction of clogged states",
                title="arch sizes (one per clogged state)")

    for fd in figdata:
        for n_phi, d in fd["arches"].items():
            tag = f"gamma{fd['gamma']:g}_L{fd['L']:g}_nphi{n_phi}"
            if d.get("waiting_times") and d["waiting_times"].get("psi"):  # no waits: the numbers say why
                from .waiting_times import draw as draw_waits

                with figure(f"waiting_times_{tag}.png", ncols=2, size=(10.0, 4.2)) as (axes, said):
                    said += draw_waits(d["waiting_times"], axes, title=f"waits between reconfigurations, "
                                       f"Γ={fd['gamma']:g}, L={fd['L']:g}, N_φ={n_phi}")
            ens = d["ens"]
            labels = dict(xlabel="Δ (periods)", ylabel="δ²(Δ,T)")

            with figure(f"tamsd_{tag}.png", ncols=2, size=(9, 4)) as (axes, said):
                ks = _panel_T(ens) if ens is not None else ()
                for j, ax in enumerate(axes):
                    if not ks:
                        _finish(ax, False, said, [d["note"] or "no arch alive for T + margin at any T of the grid"],
                                **labels)
                        continue
                    k = ks[j]
                    drawn = False
                    for r in ens.delta2[k][:SINGLE_ARCH_CURVES]:
                        drawn |= _line(ax, ens.lags, r, color="0.6", lw=0.6)
                    why = []
                    if ens.count[k] >= MIN_ARCHES_TAMSD:
                        drawn |= _line(ax, ens.lags, ens.mean[k], "r^-", ms=4, label="⟨δ²⟩")
                    else:
                        why.append(f"too few arches for a TAMSD (n = {ens.count[k]}, need >= {MIN_ARCHES_TAMSD})")
                    if not drawn:
                        why.append(f"no positive δ² at T = {ens.T[k]} ({int((ens.lags < ens.T[k] / 2).sum())} lags "
                                   "< T/2): arches that did not move?")
                    _finish(ax, drawn, said, why, title=f"T = {ens.T[k]}, N = {ens.count[k]}", **labels)

            with figure(f"tamsd_vs_T_{tag}.png") as (ax, said):
                drawn, why = False, []
                if ens is None:
                    why.append(d["note"])
                else:
                    # only the T whose ensemble has a mean (the fit of alpha_tamsd uses the same T)
                    enough = ens.count >= MIN_ARCHES_TAMSD
                    for lag in ens.lags[::3]:
                        col = ens.mean[:, np.searchsorted(ens.lags, lag)]
                        drawn |= _line(ax, ens.T[enough], col[enough], "o-", ms=3, label=f"Δ={lag}")
                    if not enough.any():
                        why.append(f"too few arches for a TAMSD at any T (n = {ens.count.max()}, "
                                   f"need >= {MIN_ARCHES_TAMSD})")
                    elif not drawn:
                        why.append("no positive ⟨δ²⟩ at any T: arches that did not move?")
                _finish(ax, drawn, said, why, legend_size=6, xlabel="T (periods)", ylabel="⟨δ²(Δ,T)⟩",
                        title="TAMSD against T")

            with figure(f"eb_{tag}.png", ncols=2, size=(9, 4)) as (axes, said):
                xi_labels = dict(xlabel="ξ = δ²/⟨δ²⟩", ylabel="φ(ξ)")
                eb_labels = dict(xlabel="Δ/T", ylabel="EB")
                if ens is None:
                    _finish(axes[0], False, said, [d["note"]], xlog=False, ylog=False, **xi_labels)
                    _finish(axes[1], False, said, [d["note"]], ylog=False, **eb_labels)
                else:
                    centres, xi, eb = d["centres"], d["xi"], d["eb"]
                    have = [k for k in range(len(xi)) if np.isfinite(xi[k]).any()]
                    if have:
                        k = min(have, key=lambda k: abs(math.log(centres[k] / XI_RATIO)))
                        c, dens = stats.xi_distribution(xi[k][np.isfinite(xi[k])])
                        axes[0].plot(c, dens, "k-", label="data")
                        if d["model"] is not None:
                            cx, dx, sx = d["model"]["xi"]
                            axes[0].plot(cx, dx, "b--", lw=1, label="CTRW like the data (independent)")
                            axes[0].plot(*d["model"]["ml"], "r:", lw=1,
                                         label=f"Mittag-Leffler, α = {d['model']['alpha']:.2f} (Δ/T → 0)")
                        _finish(axes[0], True, said, xlog=False, ylog=False, title=f"Δ/T ≈ {centres[k]:.2g}",
                                legend_size=6, **xi_labels)
                    else:
                        _finish(axes[0], False, said, [f"no ξ: no (Δ, T) with >= {MIN_ARCHES_TAMSD} arches that "
                                                       "moved"], xlog=False, ylog=False, **xi_labels)
                    ok = np.isfinite(eb)
                    why = [] if ok.any() else [f"no EB: no (Δ, T) with >= {MIN_ARCHES_TAMSD} arches that moved"]
                    if ok.any():
                        axes[1].plot(centres[ok], eb[ok], "bo-", label="data")
                    if d["model"] is not None:
                        for jumps, style in (("independent", "k--"), ("common", "g-.")):
                            ref = d["model"][jumps]
                            good = np.isfinite(ref.eb)
                            axes[1].plot(ref.centres[good], ref.eb[good], style, lw=1,
                                         label=f"CTRW like the data, jumps {jumps}")
                            if jumps == "independent":
                                spread = np.where(np.isfinite(ref.eb_spread), ref.eb_spread, 0.0)[good]
                                axes[1].fill_between(ref.centres[good], ref.eb[good] - spread, ref.eb[good] + spread,
                                                     color="0.8", alpha=0.6, label="± one ensemble's scatter")
                        # Delta/T -> 0: EB(alpha) of one walk, which common jump times keep; N_phi independent
                        # angles divide it by N_phi
                        axes[1].axhline(d["model"]["limit"], color="0.5", ls=":",
                                        label="Δ/T → 0, one angle or common jumps")
                        if n_phi > 1:
                            axes[1].axhline(d["model"]["limit"] / n_phi, color="0.5", ls="--", lw=0.8,
                                            label=f"Δ/T → 0, {n_phi} independent angles")
                    elif ok.any():
                        why.append(d["model_note"])
                    _finish(axes[1], bool(ok.any()), said, why, ylog=False, **eb_labels)

            with figure(f"xi_by_T_{tag}.png") as (ax, said):
                # phi(xi) at each T on its own (the pooled one is in eb_*.png): xi = delta_i^2 / <delta^2> at the
                # lag nearest XI_RATIO T, over the arches alive for T + margin
                drawn, why = False, []
                if ens is None:
                    why.append(d["note"])
                else:
                    for k, T in enumerate(ens.T):
                        rows = ens.delta2[k]
                        j = int(np.argmin(np.abs(ens.lags - XI_RATIO * T)))
                        col = rows[:, j] if len(rows) else np.zeros(0)
                        col = col[np.isfinite(col)]
                        if col.size < MIN_ARCHES_TAMSD or not col.mean() > 0:
                            continue
                        c, dens = stats.xi_distribution(col / col.mean())
                        ax.plot(c, dens, "-", lw=1, label=f"T = {T} (N = {col.size}, Δ = {ens.lags[j]})")
                        drawn = True
                    if not drawn:
                        why.append(f"no T with >= {MIN_ARCHES_TAMSD} arches that moved")
                _finish(ax, drawn, said, why, xlog=False, ylog=False, legend_size=6, xlabel="ξ = δ²/⟨δ²⟩",
                        ylabel="φ(ξ)", title=f"φ(ξ) per T, Δ ≈ {XI_RATIO:g} T")

            with figure(f"angles_{tag}.png", ncols=min(SHOWN_ARCHES, max(1, len(d["series"]))),
                        size=(3.2 * min(SHOWN_ARCHES, max(1, len(d["series"]))), 3.4)) as (axes, said):
                axes = np.atleast_1d(axes)
                longest = sorted(range(len(d["series"])), key=lambda i: -len(d["series"][i]))[:SHOWN_ARCHES]
                for ax, i in zip(axes, longest):
                    x = np.asarray(d["series"][i], dtype=np.float64)
                    for j in range(x.shape[1]):
                        ax.plot(np.arange(len(x)), x[:, j] - x[0, j], lw=0.8, label=f"φ_{j + 1}")
                    _finish(ax, len(x) > 1, said, [] if len(x) > 1 else ["one frame only"], xlog=False,
                            ylog=False, legend_size=6, xlabel="t (periods)", ylabel="φ_i(t) - φ_i(0) (deg)",
                            title=f"arch {i} ({len(x)} frames)")
                if not longest:
                    _finish(axes[0], False, said, [d["note"] or "no usable angle series"], xlog=False, ylog=False,
                            xlabel="t (periods)", ylabel="φ_i(t) - φ_i(0) (deg)")

            with figure(f"msd_{tag}.png") as (ax, said):
                drawn, why = False, []
                if d["series"]:
                    t, msd, _ = stats.ensemble_msd(d["series"])
                    drawn = _line(ax, t[1:], msd[1:], "b-")
                    if drawn and d.get("msd_fit_range"):
                        ax.axvspan(*d["msd_fit_range"], color="0.85", zorder=0,
                                   label="α fit, t = {}-{}".format(*d["msd_fit_range"]))
                    if not drawn:
                        why.append(f"no positive MSD at t >= 1: the longest series has {len(t)} frames (a MSD needs "
                                   ">= 2), or the arches did not move")
                else:
                    why.append(d["note"])
                _finish(ax, drawn, said, why, xlabel="t (periods)", ylabel="⟨φ²(t)⟩ (deg²)",
                        title="ensemble MSD")
    return written, figure_notes


def _fmt(v, spec: str) -> str:
    """``v`` formatted, or "-" where there is no number (None, NaN, inf)."""
    return format(v, spec) if v is not None and np.isfinite(v) else "-"


def _table(summary) -> str:
    """summary.txt: a row per (group, N_phi); whitespace-separated columns with no blank inside one (``cens``
    every censored observation, the ``failed`` ones among them or left out, see :func:`summarize`; median
    and its interval, RMST +- se up to tau, the plain mean of the unclogged), "-" where there is no number."""
    lines = [f"{'Gamma':>6} {'L':>5} {'n':>6} {'cens':>5} {'failed':>6} {'median_t':>9} {'median_95%CI':>17} "
             f"{'RMST±se':>17} {'tau':>8} {'mean_uncl':>10} {'N_phi':>5} {'alpha_TAMSD':>14} {'alpha_MSD':>14} "
             f"{'EB(0.1-0.4)':>11}"]
    for row in summary:
        ci = row.get("median_ci") or [None, None]
        ci_text = f"[{_fmt(ci[0], '.4g')},{_fmt(ci[1], '.4g')}]"
        rmst = row.get("restricted_mean_unclog_time")
        rmst_text = (f"{_fmt(rmst, '.4g')}±{_fmt(row.get('restricted_mean_se'), '.2g')}"
                     if _fmt(rmst, ".4g") != "-" else "-")
        arches = row["arches"] or {"-": {}}
        for n_phi, a in arches.items():
            def pm(key):
                v = a.get(key)
                return f"{v:.3f}±{_fmt(a.get(key + '_err'), '.3f')}" if _fmt(v, ".3f") != "-" else "-"

            lines.append(f"{row['gamma']:6g} {row['outlet_width']:5g} {row['n']:6d} {row['n_censored']:5d} "
                         f"{row.get('n_failed', 0):6d} "
                         f"{_fmt(row['median_unclog_time'], '.4g'):>9} {ci_text:>17} {rmst_text:>17} "
                         f"{_fmt(row.get('restricted_mean_tmax'), '.4g'):>8} "
                         f"{_fmt(row.get('mean_unclogged'), '.4g'):>10} "
                         f"{n_phi:>5} {pm('alpha_tamsd'):>14} {pm('alpha_msd'):>14} "
                         f"{_fmt(a.get('eb_0.1_0.4'), '.3g'):>11}")
    return "\n".join(lines) + "\n"


def json_ready(v):
    """``v`` with numpy scalars and arrays as Python values and every NaN or inf as None (JSON null)."""
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [json_ready(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return json_ready(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def analyze(path, out_dir, *, margin: int = 100, reference_batches: int = 8, seed: int = 0, results=None,
            msd_range=MSD_RANGE, lags=(), waiting_times: bool = False, log=None, workers: int | None = 1) -> dict:
    """Write summary.json and summary.txt, then the figures, for a results file, or for several (one ensemble
    made in parts with disjoint fill seeds, :func:`warpgran.io.read_ensemble`: replicas a run left running at
    its ``--time-limit`` count as right-censored at the periods they had run), into ``out_dir``; ``results``:
    the ensemble already read from ``path``; ``lags``: Delta (periods) at which <delta^2>(T) is reported
    (``tamsd_at_lags``); ``msd_range``: frames (periods) of the alpha_msd fit, the
    paper's T = 1500-50000 by default (each ensemble states the range it used in ``msd_fit_range``);
    ``waiting_times``: the waits between reconfigurations too (:func:`summarize`), a figure per ensemble;
    ``log``: a callable given one line at each stage (each group and arch size, the figures), or None;
    ``workers``: the waiting times' jump detection's processes (:func:`summarize`).

    summary.json is written twice: first with the numbers (``figures`` empty, ``figures_note`` saying they
    are to come), so that no figure can cost them, then with the figures written and the notes drawn in them
    (``figure_notes``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = read_ensemble(path) if results is None else results
    summary, figdata = summarize(results, margin=margin, reference_batches=reference_batches,
                                 rng=np.random.default_rng(seed),
                                 msd_range=msd_range, lags=lags, waiting_times=waiting_times, log=log,
                                 workers=workers)
    sizes, size_notes = arch_size_histogram(results["replicas"])
    doc = {"source": ", ".join(results["attrs"]["sources"]), "margin_periods": margin,
           "eb_ratio_range": list(EB_RATIOS), "eb_ratio_edges": EB_RATIO_EDGES,
           "msd_range": [int(msd_range[0]), int(msd_range[1])],
           "collapse_frame": "dropped: the frames of an unclogged replica's angle series at or after its "
                             "unclogging time (the last one, in which the collapse was detected) are no part of "
                             "the arch's series",
           "groups": [json_ready(r) for r in summary],
           "arch_sizes": {f"{L:g}": {str(k): v for k, v in c.items()} for L, c in sizes.items()},
           "arch_sizes_share_nphi_3_5": {f"{L:g}": sum(v for k, v in c.items()
                                                       if ARCH_SIZE_MAIN[0] <= k <= ARCH_SIZE_MAIN[1])
                                         / sum(c.values()) for L, c in sizes.items()},
           "arch_sizes_method": "N_phi = arch_size - 2, one count per clogged state (fill seed, L), not per "
                                "(state, Gamma) replica",
           "figures": [], "figures_note": "not written yet: the numbers come first, the figures after them"}
    if size_notes or not sizes:
        doc["arch_sizes_note"] = "; ".join(size_notes) or "no clogged state"
    left = int(results["attrs"].get("left_running", 0) or 0)
    if left:  # a merge --allow-running: the replicas still running (the longest so far) are not in it
        doc["left_running"] = left
        doc["left_running_note"] = (f"{left} replicas still running in the parts' checkpoints were left out of this "
                                    "merged file (warpgran merge --allow-running): they are the longest so far, so "
                                    "the unclogging times here are biased short; analyse the parts themselves "
                                    "(warpgran analyze DIR), which count them as censored")
    doc = json_ready(doc)

    def write_summary():
        # allow_nan=False: strict JSON; _json has made every non-finite number null
        write_whole(out / "summary.json", json.dumps(doc, indent=1, allow_nan=False))

    write_summary()
    table = _table(summary)
    write_whole(out / "summary.txt", table)
    if log is not None:
        log(f"numbers in {out / 'summary.json'}; drawing the figures")
    figures, figure_notes = _figures(figdata, out, sizes, size_notes)
    del doc["figures_note"]
    doc.update(figures=figures, figure_notes=figure_notes)
    write_summary()
    return {"summary": doc, "table": table}
