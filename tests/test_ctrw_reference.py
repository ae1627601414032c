"""warpgran.ctrw_reference on synthetic data with known answers.

The ensembles are the paper's TAMSD ensembles (SPEC §6, N_phi = 5, Gamma = 2.8: 704 arches at T = 1500 -> 303
at T = 5e4) scaled down by 10 in time so that a test runs in seconds: T = 150 .. 5000 (ten T), lags 1 .. 2500
(fifteen), margin 10 instead of 100, the fit's shortest lag 10 instead of the paper's Delta_0 = 100; the grid is
that of warpgran.analyze for the longest series. The waiting-time scale t0 = 1 frame is NOT scaled, so T / t0
is 10x smaller than in the paper: the finite-t/t0 corrections of the power laws are larger here than there.
Tolerances are 3 (or 4, where 12 bins are tested at once) standard errors measured in the test itself, from the
spread over independent batches or bootstrap resamples.
"""

import math

import numpy as np
import pytest

from warpgran import ctrw_reference as cr
from warpgran import stats

MARGIN = 10
TS = np.unique(np.round(np.geomspace(150, 5000, 10)).astype(np.int64))
LAGS = np.unique(np.round(np.geomspace(1, 2500, 15)).astype(np.int64))
EDGES = np.geomspace(1e-3, 0.5, 13)  # warpgran.analyze.EB_RATIO_EDGES
MIN_LAG = cr.FIT_MIN_LAG // 10  # Delta_0 = 100 periods on the 10x scaled grid
OLD_LAG = 16  # analyze's single lag: the first of LAGS >= T_min / 10 = 15


def paper_like(rng, n_first=704, n_last=303):
    """(series lengths, lifetimes) of an ensemble whose N(T) falls as a power law from n_first arches alive at
    T_min + margin to n_last at T_max + margin (Pareto lifetimes; those past t_max = T_max + margin are censored
    at t_max, as analyze passes them). Each series runs to the arch's lifetime: floor(lifetime) + 1 frames."""
    lo, hi = TS[0] + MARGIN, TS[-1] + MARGIN
    b = math.log(n_first / n_last) / math.log(hi / lo)
    life = np.minimum(lo * rng.random(n_first) ** (-1.0 / b), hi)
    return np.floor(life).astype(np.int64) + 1, life


def z_scores(a, se_a, b, se_b):
    return (np.asarray(a) - np.asarray(b)) / np.sqrt(np.asarray(se_a) ** 2 + np.asarray(se_b) ** 2)


# --- the Mittag-Leffler limit ---------------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [0.3, 0.6])
def test_mittag_leffler_density_is_normalised_with_mean_1_and_variance_eb(alpha):
    """phi_alpha(xi) integrates to 1, has mean 1 and variance EB(alpha) = 2 Gamma(1+a)^2 / Gamma(1+2a) - 1 (He et
    al. 2008), the third moment 6 Gamma(1+a)^3 / Gamma(1+3a), and phi_alpha(0) = sin(pi a) / (pi a). Measured
    errors of the quadrature: < 1e-13 at alpha = 0.3 and < 1e-10 at 0.6; tolerance 1e-9."""
    from scipy.integrate import quad

    def moment(k):
        return quad(lambda x: x**k * cr.mittag_leffler_density(np.array([x]), alpha)[0], 0, np.inf, limit=400)[0]

    g = math.gamma(1 + alpha)
    assert moment(0) == pytest.approx(1.0, abs=1e-9)
    assert moment(1) == pytest.approx(1.0, abs=1e-9)
    assert moment(2) - moment(1) ** 2 == pytest.approx(stats.eb_limit(alpha), abs=1e-9)
    assert moment(3) == pytest.approx(6 * g**3 / math.gamma(1 + 3 * alpha), rel=1e-9)
    assert cr.mittag_leffler_density(np.array([0.0]), alpha)[0] == pytest.approx(
        math.sin(math.pi * alpha) / (math.pi * alpha), rel=1e-12)
    assert cr.mittag_leffler_density(np.array([-1.0]), alpha)[0] == 0.0


@pytest.mark.parametrize("alpha", [0.3, 0.6])
def test_one_sided_levy_density_laplace_transform_and_scipy(alpha):
    """l_alpha is the density whose Laplace transform is exp(-s^alpha) (its definition), it equals scipy's
    levy_stable(alpha, beta=1, scale=cos(pi alpha / 2)^(1/alpha)) (an independent implementation), and its two
    representations (series for x > 1, Kanter's integral for x <= 1) agree where both converge. Measured:
    Laplace transform to 1e-12, scipy to 4e-10, series against integral to 1e-14."""
    from scipy.integrate import quad
    from scipy.stats import levy_stable

    for s in (0.3, 1.0, 3.0):
        lt = sum(quad(lambda x: math.exp(-s * x) * cr.one_sided_levy_density(np.array([x]), alpha)[0], lo, hi,
                      limit=400)[0] for lo, hi in ((0, 1), (1, np.inf)))
        assert lt == pytest.approx(math.exp(-(s**alpha)), rel=1e-9)
    x = np.geomspace(0.05, 50.0, 15)
    ref = levy_stable.pdf(x, alpha, 1.0, loc=0.0, scale=math.cos(math.pi * alpha / 2) ** (1 / alpha))
    np.testing.assert_allclose(cr.one_sided_levy_density(x, alpha), ref, rtol=1e-8)
    x = np.geomspace(1.0, 3.0, 9)
    y = x**-alpha
    series = alpha * cr._ml_series(y, alpha) * y ** (1 + 1 / alpha)
    np.testing.assert_allclose(series, cr._levy_kanter(x, alpha), rtol=1e-12)
    assert cr.one_sided_levy_density(np.array([0.0, -2.0]), alpha).tolist() == [0.0, 0.0]


# --- the model arches -------------------------------------------------------------------------------------------

def test_ctrw_arches_have_the_law_of_stats_ctrw():
    """ctrw_arches (vectorised) against stats.ctrw (walker by walker) in 1D: the MSD at several frames within 4
    standard errors; no jump before frame 2 (waits > t0 = 1); t0 rescales time (t0 = 10 at frame 10 t is t0 = 1
    at frame t, exactly in law); 'common' angles jump at the same frames, 'independent' ones almost never; the
    arches start at 0 and have the lengths asked for."""
    rng = np.random.default_rng(1)
    n, T = 3000, 2000
    mine = np.array([w[:, 0] for w in cr.ctrw_arches(0.3, [T + 1] * n, n_phi=1, rng=rng)])
    theirs = stats.ctrw(n, T, 0.3, rng)[:, :, 0]
    assert not mine[:, 1].any() and not theirs[:, 1].any()
    for f in (2, 10, 100, 2000):
        a, b = mine[:, f] ** 2, theirs[:, f] ** 2
        assert abs(a.mean() - b.mean()) < 4 * math.sqrt((a.var() + b.var()) / n), f
    scaled = np.array([w[:, 0] for w in cr.ctrw_arches(0.3, [1001] * n, n_phi=1, rng=rng, t0=10.0)])
    for f in (10, 100):
        a, b = scaled[:, 10 * f] ** 2, mine[:, f] ** 2
        assert abs(a.mean() - b.mean()) < 4 * math.sqrt((a.var() + b.var()) / n), f
    lengths = [1, 5, 400, 1201]
    common = cr.ctrw_arches(0.5, lengths * 50, n_phi=3, jumps="common", rng=rng)
    indep = cr.ctrw_arches(0.5, lengths * 50, n_phi=3, jumps="independent", rng=rng)
    assert [len(w) for w in common[:4]] == lengths and all(w.shape[1] == 3 for w in common + indep)
    assert all(not w[0].any() for w in common + indep)
    moved_c = np.concatenate([np.diff(w, axis=0) != 0 for w in common])
    moved_i = np.concatenate([np.diff(w, axis=0) != 0 for w in indep])
    # a frame where two jumps of one angle cancel is the only way 'common' angles can differ
    assert moved_c.any(axis=1).sum() > 1000
    assert (moved_c.all(axis=1) == moved_c.any(axis=1)).mean() > 0.99
    assert moved_i.all(axis=1).sum() < 0.01 * moved_i.any(axis=1).sum()
    with pytest.raises(ValueError):
        cr.ctrw_arches(1.0, [10], n_phi=1)
    with pytest.raises(ValueError):
        cr.ctrw_arches(0.5, [10], n_phi=1, jumps="copied")


def test_merged_chunks_equal_one_ensemble():
    rng = np.random.default_rng(2)
    lengths, life = paper_like(rng, 40, 10)
    walks = cr.ctrw_arches(0.4, lengths, n_phi=2, rng=rng)
    whole = stats.ensemble_tamsd(walks, life, TS, LAGS, margin=MARGIN)
    parts = [stats.ensemble_tamsd(walks[s:s + 7], life[s:s + 7], TS, LAGS, margin=MARGIN) for s in range(0, 40, 7)]
    merged = cr.merge_ensembles(parts)
    # the same with the part sizes given, and a part whose arches enter no T at all
    empty = stats.ensemble_tamsd(walks[:2], [1.0, 1.0], TS, LAGS, margin=MARGIN)
    explicit = cr.merge_ensembles([empty] + parts, sizes=[2] + [len(walks[s:s + 7]) for s in range(0, 40, 7)])
    for k in range(TS.size):
        np.testing.assert_array_equal(explicit.members[k], whole.members[k] + 2)
    np.testing.assert_array_equal(explicit.mean, whole.mean)
    np.testing.assert_array_equal(merged.count, whole.count)
    np.testing.assert_array_equal(merged.mean, whole.mean)
    for k in range(TS.size):
        np.testing.assert_array_equal(merged.delta2[k], whole.delta2[k])
        np.testing.assert_array_equal(merged.members[k], whole.members[k])


# --- A. the EB reference built like the data --------------------------------------------------------------------

BATCHES = 8


@pytest.fixture(scope="module")
def data():
    """300 arches (N(T) from 300 to 129, the paper's shape at a smaller size to keep the suite fast)."""
    return paper_like(np.random.default_rng(3), 300, 129)


@pytest.fixture(scope="module")
def direct(data):
    """The same ensemble simulated directly with stats.ctrw_events (1D walks, frame-sampled here), per batch:
    the EB of one angle, of two independent angles, and of the jump count's TAMSD
    delta_n^2(Delta, T) = frame mean of n(t + Delta) - n(t) (the part of the TAMSD that common jump times
    share), all through stats.ensemble_tamsd / eb_by_ratio."""
    lengths, life = data
    rng = np.random.default_rng(4)
    frames = np.arange(lengths.max())
    out = {"one": [], "two": [], "count": []}
    for _ in range(BATCHES):
        ev = stats.ctrw_events(2 * lengths.size, float(lengths.max()), 0.3, rng)
        paths, counts = [], []
        for i, n in enumerate(lengths):
            idx = [np.searchsorted(tau, frames[:n], side="right") for tau, _ in ev[2 * i: 2 * i + 2]]
            paths.append(np.stack([np.concatenate([[0.0], pos])[j] for (_, pos), j in zip(ev[2 * i: 2 * i + 2], idx)],
                                  axis=1))
            counts.append(idx[0].astype(np.float64))  # the jump count of the first angle's walk
        for key, walks in (("one", [p[:, :1] for p in paths]), ("two", paths)):
            out[key].append(stats.eb_by_ratio(stats.ensemble_tamsd(walks, life, TS, LAGS, margin=MARGIN), EDGES)[1])
        out["count"].append(stats.eb_by_ratio(_count_ensemble(counts, life), EDGES)[1])
    return {k: (np.mean(v, axis=0), np.std(v, axis=0, ddof=1) / math.sqrt(BATCHES)) for k, v in out.items()}


def _count_ensemble(counts, life):
    """TamsdEnsemble of the jump-count TAMSD (frames: sum_{t=0}^{T-D} [n(t+D) - n(t)] / (T - D + 1)) with the
    protocol of stats.ensemble_tamsd (alive for T + margin, Delta < T/2)."""
    rows = [[] for _ in TS]
    members = [[] for _ in TS]
    for i, n in enumerate(counts):
        cs = np.concatenate([[0.0], np.cumsum(n)])
        for k, T in enumerate(TS):
            if life[i] >= T + MARGIN and len(n) > T:
                row = np.full(LAGS.size, np.nan)
                ok = LAGS < 0.5 * T
                D = LAGS[ok]
                row[ok] = (cs[T + 1] - cs[D] - cs[T - D + 1]) / (T - D + 1)
                rows[k].append(row)
                members[k].append(i)
    d2 = [np.array(r).reshape(-1, LAGS.size) for r in rows]
    mean = np.full((TS.size, LAGS.size), np.nan)
    for k, T in enumerate(TS):
        ok = LAGS < 0.5 * T
        if len(d2[k]):
            mean[k, ok] = d2[k][:, ok].mean(axis=0)
    return stats.TamsdEnsemble(TS, LAGS, d2, [np.array(m, dtype=np.int64) for m in members], mean,
                               np.array([len(r) for r in d2]))


def _reference(data, n_phi, jumps, seed):
    lengths, life = data
    return cr.reference_eb(0.3, lengths, life, TS, LAGS, EDGES, n_phi=n_phi, jumps=jumps, margin=MARGIN,
                           batches=BATCHES, rng=np.random.default_rng(seed))


@pytest.fixture(scope="module")
def ref_one(data):
    return _reference(data, 1, "independent", 5)  # 1.4 s


@pytest.fixture(scope="module")
def ref_two(data):
    return _reference(data, 2, "independent", 6)  # 3.4 s


@pytest.fixture(scope="module")
def ref_common(data):
    return _reference(data, 2, "common", 7)  # 3.3 s


@pytest.mark.slow  # 9 s on 2 cores (measured 2026-12-17)
def test_reference_eb_one_and_two_independent_angles_against_direct_simulation(ref_one, ref_two, direct):
    """alpha = 0.3, the 12 Delta/T bins of analyze: reference_eb equals the direct simulation (stats.ctrw_events)
    within 4 combined standard errors in every bin, for one angle and for two independent angles; and two
    independent angles give half the EB of one (the TAMSD is a sum of two independent TAMSDs; exact in
    expectation), which the test resolves: EB(1) - EB(2) > 5 SE in every bin. Measured (these seeds): EB(1)
    0.93 +- 0.03 (Delta/T = 1.3e-3), 2.32 +- 0.09 (0.082), 4.35 +- 0.26 (0.39), direct 0.90 +- 0.06, 2.35 +- 0.13,
    4.5 +- 0.3; EB(2) 0.494 +- 0.017, 1.30 +- 0.06, 2.55 +- 0.13, direct 0.459 +- 0.012, 1.19 +- 0.04, 2.34 +-
    0.10; |z| <= 0.9 (one angle), <= 2.7 (two) and <= 2.2 (2 EB(2) against EB(1)), a common offset of all bins,
    which share their arches (with 24 batches 2 EB(2) against EB(1) gives |z| <= 0.65); EB(1) - EB(2) is 6 - 18
    SE."""
    one, two = ref_one, ref_two
    assert np.isfinite(one.eb).all() and np.isfinite(one.eb_se).all() and (one.eb_se > 0).all()
    assert one.count.tolist() == two.count.tolist() and one.count[0] == 300
    assert np.all(np.abs(z_scores(one.eb, one.eb_se, *direct["one"])) < 4)
    assert np.all(np.abs(z_scores(two.eb, two.eb_se, *direct["two"])) < 4)
    assert np.all(np.abs(z_scores(2 * two.eb, 2 * two.eb_se, one.eb, one.eb_se)) < 4)
    assert np.all(z_scores(one.eb, one.eb_se, two.eb, two.eb_se) > 5)
    # EB grows with Delta/T, far above the Delta/T -> 0 limit 0.803 at 0.1 (SPEC §5)
    assert np.all(np.diff(one.eb) > 0) and one.eb[one.xi_bin] > 2 * stats.eb_limit(0.3)
    # the spread of one data-sized ensemble is sqrt(batches) times the standard error of the mean
    np.testing.assert_allclose(one.eb_spread / math.sqrt(BATCHES), one.eb_se)


@pytest.mark.slow
def test_reference_eb_common_jump_times(ref_one, ref_two, ref_common, direct):
    """Two angles with common jump times (independent +-1 each): by the law of total variance over the jump
    signs, EB_common(N_phi) = EB_n + (EB_1 - EB_n) / N_phi, with EB_n that of the jump-count TAMSD (what the
    angles share) and EB_1 that of one angle; checked within 4 standard errors in every bin against EB_n and
    EB_1 simulated directly (|z| <= 1.1 measured). So the common variant keeps the one-walk EB only as
    Delta/T -> 0 (where EB_n -> EB_1: within 3 SE in the first bin, z = 1.6) and falls below it at larger Delta/T
    (by > 4 SE from the 0.082 bin up, 4.3 - 6.3 measured). Measured: 1.75 +- 0.04 against EB_1 = 2.32 +- 0.09
    and EB_1 / 2 (two independent angles) = 1.30 +- 0.06 at Delta/T = 0.082; 0.87 +- 0.03 against 0.93 +- 0.03
    at 1.3e-3. About 3 s beyond the fast tests' fixtures."""
    common, one = ref_common, ref_one
    eb_n, se_n = direct["count"]
    eb_1, se_1 = direct["one"]
    predicted = eb_n + (eb_1 - eb_n) / 2
    se_pred = np.sqrt((se_n / 2) ** 2 + (se_1 / 2) ** 2)
    assert np.all(np.abs(z_scores(common.eb, common.eb_se, predicted, se_pred)) < 4)
    assert abs(z_scores(common.eb, common.eb_se, one.eb, one.eb_se)[0]) < 3
    late = common.centres > 0.05
    assert np.all(z_scores(one.eb, one.eb_se, common.eb, common.eb_se)[late] > 4)
    # and above two independent angles (which share nothing): by 3.3 SE in the last bin, 5.6 - 11 SE below it
    assert np.all(z_scores(common.eb, common.eb_se, ref_two.eb, ref_two.eb_se) > 3)


def test_reference_xi_density(ref_one):
    """phi(xi) of the reference at the data's Delta/T ~ 0.1 bin (the nearest centre in log, 0.082): a density
    of mean ~1 (xi = delta^2 / <delta^2> per (Delta, T)) whose mass on [0, 6] is the fraction of xi there, with
    a standard error per histogram bin from the batches."""
    ref = ref_one
    assert ref.xi_bin == int(np.argmin(np.abs(np.log(ref.centres / 0.1))))
    c, dens, se = cr.xi_density(ref)
    xi = np.concatenate([x[ref.xi_bin] for x in ref.xi])
    assert xi.mean() == pytest.approx(1.0, abs=1e-12)  # each (Delta, T) column has mean 1 exactly
    assert (dens * np.diff(cr.XI_EDGES)).sum() == pytest.approx(np.mean([np.mean(x[ref.xi_bin] < 6.0)
                                                                         for x in ref.xi]), rel=1e-12)
    assert np.isfinite(se).all() and (se[dens > 0] > 0).all()
    # a broad distribution (EB ~ 2.4): a large mass near xi = 0 (arches that barely moved) and a long tail
    assert dens[0] > 0.5 and (dens[c > 3] > 0).any()


def test_reference_eb_of_an_ensemble_with_no_usable_arch():
    ref = cr.reference_eb(0.3, [100, 120], [100, 120], TS, LAGS, EDGES, n_phi=2, margin=MARGIN, batches=2,
                          rng=np.random.default_rng(6))
    assert np.isnan(ref.eb).all() and ref.xi_bin == -1 and ref.count.tolist() == [0] * TS.size
    with pytest.raises(ValueError):
        cr.reference_eb(0.3, [100], [100, 200], TS, LAGS, EDGES, n_phi=1)


def test_reference_eb_says_each_batch_as_it_ends():
    lines = []
    cr.reference_eb(0.3, [100, 120], [100, 120], TS, LAGS, EDGES, n_phi=2, margin=MARGIN, batches=3,
                    rng=np.random.default_rng(6), log=lines.append)
    assert lines == ["batch 1/3", "batch 2/3", "batch 3/3"]


# --- B. alpha from the exact mean TAMSD -------------------------------------------------------------------------

def test_tamsd_exact_form():
    a, T = 0.3, 1000.0
    D = np.array([1.0, 10.0, 100.0, 499.0])
    naive = (T ** (1 + a) - D ** (1 + a) - (T - D) ** (1 + a)) / ((1 + a) * (T - D))
    np.testing.assert_allclose(cr.tamsd_exact_form(D, T, a), naive, rtol=1e-10)
    # Delta << T: Delta T^(alpha - 1), where the naive form has lost every digit
    assert cr.tamsd_exact_form(1e-6, 1e6, a) == pytest.approx(1e-6 * 1e6 ** (a - 1), rel=1e-9)
    # alpha = 1 (normal diffusion): exactly Delta
    np.testing.assert_allclose(cr.tamsd_exact_form(D, T, 1.0), D, rtol=1e-12)


def _renewal_function(alpha, t_max, walkers, rng):
    """m(t) = <n(t)> at frames 0 .. t_max (jumps at times <= t) of Pareto renewals w = U^(-1/alpha), t0 = 1."""
    hist = np.zeros(t_max + 2)
    total = np.zeros(walkers)
    alive = np.arange(walkers)
    while alive.size:
        total[alive] += rng.random(alive.size) ** (-1.0 / alpha)
        alive = alive[total[alive] <= t_max]
        np.add.at(hist, np.ceil(total[alive]).astype(np.int64), 1)
    return np.cumsum(hist)[: t_max + 1] / walkers


def _expected_ensemble(alpha, Ts, lags, walkers, rng, n_first=704, n_last=303):
    """The noise-free ensemble: every arch's TAMSD replaced by the exact frame mean of the TAMSD of a 1D +-1
    CTRW, sum_{t=0}^{T-D} [m(t+D) - m(t)] / (T - D + 1) (unbiased jumps: the mean squared increment is the mean
    jump count), m(t) by Monte Carlo; N(T) falling as in the paper. Returns (ensemble, exact frame means)."""
    m = _renewal_function(alpha, int(Ts[-1]), walkers, rng)
    cs = np.concatenate([[0.0], np.cumsum(m)])
    mean = np.full((Ts.size, lags.size), np.nan)
    for k, T in enumerate(Ts):
        ok = lags < 0.5 * T
        D = lags[ok]
        mean[k, ok] = (cs[T + 1] - cs[D] - cs[T - D + 1]) / (T - D + 1)
    count = np.round(np.geomspace(n_first, n_last, Ts.size)).astype(np.int64)
    ens = stats.TamsdEnsemble(Ts, lags, [np.tile(mean[k], (count[k], 1)) for k in range(Ts.size)],
                              [np.arange(c) for c in count], mean, count)
    return ens, mean


@pytest.mark.parametrize("alpha,max_dev,new,old", [(0.3, 0.025, 0.3046, 0.3808), (0.6, 0.05, 0.5910, 0.6162)])
def test_exact_form_at_frame_level_and_noise_free_fits(alpha, max_dev, new, old):
    """How far the exact form holds for stats.ctrw's walks at frames, small T and t0 = 1 (its <x^2(t)> is not a
    pure power law: <n(t)> = K t^a - 1 + c t^(2a - 1) + ..., K = 1 / (Gamma(1-a) Gamma(1+a))): the exact frame
    mean of the TAMSD over K g(Delta, T) stays within 2.2 % (alpha = 0.3) and 4.4 % (0.6) at Delta >= 10 and
    T = 150 .. 5000 (measured; the tolerance is the next half percent; the Monte Carlo error of m(t) is 0.2 %).
    Fitted to those noise-free means (704 -> 303 arches as weights), the exact form gives alpha = 0.3046 and
    0.5910: a bias of +0.005 and -0.009 from t0 and frames, below the statistical error of the fit on ensembles
    of the paper's size (0.012 - 0.016, test_alpha_fits_over_replicate_ensembles); the paper's single lag reads
    0.381 and 0.616 (its Delta << T form alone: 0.377 and 0.625). Both measured values within 0.003 (the spread
    of the noise-free fit over Monte Carlo seeds is 0.001)."""
    rng = np.random.default_rng(7)
    ens, mean = _expected_ensemble(alpha, TS, LAGS, 200_000 if alpha < 0.5 else 60_000, rng)
    K = 1.0 / (math.gamma(1 - alpha) * math.gamma(1 + alpha))
    ratio = mean / (K * cr.tamsd_exact_form(LAGS[None, :], TS[:, None], alpha))
    use = np.isfinite(ratio) & (LAGS[None, :] >= MIN_LAG)
    assert np.abs(ratio[use] - 1).max() < max_dev
    fit = cr.fit_alpha_exact(ens, min_lag=MIN_LAG, resamples=0)
    assert fit.alpha == pytest.approx(new, abs=0.003)
    assert abs(fit.alpha - alpha) < 0.012
    assert fit.amplitude == pytest.approx(K, rel=0.1)  # the asymptotic <x^2(1)> of 1D +-1 jumps
    scaling = cr.fit_alpha_scaling(ens, OLD_LAG, resamples=0)
    assert scaling.alpha == pytest.approx(old, abs=0.003)
    assert scaling.alpha - alpha > 0.015


@pytest.fixture(scope="module")
def ensemble():
    """One synthetic ensemble of the paper's size: 704 -> 303 arches of N_phi = 5 independent angles, alpha = 0.3
    (alpha = 0.6 is tested over replicates: its bias of -0.8 errors from t0 makes a 3-error test of one ensemble
    fail about once in 20; this seed gave 0.566 +- 0.009 for it)."""
    alpha = 0.3
    rng = np.random.default_rng(8)
    lengths, life = paper_like(rng)
    walks = cr.ctrw_arches(alpha, lengths, n_phi=5, rng=rng)
    return alpha, walks, life, stats.ensemble_tamsd(walks, life, TS, LAGS, margin=MARGIN)


def test_fit_alpha_exact_on_one_ensemble(ensemble):
    """The exact-form fit recovers alpha = 0.3 within 3 bootstrap errors on one ensemble of the paper's size,
    with an error below 0.03 (measured: 0.313 +- 0.015); the old single-lag reading on the same ensemble
    (fit_alpha_scaling, whose point estimate is stats.fit_alpha_tamsd's) is off by more than 3 of its own
    errors (0.389 +- 0.009)."""
    alpha, walks, life, ens = ensemble
    fit = cr.fit_alpha_exact(ens, min_lag=MIN_LAG, resamples=100, rng=np.random.default_rng(9))
    assert fit.note is None and fit.resamples == 100
    assert 0 < fit.alpha_err < 0.03
    assert abs(fit.alpha - alpha) < 3 * fit.alpha_err
    assert fit.amplitude == pytest.approx(5 / (math.gamma(1 - alpha) * math.gamma(1 + alpha)), rel=0.25)
    assert set(fit.lags.tolist()) == set(LAGS[(LAGS >= MIN_LAG) & (LAGS < 2500)].tolist())
    np.testing.assert_array_equal(np.unique(fit.weights), np.unique(ens.count))
    old = cr.fit_alpha_scaling(ens, OLD_LAG, resamples=100, rng=np.random.default_rng(10))
    assert old.alpha == pytest.approx(stats.fit_alpha_tamsd(walks, life, TS, OLD_LAG, margin=MARGIN,
                                                            resamples=2)[0], abs=1e-12)
    assert old.alpha - alpha > 3 * old.alpha_err


def test_fit_alpha_exact_says_why_there_is_no_alpha():
    rng = np.random.default_rng(11)
    lengths, life = paper_like(rng, 30, 10)
    walks = cr.ctrw_arches(0.3, lengths, n_phi=1, rng=rng)
    ens = stats.ensemble_tamsd(walks, life, TS[:3], LAGS, margin=MARGIN)
    fit = cr.fit_alpha_exact(ens, min_lag=MIN_LAG, min_arches=10**6)
    assert math.isnan(fit.alpha) and math.isnan(fit.alpha_err) and "needs >= 2" in fit.note
    # the exact form itself (alpha = 0.4), three identical arches per T: alpha exactly, and no error (every
    # resample is the same ensemble: a spread of round-off measures nothing)
    exact = np.where(LAGS[None, :] < 0.5 * TS[:, None], cr.tamsd_exact_form(LAGS[None, :], TS[:, None], 0.4), np.nan)
    fit = cr.fit_alpha_exact(_identical(exact), min_lag=MIN_LAG)
    assert fit.alpha == pytest.approx(0.4, abs=1e-6) and fit.rms < 1e-6 and fit.amplitude == pytest.approx(1.0)
    assert math.isnan(fit.alpha_err) and fit.note is None
    # a power law alpha = 2.5 outside the searched range: no minimum inside
    fit = cr.fit_alpha_exact(_identical(np.where(np.isfinite(exact), LAGS[None, :] * TS[:, None] ** 1.5, np.nan)),
                             min_lag=1)
    assert math.isnan(fit.alpha) and "edge" in fit.note


def _identical(mean, copies=3):
    return stats.TamsdEnsemble(TS, LAGS, [np.tile(mean[k], (copies, 1)) for k in range(TS.size)],
                               [np.arange(copies)] * TS.size, mean, np.full(TS.size, copies))


@pytest.mark.slow
@pytest.mark.parametrize("alpha", [0.3, 0.6])
def test_alpha_fits_over_replicate_ensembles(alpha):
    """16 independent ensembles of the paper's size (704 -> 303 arches, N_phi = 5 independent angles, scaled
    grid, t0 = 1). The bias of the exact-form alpha is below its per-ensemble (bootstrap) error: sharply for the
    deterministic bias of the form for Pareto waits at these T / t0 (the fit of the noise-free frame means of
    test_exact_form_at_frame_level_and_noise_free_fits, here with 200 000 renewal walkers), and for the replicate
    mean up to 3 of its standard errors (a one-sided test of bias <= error that a true bias below the error
    passes). The bootstrap error agrees with the spread over replicates (ratio within 0.6 - 1.6, the 3-sigma
    range of a standard deviation of 16 values). The old single-lag reading is off by more than its own
    per-ensemble error, resolved by the replicates.

    Measured: alpha = 0.3, 100 replicates: new 0.3063 +- 0.0014 (sd 0.014, skewness 0.6, bootstrap 0.016;
    noise-free fit 0.305 - 0.307), old 0.3817 +- 0.0009 (sd 0.010, bootstrap 0.010); 16-replicate means over 6
    seeds 0.293 - 0.310 (this seed: 0.293 +- 0.003). alpha = 0.6, 40 replicates: new 0.5916 +- 0.0018 (sd 0.0116,
    bootstrap 0.0103; noise-free fit 0.591: a bias of -0.009 = 0.8 errors, -0.004 on the paper's grid, where
    T / t0 is 10x larger), old 0.6165 +- 0.0012 (sd 0.0076, bootstrap 0.0074). 25 s each (measured, 2 cores)."""
    rng = np.random.default_rng(12)
    new, err, old, err_old = [], [], [], []
    for _ in range(16):
        lengths, life = paper_like(rng)
        ens = stats.ensemble_tamsd(cr.ctrw_arches(alpha, lengths, n_phi=5, rng=rng), life, TS, LAGS, margin=MARGIN)
        fit = cr.fit_alpha_exact(ens, min_lag=MIN_LAG, resamples=100, rng=rng)
        scaling = cr.fit_alpha_scaling(ens, OLD_LAG, resamples=100, rng=rng)
        new.append(fit.alpha)
        err.append(fit.alpha_err)
        old.append(scaling.alpha)
        err_old.append(scaling.alpha_err)
    new, err, old, err_old = map(np.array, (new, err, old, err_old))
    sigma, se = float(np.median(err)), new.std(ddof=1) / 4
    noise_free = cr.fit_alpha_exact(_expected_ensemble(alpha, TS, LAGS, 200_000, rng)[0], min_lag=MIN_LAG,
                                    resamples=0).alpha
    assert abs(noise_free - alpha) < sigma
    assert abs(new.mean() - alpha) < sigma + 3 * se
    assert se < sigma / 2
    assert 0.6 < sigma / new.std(ddof=1) < 1.6
    assert old.mean() - alpha > float(np.median(err_old))
    assert old.mean() - alpha > 3 * old.std(ddof=1) / 4


@pytest.mark.slow
@pytest.mark.parametrize("alpha,new,old", [(0.3, 0.3008, 0.3768), (0.6, 0.5958, 0.6206)])
def test_noise_free_fits_on_the_paper_grid(alpha, new, old):
    """The paper's own grid (T = 1500 .. 5e4, margin 100, lags 1 .. 25000, the fit from Delta_0 = 100; t0 = 1):
    the exact-form fit of the noise-free frame means gives alpha = 0.3008 and 0.5958 (bias from t0 < 0.005), the
    paper's single lag (158) reads 0.377 and 0.621. Within 0.003 (Monte Carlo spread 0.001). 1.5 s."""
    Ts = np.unique(np.round(np.geomspace(1500, 50000, 10)).astype(np.int64))
    lags = np.unique(np.round(np.geomspace(1, 25000, 15)).astype(np.int64))
    ens, _ = _expected_ensemble(alpha, Ts, lags, 50_000, np.random.default_rng(13))
    assert cr.fit_alpha_exact(ens, resamples=0).alpha == pytest.approx(new, abs=0.003)
    assert cr.fit_alpha_scaling(ens, 158, resamples=0).alpha == pytest.approx(old, abs=0.003)
