"""The paper's figures and numbers from a results file (``warpgran analyze RESULTS.h5 --out DIR``).

Per (Gamma, L) group of replicas: unclogging-time CCDF (Fig. 1b) and PDF (Fig. 5); per group and arch size
N_phi with angle series: TAMSDs of single arches with their ensemble mean (Fig. 3a-d), <delta^2> against T at
fixed Delta (Fig. 3e-f), phi(xi) and EB against Delta/T beside the finite-T CTRW and the Delta/T -> 0 limit
(Fig. 4), the ensemble MSD (SI Fig. 2). ``summary.json`` and ``summary.txt`` hold the numbers SPEC §6 lists.
matplotlib is imported lazily (Agg backend: no display needed).

The numbers are written before the figures, so that a figure can never cost them. A small or odd ensemble
(few arches, short series, everything censored, ...) never stops the analysis: a number that cannot be
estimated is null in summary.json with its reason in the sibling key ``<key>_note``, an error estimate is
null rather than 0 where it would measure nothing, and a figure that has too little to draw says so in its
axes (the notes drawn are listed in summary.json's ``figure_notes``).
"""

import contextlib
import json
import math
import os
import textwrap
from pathlib import Path

import numpy as np

from . import stats
from .io import read_ensemble

__all__ = ["analyze", "summarize"]

EB_RATIOS = (0.1, 0.4)
"""Delta/T range of the reported EB (the paper's plateau)."""

EB_RATIO_EDGES = np.geomspace(1e-3, 0.5, 13)
"""Bins of Delta/T in which xi is pooled for EB and phi(xi); lags stop below T/2, hence the last edge."""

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
"""Latest first frame (periods) of the ensemble-MSD fit, which starts at a tenth of the first T."""

MIN_DISTINCT_TIMES_PDF = 2
"""Fewest distinct positive unclogging times for a log-binned PDF: equal times have no spread to bin (their
one bin would be 1e-12 t wide, a spike of density 1e12 / t)."""

SINGLE_ARCH_CURVES = 40
"""Single-arch TAMSDs drawn in grey behind the mean (more only hide each other)."""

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
    """Why a bootstrap error came back NaN (the rule is :func:`warpgran.stats._bootstrap`'s)."""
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


_FIT_KEYS = ("eb_0.1_0.4", "alpha_tamsd", "alpha_tamsd_err", "alpha_msd", "alpha_msd_err")


def _arch_analysis(series, lifetimes, margin, rng, walkers):
    """The numbers of one ensemble of arches (one N_phi of one group): EB on the plateau, alpha from both fits
    with bootstrap errors, the CTRW beside the data; and the data for its figures (``note``: why there is no
    TAMSD at all, None where there is one)."""
    out = {"n_arches": len(series)}
    data = {"series": series, "ens": None, "note": None, "model": None, "model_note": None}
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
    ens = stats.ensemble_tamsd(series, lifetimes, Ts, lags, margin=margin)
    centres, eb, xi = stats.eb_by_ratio(ens, EB_RATIO_EDGES)
    data.update(ens=ens, centres=centres, eb=eb, xi=xi, lags=lags, Ts=Ts)

    sel = (centres >= EB_RATIOS[0]) & (centres <= EB_RATIOS[1]) & np.isfinite(eb)
    if sel.any():
        out["eb_0.1_0.4"] = float(np.mean(eb[sel]))
    else:
        _null(out, "eb_0.1_0.4", f"no (Delta, T) with Delta/T in {EB_RATIOS[0]}-{EB_RATIOS[1]} and >= "
                                 f"{MIN_ARCHES_TAMSD} arches that moved (most arches at a T: {ens.count.max()})")

    # alpha from <delta^2> against T at one small lag, over the T whose ensemble has enough arches (a T held by
    # one arch would weigh that arch's noise as much as a whole ensemble)
    fit_lag = int(lags[min(np.searchsorted(lags, max(1, Ts[0] // 10)), lags.size - 1)])
    out["alpha_tamsd_lag"] = fit_lag
    col = ens.mean[:, int(np.searchsorted(lags, fit_lag))]
    fit_T = Ts[(ens.count >= MIN_ARCHES_TAMSD) & np.isfinite(col) & (col > 0)]
    if fit_T.size < MIN_FIT_POINTS:
        why = (f"too few T for a fit at Delta = {fit_lag}: {fit_T.size} with >= {MIN_ARCHES_TAMSD} arches and a "
               f"positive <delta^2>, need >= {MIN_FIT_POINTS}")
        _null(out, "alpha_tamsd", why)
        _null(out, "alpha_tamsd_err", why)
    else:
        try:
            a_t, e_t = stats.fit_alpha_tamsd(series, lifetimes, fit_T, fit_lag, margin=margin,
                                             resamples=FIT_RESAMPLES, rng=rng)
            failed = None
        except (ValueError, np.linalg.LinAlgError) as e:
            a_t, e_t, failed = math.nan, math.nan, f"the fit failed: {e}"
        _set_fit(out, "alpha_tamsd", a_t, e_t, failed, len(series))

    t_range = (min(MSD_FIT_START_MAX, max(1, int(Ts[0]) // 10)), int(Ts[-1]))
    t, msd, _ = stats.ensemble_msd(series)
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

    finite_eb = np.isfinite(eb)
    if not (np.isfinite(a_m) and 0.0 < a_m < 1.0):
        data["model_note"] = ("no CTRW model: it needs 0 < alpha_msd < 1, alpha_msd = "
                              + (f"{a_m:.3g}" if np.isfinite(a_m) else "none"))
    elif not finite_eb.any():
        data["model_note"] = "no CTRW model: no EB of the data to set it beside"
    else:
        model_ratios = centres[finite_eb]
        data["model"] = (model_ratios, stats.ctrw_eb(a_m, float(Ts[-1]), model_ratios, walkers=walkers, rng=rng),
                         stats.eb_limit(a_m))
        out["eb_ctrw_same_T"] = {f"{r:.3g}": float(v) for r, v in zip(*data["model"][:2])}
        out["eb_limit"] = data["model"][2]
    if data["model"] is None:
        _null(out, "eb_ctrw_same_T", data["model_note"])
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


def summarize(results: dict, *, margin: int = 100, walkers: int = 2000, rng=None):
    """Numbers per (Gamma, L) group (and per N_phi for the angle analyses), with the data for the figures.

    A group of failed replicas only is a row with n = 0 and a note (and no figure data); replicas with no
    finite time are left out (``n_invalid``)."""
    rng = np.random.default_rng(0) if rng is None else rng
    rep = results["replicas"]
    summary, figdata = [], []
    failed_all = rep["failed"].astype(bool) if "failed" in rep else np.zeros(len(rep["gamma"]), dtype=bool)
    running_all = rep["running"].astype(bool) if "running" in rep else np.zeros(len(rep["gamma"]), dtype=bool)
    for gamma, L, idx in _groups(rep):
        # replicas stopped by the numerical watch are no observation (neither unclogged nor censored)
        n_failed = int(failed_all[idx].sum())
        idx = idx[~failed_all[idx]]
        censored = rep["censored"].astype(bool)
        observed = np.where(censored[idx], rep["t_max"][idx], rep["unclog_time"][idx])
        valid = np.isfinite(observed) & (observed >= 0)
        n_invalid = int((~valid).sum())
        idx = idx[valid]
        row = {"gamma": gamma, "outlet_width": L, "n": int(idx.size), "n_censored": int(censored[idx].sum()),
               "n_failed": n_failed, "n_running": int(running_all[idx].sum())}
        if n_invalid:
            row["n_invalid"] = n_invalid
            row["n_invalid_note"] = "left out: neither a finite unclogging time nor a finite t_max"
        if idx.size == 0:
            why = ("every replica failed (stopped by the numerical watch): no observation" if n_failed
                   else "no replica with a finite time")
            row["note"] = why
            for key in ("mean_unclog_time", "median_unclog_time"):
                _null(row, key, why)
            row["quantiles_unclog_time"] = {f"{q:g}": None for q in (0.1, 0.25, 0.5, 0.75, 0.9)}
            row["quantiles_unclog_time_note"] = why
            row["arches"] = {}
            summary.append(row)
            continue
        t = rep["unclog_time"][idx]
        cens = censored[idx]
        times = np.where(cens, rep["t_max"][idx], t)
        km = stats.kaplan_meier(times, cens)
        n, n_cens = int(idx.size), int(cens.sum())
        row.update(mean_unclog_time=float(np.mean(t[~cens])) if (~cens).any() else None,
                   mean_censoring="mean over unclogged replicas only (censored ones left out: a lower bound)")
        if row["mean_unclog_time"] is None:
            row["mean_unclog_time_note"] = f"no replica unclogged (all {n} censored)"
        median = km.median()
        row["median_unclog_time"] = median if np.isfinite(median) else None
        row["median_method"] = "Kaplan-Meier (censoring handled)"
        if row["median_unclog_time"] is None:
            row["median_unclog_time_note"] = "median " + _not_reached(0.5, n, n_cens)
        quantiles = {f"{q:g}": km.quantile(q) for q in (0.1, 0.25, 0.5, 0.75, 0.9)}
        row["quantiles_unclog_time"] = {k: (v if np.isfinite(v) else None) for k, v in quantiles.items()}
        missing = [k for k, v in row["quantiles_unclog_time"].items() if v is None]
        if missing:
            row["quantiles_unclog_time_note"] = f"quantiles {', '.join(missing)} " + _not_reached(
                float(missing[0]), n, n_cens)
        row["arches"] = {}
        fd = {"gamma": gamma, "L": L, "times": times, "censored": cens, "km": km, "arches": {}}
        with_series = [i for i in idx if int(i) in results["series"]]
        sizes = sorted({int(rep["arch_size"][i]) - 2 for i in with_series})
        for n_phi in sizes:
            rows = np.array([i for i in with_series if int(rep["arch_size"][i]) - 2 == n_phi], dtype=np.int64)
            raw = [results["series"][int(i)] for i in rows]
            if n_phi < 1:
                # an arch of fewer than 3 grains has no inner angle: nothing to analyse
                grains = f"{n_phi + 2} grain" + ("s" if n_phi + 2 != 1 else "")
                why = f"N_phi = {n_phi}: an arch of {grains} has no angle to follow"
                numbers = {"n_arches": len(raw), "note": why}
                for key in _FIT_KEYS:
                    _null(numbers, key, why)
                data = {"series": [], "ens": None, "note": why, "model": None, "model_note": None}
            else:
                series, kept, notes = _usable_series(raw, n_phi)
                rows = rows[kept]
                life = np.where(censored[rows], rep["t_max"][rows], rep["unclog_time"][rows])
                numbers, data = _arch_analysis(series, life, margin, rng, walkers)
                if notes:
                    numbers["series_note"] = "; ".join(notes)
                if data["note"] is not None:
                    numbers["note"] = data["note"]
            row["arches"][str(n_phi)] = numbers
            fd["arches"][n_phi] = data
        summary.append(row)
        figdata.append(fd)
    return summary, figdata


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


def _finish(ax, drawn: bool, said: list, notes=(), *, xlog=True, ylog=True, legend_size=7, **labels):
    """Labels; log scales only where something was drawn (matplotlib fails, or warns, on a log axis without
    positive data); the legend where lines are labelled; the notes written into the axes (and kept in
    ``said``): in the middle of an empty axes, at the bottom of one with data."""
    ax.set(**labels)
    if drawn:
        ax.set(xscale="log" if xlog else "linear", yscale="log" if ylog else "linear")
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=legend_size)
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


def _figures(figdata, out: Path):
    """Every figure into ``out``; returns (names written, {name: notes drawn in its axes})."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written, figure_notes = [], {}

    @contextlib.contextmanager
    def figure(name, ncols=1, size=(5, 4)):
        fig, axes = plt.subplots(1, ncols, figsize=size)
        said = []
        try:
            yield axes, said
            fig.tight_layout()
            fig.savefig(out / name, dpi=FIGURE_DPI)
        finally:
            plt.close(fig)  # also when drawing failed: no figure left open behind an error
        written.append(name)
        if said:
            figure_notes[name] = list(dict.fromkeys(said))  # once each, though several panels may draw it

    with figure("ccdf.png") as (ax, said):
        drawn = False
        for fd in figdata:
            t = fd["times"][~fd["censored"]]
            if not (t > 0).any():
                continue
            tau, p = stats.ccdf(t)
            drawn |= _line(ax, tau, p, drawstyle="steps-post", label=f"Γ={fd['gamma']:g}, L={fd['L']:g} (measured)")
            km = fd["km"]
            keep = km.time > 0
            ax.fill_between(km.time[keep], km.lower[keep], km.upper[keep], step="post", alpha=0.25)
        _finish(ax, drawn, said, [] if drawn else ["no unclogged replica yet (all censored, running or failed)"],
                xlabel="t (periods)", ylabel="P(t ≥ τ)", title="CCDF (band: Kaplan-Meier 95 %)")

    with figure("pdf.png") as (ax, said):
        drawn, why = False, []
        for fd in figdata:
            label = f"Γ={fd['gamma']:g}, L={fd['L']:g}"
            t = fd["times"][~fd["censored"]]
            distinct = np.unique(t[t > 0]).size
            if distinct < MIN_DISTINCT_TIMES_PDF:
                why.append(f"{label}: too few distinct unclogging times for a PDF (n = {distinct}, "
                           f"need >= {MIN_DISTINCT_TIMES_PDF})")
                continue
            c, d, n, _ = stats.log_binned_pdf(t)
            drawn |= _line(ax, c[n > 0], d[n > 0], "o-", ms=3, label=label)
        if not figdata:
            why.append("no replica with an observation (all failed)")
        _finish(ax, drawn, said, why, xlabel="t (periods)", ylabel="p(t)", title="PDF, log bins")

    for fd in figdata:
        for n_phi, d in fd["arches"].items():
            tag = f"gamma{fd['gamma']:g}_L{fd['L']:g}_nphi{n_phi}"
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
                        axes[0].plot(c, dens, "k-")
                        _finish(axes[0], True, said, xlog=False, ylog=False, title=f"Δ/T ≈ {centres[k]:.2g}",
                                **xi_labels)
                    else:
                        _finish(axes[0], False, said, [f"no ξ: no (Δ, T) with >= {MIN_ARCHES_TAMSD} arches that "
                                                       "moved"], xlog=False, ylog=False, **xi_labels)
                    ok = np.isfinite(eb)
                    why = [] if ok.any() else [f"no EB: no (Δ, T) with >= {MIN_ARCHES_TAMSD} arches that moved"]
                    if ok.any():
                        axes[1].plot(centres[ok], eb[ok], "bo-", label="data")
                    if d["model"] is not None:
                        r, eb_model, limit = d["model"]
                        axes[1].plot(r, eb_model, "k--", label="CTRW, same T and α")
                        axes[1].axhline(limit, color="0.5", ls=":", label="Δ/T → 0 limit")
                    elif ok.any():
                        why.append(d["model_note"])
                    _finish(axes[1], bool(ok.any()), said, why, ylog=False, **eb_labels)

            with figure(f"msd_{tag}.png") as (ax, said):
                drawn, why = False, []
                if d["series"]:
                    t, msd, _ = stats.ensemble_msd(d["series"])
                    drawn = _line(ax, t[1:], msd[1:], "b-")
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
    lines = [f"{'Gamma':>6} {'L':>5} {'n':>6} {'cens':>5} {'mean t':>10} {'median t':>10} {'N_phi':>5} "
             f"{'alpha_TAMSD':>14} {'alpha_MSD':>14} {'EB(0.1-0.4)':>11}"]
    for row in summary:
        arches = row["arches"] or {"-": {}}
        for n_phi, a in arches.items():
            def pm(key):
                v = a.get(key)
                return f"{v:.3f}±{_fmt(a.get(key + '_err'), '.3f')}" if _fmt(v, ".3f") != "-" else "-"

            lines.append(f"{row['gamma']:6g} {row['outlet_width']:5g} {row['n']:6d} {row['n_censored']:5d} "
                         f"{_fmt(row['mean_unclog_time'], '.4g'):>10} {_fmt(row['median_unclog_time'], '.4g'):>10} "
                         f"{n_phi:>5} {pm('alpha_tamsd'):>14} {pm('alpha_msd'):>14} "
                         f"{_fmt(a.get('eb_0.1_0.4'), '.3g'):>11}")
    return "\n".join(lines) + "\n"


def _json(v):
    """``v`` with numpy scalars and arrays as Python values and every NaN or inf as None (JSON null)."""
    if isinstance(v, dict):
        return {k: _json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_json(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return _json(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _write_text(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (a temporary name beside it, renamed): a kill leaves no half file."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def analyze(path, out_dir, *, margin: int = 100, walkers: int = 2000, seed: int = 0, results=None) -> dict:
    """Write summary.json and summary.txt, then the figures, for a results file, or for several (one ensemble
    made in parts with disjoint fill seeds, :func:`warpgran.io.read_ensemble`: replicas a run left running at
    its ``--time-limit`` count as right-censored at the periods they had run), into ``out_dir``; ``results``:
    the ensemble already read from ``path``.

    summary.json is written twice: first with the numbers (``figures`` empty, ``figures_note`` saying they
    are to come), so that no figure can cost them, then with the figures written and the notes drawn in them
    (``figure_notes``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = read_ensemble(path) if results is None else results
    summary, figdata = summarize(results, margin=margin, walkers=walkers, rng=np.random.default_rng(seed))
    doc = {"source": ", ".join(results["attrs"]["sources"]), "margin_periods": margin,
           "eb_ratio_range": list(EB_RATIOS), "groups": [_json(r) for r in summary], "figures": [],
           "figures_note": "not written yet: the numbers come first, the figures after them"}

    def write_summary():
        # allow_nan=False: strict JSON; _json has made every non-finite number null
        _write_text(out / "summary.json", json.dumps(doc, indent=1, allow_nan=False))

    write_summary()
    table = _table(summary)
    _write_text(out / "summary.txt", table)
    figures, figure_notes = _figures(figdata, out)
    del doc["figures_note"]
    doc.update(figures=figures, figure_notes=figure_notes)
    write_summary()
    return {"summary": doc, "table": table}
