"""The paper's figures and numbers from a results file (``warpgran analyze RESULTS.h5 --out DIR``).

Per (Gamma, L) group of replicas: unclogging-time CCDF (Fig. 1b) and PDF (Fig. 5); per group and arch size
N_phi with angle series: TAMSDs of single arches with their ensemble mean (Fig. 3a-d), <delta^2> against T at
fixed Delta (Fig. 3e-f), phi(xi) and EB against Delta/T beside the finite-T CTRW and the Delta/T -> 0 limit
(Fig. 4), the ensemble MSD (SI Fig. 2). ``summary.json`` and ``summary.txt`` hold the numbers SPEC §6 lists.
matplotlib is imported lazily (Agg backend: no display needed).
"""

import json
import math
from pathlib import Path

import numpy as np

from . import stats
from .io import read_ensemble

__all__ = ["analyze", "summarize"]

EB_RATIOS = (0.1, 0.4)
"""Delta/T range of the reported EB (the paper's plateau)."""


def _groups(rep):
    keys = sorted(set(zip(rep["gamma"].tolist(), rep["outlet_width"].tolist())))
    return [(g, L, np.flatnonzero((rep["gamma"] == g) & (rep["outlet_width"] == L))) for g, L in keys]


def _grid(n_frames: int, margin: int):
    """Measurement times T (10 log-spaced, from 15 margin up to the longest usable series) and lags (15
    log-spaced, 1 .. T_max / 2)."""
    t_hi = n_frames - 1 - margin
    t_lo = min(15 * margin, max(2, t_hi // 10))
    if t_hi <= t_lo:
        return np.array([], dtype=np.int64), np.array([], dtype=np.int64)
    Ts = np.unique(np.round(np.geomspace(t_lo, t_hi, 10)).astype(np.int64))
    lags = np.unique(np.round(np.geomspace(1, max(1, Ts[-1] // 2), 15)).astype(np.int64))
    return Ts, lags


def _arch_analysis(series, lifetimes, margin, rng, walkers):
    lengths = [len(x) for x in series]
    Ts, lags = _grid(max(lengths), margin)
    out = {"n_arches": len(series)}
    if Ts.size < 2:
        return out, None
    ens = stats.ensemble_tamsd(series, lifetimes, Ts, lags, margin=margin)
    edges = np.geomspace(1e-3, 0.5, 13)
    centres, eb, xi = stats.eb_by_ratio(ens, edges)
    sel = (centres >= EB_RATIOS[0]) & (centres <= EB_RATIOS[1]) & np.isfinite(eb)
    out["eb_0.1_0.4"] = float(np.mean(eb[sel])) if sel.any() else None
    fit_lag = int(lags[np.searchsorted(lags, max(1, Ts[0] // 10))]) if lags.size else 1
    try:
        a_t, e_t = stats.fit_alpha_tamsd(series, lifetimes, Ts, fit_lag, margin=margin, resamples=50, rng=rng)
    except (ValueError, np.linalg.LinAlgError):
        a_t, e_t = math.nan, math.nan
    a_m, e_m = stats.fit_alpha_msd(series, (min(100, max(1, Ts[0] // 10)), int(Ts[-1])), resamples=50, rng=rng)
    out.update(alpha_tamsd=a_t, alpha_tamsd_err=e_t, alpha_tamsd_lag=fit_lag, alpha_msd=a_m, alpha_msd_err=e_m)
    model = None
    if np.isfinite(a_m) and 0.0 < a_m < 1.0:
        model_ratios = centres[np.isfinite(eb)]
        model = (model_ratios, stats.ctrw_eb(a_m, float(Ts[-1]), model_ratios, walkers=walkers, rng=rng),
                 stats.eb_limit(a_m))
        out["eb_ctrw_same_T"] = {f"{r:.3g}": float(v) for r, v in zip(*model[:2])}
        out["eb_limit"] = model[2]
    return out, dict(ens=ens, centres=centres, eb=eb, xi=xi, model=model, lags=lags, Ts=Ts, fit_lag=fit_lag)


def summarize(results: dict, *, margin: int = 100, walkers: int = 2000, rng=None):
    """Numbers per (Gamma, L) group (and per N_phi for the angle analyses), with the data for the figures."""
    rng = np.random.default_rng(0) if rng is None else rng
    rep = results["replicas"]
    summary, figdata = [], []
    failed_all = rep["failed"].astype(bool) if "failed" in rep else np.zeros(len(rep["gamma"]), dtype=bool)
    for gamma, L, idx in _groups(rep):
        # replicas stopped by the numerical watch are no observation (neither unclogged nor censored)
        n_failed = int(failed_all[idx].sum())
        idx = idx[~failed_all[idx]]
        if idx.size == 0:
            continue
        t = rep["unclog_time"][idx]
        cens = rep["censored"][idx].astype(bool)
        times = np.where(cens, rep["t_max"][idx], t)
        km = stats.kaplan_meier(times, cens)
        running = rep["running"][idx].astype(bool) if "running" in rep else np.zeros(idx.size, dtype=bool)
        row = {"gamma": gamma, "outlet_width": L, "n": int(idx.size), "n_censored": int(cens.sum()),
               "n_failed": n_failed, "n_running": int(running.sum()),
               "mean_unclog_time": float(np.mean(t[~cens])) if (~cens).any() else None,
               "mean_censoring": "mean over unclogged replicas only (censored ones left out: a lower bound)",
               "median_unclog_time": km.median(), "median_method": "Kaplan-Meier (censoring handled)",
               "quantiles_unclog_time": {f"{q:g}": km.quantile(q) for q in (0.1, 0.25, 0.5, 0.75, 0.9)},
               "arches": {}}
        fd = {"gamma": gamma, "L": L, "times": times, "censored": cens, "km": km, "arches": {}}
        with_series = [i for i in idx if int(i) in results["series"]]
        sizes = sorted({int(rep["arch_size"][i]) - 2 for i in with_series})
        for n_phi in sizes:
            rows = [i for i in with_series if int(rep["arch_size"][i]) - 2 == n_phi]
            series = [results["series"][int(i)] for i in rows]
            life = np.where(rep["censored"][rows], rep["t_max"][rows], rep["unclog_time"][rows])
            numbers, data = _arch_analysis(series, life, margin, rng, walkers)
            row["arches"][str(n_phi)] = numbers
            if data is not None:
                data["series"] = series
                fd["arches"][n_phi] = data
        summary.append(row)
        figdata.append(fd)
    return summary, figdata


def _figures(figdata, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(name)

    def log_axes(ax, plotted, **labels):
        # log axes need something positive on them: a group with no unclogged replica (all censored or still
        # running) draws nothing, and the figure says so instead of failing
        if plotted:
            ax.set(xscale="log", yscale="log", **labels)
            ax.legend(fontsize=7)
        else:
            ax.set(**labels)
            ax.text(0.5, 0.5, "no unclogged replica yet", ha="center", va="center", transform=ax.transAxes)

    fig, ax = plt.subplots(figsize=(5, 4))
    plotted = False
    for fd in figdata:
        t = fd["times"][~fd["censored"]]
        if not (t > 0).any():
            continue
        tau, p = stats.ccdf(t)
        ax.step(tau, p, where="post", label=f"Γ={fd['gamma']:g}, L={fd['L']:g} (measured)")
        km = fd["km"]
        ax.fill_between(km.time, km.lower, km.upper, step="post", alpha=0.25)
        plotted = True
    log_axes(ax, plotted, xlabel="t (periods)", ylabel="P(t ≥ τ)", title="CCDF (band: Kaplan-Meier 95 %)")
    save(fig, "ccdf.png")

    fig, ax = plt.subplots(figsize=(5, 4))
    plotted = False
    for fd in figdata:
        t = fd["times"][~fd["censored"]]
        if t.size and (t > 0).any():
            c, d, n, _ = stats.log_binned_pdf(t)
            ax.plot(c[n > 0], d[n > 0], "o-", ms=3, label=f"Γ={fd['gamma']:g}, L={fd['L']:g}")
            plotted = True
    log_axes(ax, plotted, xlabel="t (periods)", ylabel="p(t)", title="PDF, log bins")
    save(fig, "pdf.png")

    for fd in figdata:
        for n_phi, d in fd["arches"].items():
            tag = f"gamma{fd['gamma']:g}_L{fd['L']:g}_nphi{n_phi}"
            ens, lags = d["ens"], d["lags"]
            fig, axes = plt.subplots(1, 2, figsize=(9, 4))
            for ax, k in zip(axes, (0, len(ens.T) - 1)):
                rows = ens.delta2[k]
                for r in rows[:40]:
                    ax.plot(lags, r, color="0.6", lw=0.6)
                ax.plot(lags, ens.mean[k], "r^-", ms=4, label="⟨δ²⟩")
                ax.set(xscale="log", yscale="log", xlabel="Δ (periods)", ylabel="δ²(Δ,T)",
                       title=f"T = {ens.T[k]}, N = {ens.count[k]}")
                ax.legend(fontsize=7)
            save(fig, f"tamsd_{tag}.png")

            fig, ax = plt.subplots(figsize=(5, 4))
            for j, lag in enumerate(lags[::3]):
                col = ens.mean[:, np.searchsorted(lags, lag)]
                ok = np.isfinite(col)
                ax.plot(ens.T[ok], col[ok], "o-", ms=3, label=f"Δ={lag}")
            ax.set(xscale="log", yscale="log", xlabel="T (periods)", ylabel="⟨δ²(Δ,T)⟩", title="TAMSD against T")
            ax.legend(fontsize=6)
            save(fig, f"tamsd_vs_T_{tag}.png")

            fig, axes = plt.subplots(1, 2, figsize=(9, 4))
            k = int(np.argmin(np.abs(np.log(d["centres"] / 0.1))))
            if d["xi"][k].size:
                c, dens = stats.xi_distribution(d["xi"][k])
                axes[0].plot(c, dens, "k-")
            axes[0].set(xlabel="ξ = δ²/⟨δ²⟩", ylabel="φ(ξ)", title=f"Δ/T ≈ {d['centres'][k]:.2g}")
            ok = np.isfinite(d["eb"])
            axes[1].plot(d["centres"][ok], d["eb"][ok], "bo-", label="data")
            if d["model"] is not None:
                r, eb_model, limit = d["model"]
                axes[1].plot(r, eb_model, "k--", label="CTRW, same T and α")
                axes[1].axhline(limit, color="0.5", ls=":", label="Δ/T → 0 limit")
            axes[1].set(xscale="log", xlabel="Δ/T", ylabel="EB")
            axes[1].legend(fontsize=7)
            save(fig, f"eb_{tag}.png")

            fig, ax = plt.subplots(figsize=(5, 4))
            t, msd, _ = stats.ensemble_msd(d["series"])
            ax.plot(t[1:], msd[1:], "b-")
            ax.set(xscale="log", yscale="log", xlabel="t (periods)", ylabel="⟨φ²(t)⟩ (deg²)", title="ensemble MSD")
            save(fig, f"msd_{tag}.png")
    return written


def _table(summary) -> str:
    lines = [f"{'Gamma':>6} {'L':>5} {'n':>6} {'cens':>5} {'mean t':>10} {'median t':>10} {'N_phi':>5} "
             f"{'alpha_TAMSD':>14} {'alpha_MSD':>14} {'EB(0.1-0.4)':>11}"]
    for row in summary:
        arches = row["arches"] or {"-": {}}
        for n_phi, a in arches.items():
            def pm(key):
                v, e = a.get(key), a.get(key + "_err")
                return f"{v:.3f}±{e:.3f}" if v is not None and e is not None and np.isfinite(v) else "-"

            eb = a.get("eb_0.1_0.4")
            mean = row["mean_unclog_time"]
            lines.append(f"{row['gamma']:6g} {row['outlet_width']:5g} {row['n']:6d} {row['n_censored']:5d} "
                         f"{(f'{mean:.4g}' if mean is not None else '-'):>10} {row['median_unclog_time']:10.4g} "
                         f"{n_phi:>5} {pm('alpha_tamsd'):>14} {pm('alpha_msd'):>14} "
                         f"{(f'{eb:.3g}' if eb is not None else '-'):>11}")
    return "\n".join(lines) + "\n"


def analyze(path, out_dir, *, margin: int = 100, walkers: int = 2000, seed: int = 0) -> dict:
    """Write the figures, summary.json and summary.txt for a results file, or for several (one ensemble made
    in parts with disjoint fill seeds, :func:`warpgran.io.read_ensemble`: replicas a run left running at its
    ``--time-limit`` count as right-censored at the periods they had run), into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = read_ensemble(path)
    summary, figdata = summarize(results, margin=margin, walkers=walkers, rng=np.random.default_rng(seed))
    figures = _figures(figdata, out)

    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, (np.floating, np.integer)):
            return clean(v.item())
        return v

    doc = {"source": ", ".join(results["attrs"]["sources"]), "margin_periods": margin, "eb_ratio_range": list(EB_RATIOS),
           "groups": [clean(r) for r in summary], "figures": figures}
    (out / "summary.json").write_text(json.dumps(doc, indent=1))
    table = _table(summary)
    (out / "summary.txt").write_text(table)
    return {"summary": doc, "table": table}
