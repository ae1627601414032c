"""The CTRW reference built like the data, and alpha from the exact finite-Delta/T TAMSD (pure numpy; SPEC §5).

Units: time in frames, one frame per vibration period (the stroboscopic angle series of SPEC §3.5); angles in
whatever unit the series use (the jumps of the model are +-1 per angle, so its amplitudes are in jumps^2).

Two problems of the analysis of :mod:`warpgran.analyze` and what this module does about them:

A. **The EB reference.** The data's EB is computed on frames, from an ensemble of arches of equal N_phi,
   pooled over every measurement time T (each T weighted by the number N(T) of arches alive at T + margin),
   in Delta/T bins, with each arch's TAMSD summed over its N_phi angles. :func:`reference_eb` builds the
   model the same way: every data arch gets simulated twins with its frame count and lifetime, N_phi angle
   coordinates that jump either independently or at common times, and the SAME
   :func:`warpgran.stats.ensemble_tamsd` and :func:`warpgran.stats.eb_by_ratio` (same T grid, lags, margin,
   Delta/T bins) give the binned EB, with its standard error from the spread over independent batches (each
   batch one twin of every data arch: an ensemble exactly as large as the data's). With N_phi independent
   angles the TAMSD of an arch is a sum of N_phi independent TAMSDs and EB = EB_1 / N_phi (EB_1 that of one
   angle); with common jump times (independent +-1 per angle) the law of total variance over the signs gives
   EB = EB_n + (EB_1 - EB_n) / N_phi, EB_n that of the jump count's TAMSD, which the angles share: the
   one-walk EB_1 survives only as Delta/T -> 0, where EB_n -> EB_1 (alpha = 0.3, N_phi = 2, Delta/T ~ 0.08:
   1.85 against EB_1 = 2.36 and EB_1 / 2 = 1.2). One walk copied to every angle has EB_1 exactly. The
   Delta/T -> 0 limit of the distribution of xi is the Mittag-Leffler law, :func:`mittag_leffler_density`.

B. **alpha from the TAMSD.** Reading alpha from the Delta << T form <delta^2> ~ Delta / T^(1 - alpha) at one
   lag ~ T_min / 10 (:func:`warpgran.stats.fit_alpha_tamsd`, the paper's way) is biased upward by
   construction: at Delta/T ~ 0.1 the exact mean TAMSD of a CTRW is below the Delta << T form, less so at
   larger T, so the slope in T comes out too steep (0.376 for an exact alpha = 0.3, 0.624 for 0.6, from the
   formula alone on the paper's grid, any scale). :func:`fit_alpha_exact` fits the exact form of SPEC §5 over
   all lags >= Delta_0 and all T jointly instead.

Known limits of the reference: the model walk is independent of the arch's lifetime (in the data an arch that
is about to break may move differently); the waiting-time scale t0 (frames) is an input, and at finite T the EB
depends on T / t0.
"""

import dataclasses
import math

import numpy as np

from . import stats

__all__ = [
    "JUMPS",
    "ctrw_arches",
    "merge_ensembles",
    "ReferenceEB",
    "reference_eb",
    "xi_density",
    "XI_EDGES",
    "one_sided_levy_density",
    "mittag_leffler_density",
    "tamsd_exact_form",
    "AlphaFit",
    "fit_alpha_exact",
    "fit_alpha_scaling",
    "FIT_MIN_LAG",
    "FIT_MIN_ARCHES",
    "ALPHA_SEARCH",
]

JUMPS = ("independent", "common")
"""How the N_phi angles of a model arch jump. ``independent``: each angle is its own CTRW (its own renewal
process of Pareto waits, its own +-1 jumps). ``common``: one renewal process per arch, and at each of its jump
times every angle jumps by its own independent +-1 (an arch rearrangement moves all angles at once, but not
alike)."""

CHUNK_ARCHES = 64
"""Model arches simulated and reduced to TAMSDs at a time: their frames (chunk x frames x N_phi float64) are
all that is held, 64 x 1e5 x 5 x 8 B = 256 MB at the paper's longest series, instead of a whole ensemble."""

WAIT_BLOCK = 32
"""Waiting times drawn at once per renewal process still short of its horizon (one numpy pass per block)."""


def _check_alpha(alpha: float) -> float:
    alpha = float(alpha)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha = {alpha}: a Pareto CTRW needs 0 < alpha < 1")
    return alpha


def _jump_times(horizons: np.ndarray, alpha: float, t0: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Renewal times of Pareto waits w = t0 U^(-1/alpha) (U uniform on [0, 1): psi(w) = alpha t0^alpha
    w^(-1-alpha) for w >= t0), started afresh at t = 0, for processes p = 0 .. len(horizons) - 1, up to their
    horizon (frames). Returns (process index, time) of every jump with time <= horizon, the law of
    :func:`warpgran.stats.ctrw`."""
    horizons = np.asarray(horizons, dtype=np.float64)
    total = np.zeros(horizons.size)
    alive = np.flatnonzero(horizons >= t0)  # the first wait is >= t0: a shorter horizon has no jump
    procs, times = [], []
    while alive.size:
        block = total[alive, None] + np.cumsum(t0 * rng.random((alive.size, WAIT_BLOCK)) ** (-1.0 / alpha),
                                                axis=1)
        keep = block <= horizons[alive, None]
        rows, _ = np.nonzero(keep)
        procs.append(alive[rows])
        times.append(block[keep])
        total[alive] = block[:, -1]
        alive = alive[total[alive] <= horizons[alive]]
    if not procs:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    return np.concatenate(procs), np.concatenate(times)


def ctrw_arches(alpha: float, lengths, *, n_phi: int, jumps: str = "independent", rng=None,
                t0: float = 1.0) -> list[np.ndarray]:
    """Frame-sampled CTRW model arches: one (lengths[i], n_phi) float64 array per arch, the positions at frames
    (integer periods) 0 .. lengths[i] - 1, starting at 0.

    Waits are Pareto, w = t0 U^(-1/alpha) (frames; psi(w) ~ w^(-1-alpha), 0 < alpha < 1), the renewal process
    starting afresh at t = 0 (the vibration starts: a non-equilibrium start, as :func:`warpgran.stats.ctrw`);
    each jump moves an angle by +-1. The position at frame t holds every jump at a time tau <= t (a jump at
    tau is first seen at frame ceil(tau)). ``jumps`` (:data:`JUMPS`): ``independent``, one renewal process
    per angle; ``common``, one per arch with every angle jumping by its own +-1 at its jump times. With
    n_phi = 1 both are the 1D walk of SPEC §5 and :func:`warpgran.stats.ctrw`.

    Jumps of +-1 rather than Gaussian sizes: each jump then adds exactly 1 to |Delta phi|^2 per angle, so the
    TAMSD's scatter comes from the jump times and signs only, as in the SPEC's 1D reference walks (whose EB
    values apply at n_phi = 1); Gaussian sizes would add their kurtosis, a choice the data cannot tell.
    """
    alpha = _check_alpha(alpha)
    if jumps not in JUMPS:
        raise ValueError(f"jumps = {jumps!r}: one of {JUMPS}")
    if n_phi < 1:
        raise ValueError(f"n_phi = {n_phi}: must be >= 1")
    if not t0 > 0:
        raise ValueError(f"t0 = {t0}: must be > 0")
    n = np.asarray(lengths, dtype=np.int64).ravel()
    if (n < 1).any():
        raise ValueError("lengths: every arch needs >= 1 frame")
    rng = np.random.default_rng(0) if rng is None else rng
    if n.size == 0:
        return []
    per = n_phi if jumps == "independent" else 1
    proc, tau = _jump_times(np.repeat(n - 1, per).astype(np.float64), alpha, t0, rng)
    arch = proc // per
    frame = np.ceil(tau).astype(np.int64)
    out = []
    starts = np.concatenate([[0], np.cumsum(n)])
    # one flat increment array for all arches (frames of arch i at starts[i] .. starts[i+1] - 1)
    inc = np.zeros((int(starts[-1]), n_phi))
    if jumps == "independent":
        np.add.at(inc, (starts[arch] + frame, proc % n_phi), 2.0 * rng.integers(0, 2, tau.size) - 1.0)
    else:
        np.add.at(inc, starts[arch] + frame, 2.0 * rng.integers(0, 2, (tau.size, n_phi)) - 1.0)
    for i in range(n.size):
        out.append(np.cumsum(inc[starts[i]:starts[i + 1]], axis=0))
    return out


def merge_ensembles(parts, max_lag_fraction: float = 0.5, sizes=None) -> stats.TamsdEnsemble:
    """One :class:`warpgran.stats.TamsdEnsemble` from ensembles of disjoint groups of arches on the same (T,
    lags) grid, equal to :func:`warpgran.stats.ensemble_tamsd` of all the arches at once: rows and members
    concatenated in the order of ``parts``, <delta^2> over the lags Delta < max_lag_fraction T as there. Member
    indices are shifted by ``sizes`` (the number of trajectories given for each part), by default by each
    part's largest member + 1, which is the same where the last arch of every part enters some T (as in
    :func:`reference_eb`, which simulates only such arches)."""
    parts = list(parts)
    if not parts:
        raise ValueError("merge_ensembles: no ensemble given")
    Ts, lags = parts[0].T, parts[0].lags
    for p in parts[1:]:
        if not (np.array_equal(p.T, Ts) and np.array_equal(p.lags, lags)):
            raise ValueError("merge_ensembles: the ensembles are on different (T, lags) grids")
    if sizes is None:
        sizes = [1 + max((int(m.max()) for m in p.members if m.size), default=-1) for p in parts]
    elif len(sizes) != len(parts):
        raise ValueError(f"merge_ensembles: {len(sizes)} sizes for {len(parts)} ensembles")
    offsets = np.cumsum([0] + list(sizes[:-1]))
    d2, members = [], []
    mean = np.full((Ts.size, lags.size), np.nan)
    count = np.zeros(Ts.size, dtype=np.int64)
    for k, T in enumerate(Ts):
        rows = np.vstack([p.delta2[k] for p in parts])
        d2.append(rows)
        members.append(np.concatenate([p.members[k] + off for p, off in zip(parts, offsets)]).astype(np.int64))
        count[k] = rows.shape[0]
        ok = lags < max_lag_fraction * T
        if rows.shape[0]:
            mean[k, ok] = rows[:, ok].mean(axis=0)
    return stats.TamsdEnsemble(Ts, lags, d2, members, mean, count)


@dataclasses.dataclass(frozen=True)
class ReferenceEB:
    """EB of the CTRW model built like the data (:func:`reference_eb`), per Delta/T bin.

    ``centres`` (n_bins,) the bins' geometric centres (as :func:`warpgran.stats.eb_by_ratio`); ``eb`` the mean
    over the ``batches`` batches of each batch's EB, ``eb_se`` its standard error (batch standard deviation /
    sqrt(finite batches)), ``eb_spread`` the batch standard deviation itself (ddof = 1): the scatter of the EB
    of ONE ensemble as large as the data's, i.e. how far the data's EB may fall from ``eb`` by chance alone if
    the model held; ``eb_batches`` (batches, n_bins) every batch's EB (NaN where a bin has no (Delta, T) pair).
    ``xi`` [batch][bin] the pooled xi = delta^2 / <delta^2> of each batch and bin (for phi(xi),
    :func:`xi_density`); ``xi_bin`` the bin nearest (in log Delta/T) to the ``xi_ratio`` asked for that holds
    any xi, or -1. ``count`` N(T) of one batch (the data's N(T) when the data's lengths and lifetimes were
    given). The model: ``alpha``, ``t0`` (frames), ``n_phi``, ``jumps``."""

    centres: np.ndarray
    eb: np.ndarray
    eb_se: np.ndarray
    eb_spread: np.ndarray
    eb_batches: np.ndarray
    xi: list
    xi_bin: int
    count: np.ndarray
    alpha: float
    t0: float
    n_phi: int
    jumps: str
    batches: int


def reference_eb(alpha: float, series_lengths, lifetimes, T_values, lags, ratio_edges, *, n_phi: int,
                 jumps: str = "independent", margin: int = 100, batches: int = 8, rng=None, t0: float = 1.0,
                 max_lag_fraction: float = 0.5, xi_ratio: float = 0.1,
                 chunk_arches: int = CHUNK_ARCHES, log=None) -> ReferenceEB:
    """EB against Delta/T of frame-sampled CTRW arches built exactly like the data's.

    For each of the data's arches i (``series_lengths[i]`` frames, lifetime ``lifetimes[i]`` frames: the
    unclogging time, or t_max for a censored arch, as :func:`warpgran.analyze.summarize` passes them) every
    batch simulates one twin with the same frame count and lifetime (:func:`ctrw_arches`, exponent ``alpha``,
    wait scale ``t0`` frames, ``n_phi`` angles, ``jumps`` independent or common); the batch's TAMSD ensemble is
    :func:`warpgran.stats.ensemble_tamsd` on the same ``T_values``, ``lags``, ``margin`` and
    ``max_lag_fraction`` as the data (an arch enters at T when lifetime >= T + margin and it has a frame T;
    |phi(t + Delta) - phi(t)|^2 is the squared norm over the n_phi angles), and its EB per bin of
    ``ratio_edges`` is :func:`warpgran.stats.eb_by_ratio` (xi pooled over every (Delta, T) of the bin, so
    each T weighs with its N(T)). A batch is thus an ensemble as large as the data's, with the same finite-N
    estimator; ``batches`` independent batches give the mean EB and its standard error from their spread
    (not from a formula). Frames of each batch are simulated ``chunk_arches`` arches at a time
    (:func:`merge_ensembles`), so memory stays at one chunk's series.

    ``batches`` is thus the number of model walkers per data arch. Cost: ``batches`` times the data's own
    TAMSD grid (:func:`warpgran.stats.tamsd_grid`, one cumulative sum per lag and arch; 95 % of the time), plus
    the walks; only frames 0 .. the largest T an arch can enter are simulated. Measured on 2 cores: 9.2 s per
    batch for 704 arches of up to 5e4 frames and 5 angles on analyze's grid (ten T from 1500, fifteen lags),
    330 MB peak; 0.2 - 0.4 s per batch for 300 arches of up to 5000 frames and 1 - 2 angles. ``log``: a callable
    given one line after each batch ("batch b/batches"), or None.
    Returns a :class:`ReferenceEB`.
    """
    alpha = _check_alpha(alpha)
    life = np.asarray(lifetimes, dtype=np.float64).ravel()
    n = np.asarray(series_lengths, dtype=np.int64).ravel()
    if n.size != life.size:
        raise ValueError(f"series_lengths: {n.size} values for {life.size} lifetimes")
    if batches < 2:
        raise ValueError(f"batches = {batches}: a spread needs >= 2")
    if chunk_arches < 1:
        raise ValueError(f"chunk_arches = {chunk_arches}: must be >= 1")
    Ts = np.asarray(T_values, dtype=np.int64).ravel()
    lags = np.asarray(lags, dtype=np.int64).ravel()
    edges = np.asarray(ratio_edges, dtype=np.float64).ravel()
    rng = np.random.default_rng(0) if rng is None else rng
    # an arch enters at T iff lifetime >= T + margin and it has a frame T: simulate frames 0 .. its largest T
    usable = (life[:, None] >= Ts[None, :] + margin) & (n[:, None] > Ts[None, :])
    keep = np.flatnonzero(usable.any(axis=1))
    frames = np.where(usable, Ts[None, :], -1).max(axis=1)[keep] + 1
    eb_b, xi_b, count = [], [], None
    centres = np.sqrt(edges[:-1] * edges[1:])
    for batch in range(batches):
        parts = []
        for s in range(0, max(keep.size, 1), chunk_arches):
            sel = slice(s, s + chunk_arches)
            walks = ctrw_arches(alpha, frames[sel], n_phi=n_phi, jumps=jumps, rng=rng, t0=t0)
            parts.append(stats.ensemble_tamsd(walks, life[keep[sel]], Ts, lags, margin=margin,
                                              max_lag_fraction=max_lag_fraction))
        ens = merge_ensembles(parts, max_lag_fraction)
        centres, eb, xi = stats.eb_by_ratio(ens, edges)
        eb_b.append(eb)
        xi_b.append(xi)
        count = ens.count
        if log is not None:
            log(f"batch {batch + 1}/{batches}")
    eb_b = np.array(eb_b)
    finite = np.isfinite(eb_b).sum(axis=0)
    mean, spread = np.full(centres.size, np.nan), np.full(centres.size, np.nan)
    for b in range(centres.size):
        v = eb_b[:, b][np.isfinite(eb_b[:, b])]
        if v.size:
            mean[b] = v.mean()
        if v.size >= 2:
            spread[b] = v.std(ddof=1)
    se = spread / np.sqrt(np.maximum(finite, 1))
    have = [k for k in range(centres.size) if sum(x[k].size for x in xi_b)]
    xi_bin = min(have, key=lambda k: abs(math.log(centres[k] / xi_ratio))) if have else -1
    return ReferenceEB(centres, mean, se, spread, eb_b, xi_b, int(xi_bin), count, alpha, float(t0), int(n_phi),
                       jumps, int(batches))


XI_EDGES = np.linspace(0.0, 6.0, 61)
"""Default histogram of phi(xi): that of :func:`warpgran.stats.xi_distribution` (60 bins on [0, 6])."""


def xi_density(ref: ReferenceEB, bin_index: int | None = None, edges=None):
    """phi(xi) of the reference in one Delta/T bin (default ``ref.xi_bin``, the bin nearest the data's
    Delta/T ~ 0.1): the density of the xi of all batches pooled (each batch's histogram normalised by its own
    count, then averaged), with the standard error of each histogram bin from the spread over batches.
    Returns (bin centres, density, standard error); all NaN where the bin holds no xi."""
    k = ref.xi_bin if bin_index is None else int(bin_index)
    e = XI_EDGES if edges is None else np.asarray(edges, dtype=np.float64)
    centres = 0.5 * (e[:-1] + e[1:])
    dens = []
    for xb in ref.xi:
        x = xb[k] if 0 <= k < len(xb) else np.array([])
        if x.size:
            dens.append(np.histogram(x, bins=e)[0] / (x.size * np.diff(e)))
    if not dens:
        nan = np.full(centres.size, np.nan)
        return centres, nan, nan.copy()
    dens = np.array(dens)
    se = dens.std(axis=0, ddof=1) / math.sqrt(len(dens)) if len(dens) > 1 else np.full(centres.size, np.nan)
    return centres, dens.mean(axis=0), se


# --- the Delta/T -> 0 limit: Mittag-Leffler distribution of xi ---------------------------------------------

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(64)

_KANTER_BREAKS = np.concatenate([[0.0], math.pi * 10.0 ** -np.arange(8.0, 0.0, -1.0),
                                 math.pi * (1.0 - 10.0 ** -np.arange(1.0, 9.0)), [math.pi]])
"""Sub-intervals of [0, pi] for the Kanter integral, graded geometrically towards both ends (down to 1e-8 pi):
the integrand A(phi) exp(-z A(phi)) narrows towards phi = 0 as z grows (width ~ z^-1/2), and A varies as
(pi - phi)^(-1/(1 - alpha)) near pi, steeply as alpha -> 1. 64 Gauss-Legendre nodes on each of these 17 pieces
give l_alpha to 1e-14 (relative) for alpha <= 0.8, 1e-9 at 0.9 and 3e-4 at 0.95 against the series where both
apply; 24 nodes gave only 1e-6 at alpha = 0.8 (measured; checked against the series, scipy and the moments in
tests/test_ctrw_reference.py)."""

SERIES_MAX_Y = 1.0
"""Largest y = L^-alpha (= xi / Gamma(1 + alpha)) at which the densities are summed from the power series of the
Mittag-Leffler law (entire in y, but its terms alternate and cancel at large y); above it, i.e. where
z = y^(1/(1-alpha)) >= 1, the Kanter integral is used (at z -> 0 its mass moves into phi -> pi)."""

SERIES_TERMS = 120
"""Terms of the power series: at y <= SERIES_MAX_Y the k-th is ~ Gamma(alpha k + 1) / k!, < 1e-100 at k = 120
for every alpha < 1."""


def _kanter_log_a(phi: np.ndarray, alpha: float) -> np.ndarray:
    """log of Kanter's A(phi) = [sin(alpha phi)^alpha sin((1 - alpha) phi)^(1 - alpha) / sin phi]^(1/(1 - alpha))
    on 0 < phi < pi (Kanter, Ann. Probab. 3, 697, 1975; Zolotarev 1966): a one-sided stable L with
    E exp(-s L) = exp(-s^alpha) is (A(U) / E)^((1 - alpha) / alpha), U uniform on (0, pi), E exponential."""
    return (alpha * np.log(np.sin(alpha * phi)) + (1 - alpha) * np.log(np.sin((1 - alpha) * phi))
            - np.log(np.sin(phi))) / (1 - alpha)


def _kanter_nodes():
    lo, hi = _KANTER_BREAKS[:-1, None], _KANTER_BREAKS[1:, None]
    phi = (0.5 * (hi - lo) * _GL_NODES + 0.5 * (hi + lo)).ravel()
    w = (0.5 * (hi - lo) * _GL_WEIGHTS).ravel()
    return phi, w


def _ml_series(y: np.ndarray, alpha: float) -> np.ndarray:
    """Density f_M(y) of M = L^-alpha, the Mittag-Leffler law with E M^k = k! / Gamma(1 + k alpha) (L as in
    :func:`one_sided_levy_density`), from its power series

        f_M(y) = 1/(pi alpha) sum_k>=1 (-1)^(k+1) Gamma(alpha k + 1) / k! sin(pi alpha k) y^(k - 1)

    (Pollard, Bull. AMS 54, 1115, 1948; Feller II, XIII.8), coefficients in log space; for 0 <= y <= SERIES_MAX_Y."""
    k = np.arange(1, SERIES_TERMS + 1, dtype=np.float64)
    log_c = np.array([math.lgamma(alpha * kk + 1.0) - math.lgamma(kk + 1.0) for kk in k])
    sign = np.where(k % 2 == 1, 1.0, -1.0) * np.sin(math.pi * alpha * k)
    y = np.asarray(y, dtype=np.float64)[..., None]
    powers = np.where(k == 1, 1.0, np.maximum(y, 0.0) ** (k - 1))  # y^0 = 1 also at y = 0
    return (sign * np.exp(log_c) * powers).sum(axis=-1) / (math.pi * alpha)


def _levy_kanter(x: np.ndarray, alpha: float) -> np.ndarray:
    """l_alpha(x) by Kanter's integral (composite Gauss-Legendre on _KANTER_BREAKS), in log space so that the
    tiny values at small x do not come out as 0 * inf."""
    phi, w = _kanter_nodes()
    log_a = _kanter_log_a(phi, alpha)
    log_z = -alpha / (1.0 - alpha) * np.log(x)[:, None]
    log_pref = math.log(alpha / ((1.0 - alpha) * math.pi)) - np.log(x)[:, None] / (1.0 - alpha)
    with np.errstate(over="ignore"):  # exp(log_a + log_z) -> inf where the integrand is exp(-inf) = 0: its limit
        return (w * np.exp(log_pref + log_a - np.exp(log_a + log_z))).sum(axis=1)


def one_sided_levy_density(x, alpha: float) -> np.ndarray:
    """Density l_alpha(x) of the one-sided Levy stable law with Laplace transform E exp(-s L) = exp(-s^alpha),
    0 < alpha < 1, x > 0 (0 at x <= 0). From Kanter's representation (:func:`_kanter_log_a`),

        P(L <= x) = (1/pi) int_0^pi exp(-A(phi) z) dphi,  z = x^(-alpha / (1 - alpha)),
        l_alpha(x) = alpha / ((1 - alpha) pi) x^(-1 / (1 - alpha)) int_0^pi A(phi) exp(-A(phi) z) dphi,

    where z >= 1 (x <= 1), and from the series l_alpha(x) = (1/pi) sum_k>=1 (-1)^(k+1) Gamma(k alpha + 1) / k!
    sin(k pi alpha) x^(-k alpha - 1) (Pollard 1946; Feller II, XVII.6; the series of :func:`_ml_series` in
    y = x^-alpha) at x > 1. This is scipy's levy_stable(alpha, beta=1, loc=0, scale=cos(pi alpha / 2)^(1/alpha))
    in its S1 parametrisation."""
    alpha = _check_alpha(alpha)
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros(x.shape)
    pos = x > 0
    xp = x[pos]
    y = xp ** -alpha
    series = y <= SERIES_MAX_Y
    val = np.empty(xp.shape)
    # l_alpha(x) = alpha f_M(y) y^(1 + 1/alpha), y = x^-alpha (the change of variables M = L^-alpha)
    val[series] = alpha * _ml_series(y[series], alpha) * y[series] ** (1.0 + 1.0 / alpha)
    if (~series).any():
        val[~series] = _levy_kanter(xp[~series], alpha)
    out[pos] = val
    return out


def mittag_leffler_density(xi, alpha: float) -> np.ndarray:
    """phi_alpha(xi): the Delta/T -> 0 limit of the distribution of xi = delta^2 / <delta^2> of a CTRW with
    waits psi(t) ~ t^(-1-alpha), that of xi = n(T) / <n(T)> of the renewal process (He, Burov, Metzler &
    Barkai, PRL 101, 058101, 2008, Eq. 6):

        phi_alpha(xi) = Gamma(1+alpha)^(1/alpha) / (alpha xi^(1 + 1/alpha))
                        * l_alpha(Gamma(1+alpha)^(1/alpha) / xi^(1/alpha)),

    with l_alpha the one-sided Levy density (:func:`one_sided_levy_density`): xi = Gamma(1 + alpha) L^-alpha,
    so phi_alpha(xi) = f_M(xi / Gamma(1 + alpha)) / Gamma(1 + alpha) (:func:`_ml_series` for small xi).
    Mean 1, variance EB(alpha) = 2 Gamma(1+alpha)^2 / Gamma(1+2 alpha) - 1 (:func:`warpgran.stats.eb_limit`),
    moments <xi^k> = k! Gamma(1+alpha)^k / Gamma(1 + k alpha); phi_alpha(0) = sin(pi alpha) / (pi alpha).
    Defined for xi >= 0 (0 below)."""
    alpha = _check_alpha(alpha)
    xi = np.asarray(xi, dtype=np.float64)
    g = math.gamma(1.0 + alpha)
    out = np.zeros(xi.shape)
    pos = xi >= 0
    xp = xi[pos]
    series = xp / g <= SERIES_MAX_Y
    val = np.empty(xp.shape)
    val[series] = _ml_series(xp[series] / g, alpha) / g
    big = xp[~series]
    if big.size:
        L = (g / big) ** (1.0 / alpha)
        val[~series] = g ** (1.0 / alpha) / (alpha * big ** (1.0 + 1.0 / alpha)) * one_sided_levy_density(L, alpha)
    out[pos] = val
    return out


# --- B. alpha from the exact mean TAMSD ---------------------------------------------------------------------

FIT_MIN_LAG = 100
"""Shortest lag (frames) of :func:`fit_alpha_exact`: the paper's Delta_0 ~ 100 periods, below which the
arches' TAMSD is not linear in Delta (SPEC §6), and the lag above which a frame-sampled CTRW TAMSD follows its
continuous-time value (SPEC §5). On a grid scaled down by s in time, use FIT_MIN_LAG / s."""

FIT_MIN_ARCHES = 2
"""Fewest arches at a T for its <delta^2> to enter a fit: one arch is no ensemble mean (analyze's
MIN_ARCHES_TAMSD)."""

ALPHA_SEARCH = (0.005, 1.995)
"""Range searched for alpha: the form needs a growing MSD (alpha > 0) and one below ballistic (alpha < 2); an
optimum on its edge is no estimate (NaN, with a note)."""

ALPHA_GRID = 200
"""Coarse grid over ALPHA_SEARCH (steps of 0.01) that brackets the least-squares minimum before golden-section
refinement: the profile is smooth, and the grid guards against a second local minimum."""

ALPHA_TOL = 1e-7
"""Golden-section tolerance on alpha, far below any statistical error."""


def tamsd_exact_form(lags, T, alpha) -> np.ndarray:
    """Shape g of the exact mean TAMSD of a CTRW with unbiased jumps and <x^2(t)> = <x^2(1)> t^alpha (SPEC §5):
    <delta^2(Delta, T)> = <x^2(1)> g(Delta, T; alpha), lags Delta and measurement times T in frames,

        g = [T^(1+alpha) - Delta^(1+alpha) - (T - Delta)^(1+alpha)] / ((1 + alpha) (T - Delta))

    (Lubelski, Sokolov & Klafter, PRL 100, 250602, 2008; He et al. 2008), which tends to Delta T^(alpha - 1)
    for Delta << T and is Delta at alpha = 1. Evaluated as T^alpha [1 - (1-r)^(1+alpha) - r^(1+alpha)] /
    ((1+alpha)(1 - r)), r = Delta/T, with expm1/log1p, free of the cancellation at small r. Broadcasts lags,
    T and alpha against each other; NaN outside 0 < Delta < T."""
    D = np.asarray(lags, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64)
    r = D / T
    inside = (r > 0) & (r < 1)
    r = np.where(inside, r, 0.5)
    bracket = -np.expm1((1.0 + a) * np.log1p(-r)) - r ** (1.0 + a)
    return np.where(inside, T**a * bracket / ((1.0 + a) * (1.0 - r)), np.nan)


@dataclasses.dataclass(frozen=True)
class AlphaFit:
    """Result of :func:`fit_alpha_exact` or :func:`fit_alpha_scaling`: ``alpha`` and its bootstrap standard
    error ``alpha_err`` (NaN where it measures nothing); ``amplitude`` the fitted prefactor (for the exact form
    <x^2(1)>, angle units^2 per frame^alpha, summed over the angles: n_phi / (Gamma(1-alpha) Gamma(1+alpha))
    for the model's +-1 jumps and t0 = 1; for the scaling form the A of A Delta T^(alpha - 1)); the (Delta, T)
    pairs used (``T``, ``lags``, ``weights``); ``rms`` the weighted rms residual of log <delta^2>;
    ``resamples`` the bootstrap resamples that gave a finite alpha; ``note`` why alpha is NaN, else None."""

    alpha: float
    alpha_err: float
    amplitude: float
    T: np.ndarray
    lags: np.ndarray
    weights: np.ndarray
    rms: float
    resamples: int
    note: str | None


def _fit_pairs(ens: stats.TamsdEnsemble, lags_ok, min_arches: int, counts=None):
    """(T, Delta, log <delta^2>, N(T)) of the usable pairs: T with >= min_arches arches, lags where
    ``lags_ok(T)`` and <delta^2> > 0. With ``counts`` (arch multiplicities of a bootstrap resample) the means
    and N(T) are those of the resample: mean = sum_i c_i delta_i^2 / sum_i c_i."""
    Ts, Ds, ys, ws = [], [], [], []
    for k, T in enumerate(ens.T):
        if counts is None:
            n, m = float(ens.delta2[k].shape[0]), ens.mean[k]
        else:
            c = counts[ens.members[k]].astype(np.float64)
            n = c.sum()
            if n <= 0:
                continue
            m = np.where(np.isnan(ens.mean[k]), np.nan, (c @ np.nan_to_num(ens.delta2[k])) / n)
        if n < min_arches:
            continue
        ok = lags_ok(T) & np.isfinite(m) & (m > 0)
        Ts.append(np.full(ok.sum(), float(T)))
        Ds.append(ens.lags[ok].astype(np.float64))
        ys.append(np.log(m[ok]))
        ws.append(np.full(ok.sum(), n))
    cat = (lambda a: np.concatenate(a) if a else np.zeros(0))
    return cat(Ts), cat(Ds), cat(ys), cat(ws)


def _profile_fit(T, D, y, w):
    """min over alpha of S(alpha) = sum w (y - log A - log g(D, T; alpha))^2 with log A profiled out (the
    weighted mean residual): coarse grid over ALPHA_SEARCH, then golden section between the grid neighbours of
    its minimum. Returns (alpha, log A, weighted rms residual, minimum on the grid's edge)."""

    def ss(a):
        r = y - np.log(tamsd_exact_form(D, T, a))
        c = (w * r).sum() / w.sum()
        return float((w * (r - c) ** 2).sum()), float(c)

    grid = np.linspace(*ALPHA_SEARCH, ALPHA_GRID)
    r = y[None, :] - np.log(tamsd_exact_form(D[None, :], T[None, :], grid[:, None]))
    c = (r * w).sum(axis=1, keepdims=True) / w.sum()
    j = int(np.argmin((w * (r - c) ** 2).sum(axis=1)))
    lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
    g = (math.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = ss(x1)[0], ss(x2)[0]
    while hi - lo > ALPHA_TOL:
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = ss(x1)[0]
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = ss(x2)[0]
    a = 0.5 * (lo + hi)
    s, c0 = ss(a)
    return a, c0, math.sqrt(s / w.sum()), j in (0, grid.size - 1)


def _bootstrap_alpha(ens: stats.TamsdEnsemble, fit, resamples: int, rng) -> tuple[float, int]:
    """Bootstrap standard error of ``fit(counts)`` (alpha from the ensemble re-weighted by arch multiplicities)
    over ``resamples`` resamplings with replacement of the arches that are in any T of ``ens``; no TAMSD is
    recomputed. NaN under the rules of :func:`warpgran.stats.fit_alpha_tamsd`'s bootstrap (fewer than
    BOOTSTRAP_MIN_ITEMS arches, finite resamples below BOOTSTRAP_MIN_FINITE_FRACTION, a spread below
    BOOTSTRAP_ROUNDOFF). Returns (error, finite resamples)."""
    items = np.unique(np.concatenate([np.asarray(m, dtype=np.int64) for m in ens.members] or
                                     [np.zeros(0, dtype=np.int64)]))
    if items.size < stats.BOOTSTRAP_MIN_ITEMS or resamples < 1:
        return math.nan, 0
    size = int(items.max()) + 1
    draws = np.array([fit(np.bincount(items[rng.integers(0, items.size, items.size)], minlength=size))
                      for _ in range(resamples)], dtype=np.float64)
    ok = draws[np.isfinite(draws)]
    if ok.size < max(2, math.ceil(stats.BOOTSTRAP_MIN_FINITE_FRACTION * resamples)):
        return math.nan, int(ok.size)
    spread = float(np.std(ok, ddof=1))
    return (spread if spread > stats.BOOTSTRAP_ROUNDOFF * np.abs(ok).max() else math.nan), int(ok.size)


def fit_alpha_exact(ens: stats.TamsdEnsemble, *, min_lag: int = FIT_MIN_LAG, max_ratio: float = 0.5,
                    min_arches: int = FIT_MIN_ARCHES, resamples: int = 200, rng=None) -> AlphaFit:
    """alpha from the exact finite-Delta/T mean TAMSD of a CTRW (:func:`tamsd_exact_form`), fitted to the
    ensemble's <delta^2(Delta, T)> at every lag min_lag <= Delta < max_ratio T (frames) and every T with
    >= min_arches arches, jointly, by least squares in log space weighted by N(T):

        min_{alpha, A} sum_(Delta, T) N(T) [log <delta^2(Delta, T)> - log A - log g(Delta, T; alpha)]^2,

    log A profiled out analytically, a 1D bounded search over alpha (:data:`ALPHA_SEARCH`; numpy only).
    ``ens`` is :func:`warpgran.stats.ensemble_tamsd` of the data (the paper's protocol: T + margin alive,
    Delta < T/2). Unlike the Delta << T form at one lag (:func:`fit_alpha_scaling`, the paper's way) the form
    holds at every Delta/T, so the lags near T/2 that a small T has do not bias the slope.

    Error: standard deviation over ``resamples`` bootstrap resamplings of the arches, each fitted the same way
    to the means re-weighted by the resampled multiplicities (:func:`_bootstrap_alpha`).

    What the form assumes: <x^2(t)> = <x^2(1)> t^alpha exactly, from t = 0. A Pareto renewal with waits >= t0
    (:func:`warpgran.stats.ctrw`) has <n(t)> = K t^alpha - 1 + c t^(2 alpha - 1) + ... (the constant cancels in
    the TAMSD); with t0 = 1 frame its exact frame mean is within 2.2 % (alpha = 0.3) and 4.4 % (0.6) of the
    form at Delta >= 10, T >= 150, and the fit of those noise-free means gives alpha = 0.305 and 0.591 on
    T = 150 .. 5000, 0.301 and 0.596 on the paper's T = 1500 .. 5e4 (tests/test_ctrw_reference.py): a bias
    below the statistical error of ensembles of the paper's size (0.016 and 0.010 for 704 -> 303 arches of 5
    independent angles), though only just (0.8 errors) for alpha = 0.6 at T / t0 <= 5000.
    """
    rng = np.random.default_rng(0) if rng is None else rng

    def lags_ok(T):
        return (ens.lags >= min_lag) & (ens.lags < max_ratio * T)

    T, D, y, w = _fit_pairs(ens, lags_ok, min_arches)
    n_T = np.unique(T).size
    if n_T < 2:
        return AlphaFit(math.nan, math.nan, math.nan, T, D, w, math.nan, 0,
                        f"{n_T} T with >= {min_arches} arches and a lag in {min_lag} .. {max_ratio} T with "
                        "<delta^2> > 0: the exponent needs >= 2")
    alpha, log_a, rms, edge = _profile_fit(T, D, y, w)
    if edge:
        return AlphaFit(math.nan, math.nan, math.nan, T, D, w, rms, 0,
                        f"least squares at the edge of the search range {ALPHA_SEARCH}: no minimum inside")

    def fit(counts):
        Tb, Db, yb, wb = _fit_pairs(ens, lags_ok, min_arches, counts)
        if np.unique(Tb).size < 2:
            return math.nan
        ab, _, _, edge_b = _profile_fit(Tb, Db, yb, wb)
        return math.nan if edge_b else ab

    err, finite = _bootstrap_alpha(ens, fit, resamples, rng)
    return AlphaFit(float(alpha), err, math.exp(log_a), T, D, w, rms, finite, None)


def fit_alpha_scaling(ens: stats.TamsdEnsemble, lag: int, *, min_arches: int = FIT_MIN_ARCHES,
                      resamples: int = 200, rng=None) -> AlphaFit:
    """The paper's (and :func:`warpgran.stats.fit_alpha_tamsd`'s) alpha, for comparison: the unweighted
    least-squares slope s of log <delta^2(lag, T)> against log T at one lag, alpha = 1 + s, from the Delta << T
    form <delta^2> ~ Delta / T^(1 - alpha), over the T of ``ens`` with >= min_arches arches and a valid
    positive mean at ``lag``. The same point estimate as :func:`warpgran.stats.fit_alpha_tamsd` on those T,
    but with the bootstrap of :func:`_bootstrap_alpha` (means re-weighted, no TAMSD recomputed).

    Biased upward by construction where lag / T is not small: the exact mean (:func:`tamsd_exact_form`) falls
    below Delta T^(alpha - 1) by a factor that tends to 1 as T grows, which steepens the slope. With lag =
    T_min / 10 on ten T over a factor 33 (the paper's grid, any scale) the form alone reads 0.376 for
    alpha = 0.3 and 0.624 for 0.6.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    if lag not in ens.lags:
        raise ValueError(f"lag = {lag}: not one of the ensemble's lags {ens.lags.tolist()}")

    def lags_ok(T):
        return ens.lags == lag

    T, D, y, w = _fit_pairs(ens, lags_ok, min_arches)

    def fit(counts):
        Tb, _, yb, _ = _fit_pairs(ens, lags_ok, min_arches, counts) if counts is not None else (T, D, y, w)
        if Tb.size < 2:
            return math.nan
        return 1.0 + float(np.polyfit(np.log(Tb), yb, 1)[0])

    alpha = fit(None)
    if not np.isfinite(alpha):
        return AlphaFit(math.nan, math.nan, math.nan, T, D, w, math.nan, 0,
                        f"{T.size} T with >= {min_arches} arches and <delta^2({lag}, T)> > 0: need >= 2")
    log_a = float(np.mean(y - np.log(D) - (alpha - 1.0) * np.log(T)))
    rms = float(np.sqrt(np.mean((y - log_a - np.log(D) - (alpha - 1.0) * np.log(T)) ** 2)))
    err, finite = _bootstrap_alpha(ens, fit, resamples, rng)
    return AlphaFit(alpha, err, math.exp(log_a), T, D, np.ones(T.size), rms, finite, None)
