"""warpgran.waiting_times on synthetic arches and samples with known answers."""

import math

import numpy as np
import pytest

from warpgran import stats
from warpgran import waiting_times as wt
from warpgran.errors import ConfigError


def pareto(rng, n, alpha, scale=1.0):
    return scale * rng.random(n) ** (-1.0 / alpha)


# ------------------------------------------------------------------------------------------------ detection
def test_detector_recovers_clear_jumps():
    """Jumps of N(0, 1) per angle under a jitter of 0.05 (20x smaller), waits >= t0 = 5 frames: a jump between
    segments of L1, L2 >= 5 frames gains L1 L2 / (L1 + L2) |Delta|^2 / sigma^2 >= 2.5 * 400 chi^2_3 against the
    BIC 4 ln(1500) = 29, missed only if chi^2_3 < 0.03 (probability ~1e-3); pure jitter gives a false jump in
    < 1 % of series. So recall and precision >= 0.98, and most jumps are found at their exact frame."""
    rng = np.random.default_rng(11)
    matched = exact = true = detected = 0
    for _ in range(20):
        x, tj = wt.synthetic_series(rng, 1500, 3, 0.6, jitter=0.05, jump_size=1.0, t0=5.0)
        dj = wt.detect_jumps(x)
        m, _, _ = wt.match_jumps(tj, dj, tolerance=2)
        matched, true, detected = matched + m, true + tj.size, detected + dj.size
        exact += wt.match_jumps(tj, dj, tolerance=0)[0]
    assert true > 150
    assert matched / true >= 0.98 and matched / detected >= 0.98
    assert exact / true >= 0.95


def test_detector_at_moderate_jitter_keeps_its_precision():
    """jitter / jump = 0.2, t0 = 1 (a third of the waits are under 4 frames, below what min_size = 2 resolves):
    recall falls (0.75-0.86 in tools/waiting_time_validation.py), precision must not (>= 0.99 there)."""
    rng = np.random.default_rng(12)
    matched = true = detected = 0
    for _ in range(15):
        x, tj = wt.synthetic_series(rng, 2000, 3, 0.6, jitter=0.2, jump_size=1.0)
        dj = wt.detect_jumps(x)
        matched, true, detected = matched + wt.match_jumps(tj, dj)[0], true + tj.size, detected + dj.size
    assert 0.65 <= matched / true <= 0.95
    assert matched / detected >= 0.97


def test_pure_jitter_gives_almost_no_jumps():
    """White jitter with a different scale per angle (0.1 to 3 degrees; each angle is standardised by its own
    MAD): the BIC penalty is above the 99th percentile of the best spurious split, so over 40 series the
    expected number of false jumps is < 0.4 and more than 2 has probability < 1 %."""
    rng = np.random.default_rng(13)
    false = 0
    for i in range(40):
        n_phi = 1 + i % 4
        scale = rng.uniform(0.1, 3.0, n_phi)
        false += wt.detect_jumps(150.0 + rng.normal(size=(1500, n_phi)) * scale).size
    assert false <= 2


def test_noise_scale_and_jitter_of_measure_the_jitter_not_the_jumps():
    rng = np.random.default_rng(14)
    xs = [wt.synthetic_series(rng, 3000, 3, 0.6, jitter=0.3, jump_size=2.0)[0] for _ in range(5)]
    assert wt.jitter_of(xs) == pytest.approx(0.3, rel=0.05)
    np.testing.assert_allclose(wt.noise_scale(xs[0]), 0.3, rtol=0.08)
    # the plain standard deviation of the differences counts the jumps as jitter (0.37 here)
    assert np.diff(xs[0], axis=0).std() / math.sqrt(2) > 0.33


def test_jump_size_of_recovers_the_jump_scale():
    rng = np.random.default_rng(15)
    pairs = [wt.synthetic_series(rng, 3000, 3, 0.6, jitter=0.05, jump_size=2.0, t0=5.0) for _ in range(10)]
    size = wt.jump_size_of([p[0] for p in pairs], [p[1] for p in pairs])
    assert size == pytest.approx(2.0, rel=0.1)


def test_synthetic_series_jumps_where_it_says():
    rng = np.random.default_rng(16)
    x, tj = wt.synthetic_series(rng, 500, 2, 0.5, jitter=0.0, jump_size=1.0)
    assert x.shape == (500, 2) and tj.dtype == np.int64
    moved = np.flatnonzero(np.any(np.diff(x, axis=0) != 0.0, axis=1)) + 1
    np.testing.assert_array_equal(moved, tj)
    assert np.all(x[0] == 150.0)
    y, _ = wt.synthetic_series(np.random.default_rng(16), 500, 2, 0.5, jitter=0.0, jump_size=1.0)
    np.testing.assert_array_equal(x, y)


def test_match_jumps_is_one_to_one():
    assert wt.match_jumps([10, 11, 50], [10, 49, 80], tolerance=2) == (2, 2 / 3, 2 / 3)
    assert wt.match_jumps([10], [12], tolerance=1)[0] == 0
    m, r, p = wt.match_jumps([], [5])
    assert m == 0 and math.isnan(r) and p == 0.0


# -------------------------------------------------------------------------------------------- waiting times
def test_waiting_times_hand_examples():
    w, c = wt.waiting_times([3, 7], 10)
    np.testing.assert_array_equal(w, [3, 4, 3])
    np.testing.assert_array_equal(c, [True, False, True])
    w, c = wt.waiting_times([3, 7], 10, first="complete")
    np.testing.assert_array_equal(c, [False, False, True])
    w, c = wt.waiting_times([3, 7], 10, first="drop")
    np.testing.assert_array_equal(w, [4, 3])
    np.testing.assert_array_equal(c, [False, True])
    w, c = wt.waiting_times([4], 10)
    np.testing.assert_array_equal(w, [4, 6])
    np.testing.assert_array_equal(c, [True, True])
    w, c = wt.waiting_times(np.array([1, 2, 9]), 10)
    np.testing.assert_array_equal(w, [1, 1, 7, 1])
    assert w.sum() == 10


def test_waiting_times_without_a_jump():
    for first in ("censored", "complete"):
        w, c = wt.waiting_times([], 25, first=first)
        np.testing.assert_array_equal(w, [25])
        np.testing.assert_array_equal(c, [True])
    w, c = wt.waiting_times([], 25, first="drop")
    assert w.size == 0 and c.size == 0


def test_first_wait_treatment_on_ctrw_windows():
    """A CTRW (alpha = 0.3) watched from frame 0 (a fresh wait starts with the recording) and one watched from
    t = 1e5 on (aged): the waits after the first jump give alpha in both; right-censoring the first wait
    biases alpha low in both (0.27 fresh, ~0.02 aged, where the first wait is a forward recurrence time)."""
    rng = np.random.default_rng(17)
    alpha, frames = 0.3, 3000
    for start in (0.0, 1e5):
        drop, cens = [], []
        for _ in range(3000):
            t = stats._jump_times(start + frames - 1, alpha, rng, 1.0, None)
            j = np.unique(np.ceil(t[t > start] - start).astype(np.int64))
            drop.append(wt.waiting_times(j, frames, first="drop"))
            cens.append(wt.waiting_times(j, frames, first="censored"))
        fit_drop, fit_cens = (wt.pareto_tail_mle(np.concatenate([p[0] for p in parts]),
                                                 np.concatenate([p[1] for p in parts]), t_min=10)
                              for parts in (drop, cens))
        assert fit_drop[1] - 0.005 <= alpha <= fit_drop[2] + 0.005, (start, fit_drop)
        assert fit_cens[2] < alpha - 0.01, (start, fit_cens)


# --------------------------------------------------------------------------------------------- Pareto tail
def test_pareto_tail_mle_hand_computation():
    # continuous: waits 2, 4, 8 (censored), 16 above t_min = 2: r = 3, S = (0 + 1 + 2 + 3) ln 2
    a, lo, hi = wt.pareto_tail_mle([2.0, 4.0, 8.0, 16.0, 1.5], [False, False, True, False, False], t_min=2.0,
                                   discrete=False)
    S = 6.0 * math.log(2.0)
    assert a == pytest.approx(3.0 / S, rel=1e-12)
    # Gamma(3, 1) quantiles 0.6186721 (2.5 %) and 7.2246877 (97.5 %): chi^2_6 / 2
    assert lo == pytest.approx(0.6186721 / S, rel=1e-6) and hi == pytest.approx(7.2246877 / S, rel=1e-6)
    # whole periods: t_min = 10 -> integer waits >= 10, tau = 9.5
    a, _, _ = wt.pareto_tail_mle([10, 12, 20, 3, 9], [False, True, False, False, False], t_min=10)
    assert a == pytest.approx(2.0 / (math.log(10 / 9.5) + math.log(12 / 9.5) + math.log(20 / 9.5)), rel=1e-12)
    # t_min = 9.2 selects the same integer waits (>= 10)
    assert wt.pareto_tail_mle([10, 12, 20, 3, 9], [False, True, False, False, False], t_min=9.2)[0] == a
    # no complete wait in the tail: no estimate
    assert all(math.isnan(v) for v in wt.pareto_tail_mle([30, 5], [True, False], t_min=10))
    # every tail wait at tau (continuous): S = 0, the likelihood is unbounded; no estimate, not [inf, inf]
    assert all(math.isnan(v) for v in wt.pareto_tail_mle([5.0, 5.0, 3.0], [False, False, False], t_min=5.0,
                                                         discrete=False))


def test_pareto_tail_mle_without_censoring_is_hill_with_the_chi2_interval():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(18)
    w = pareto(rng, 300, 0.4, scale=2.0)
    t_min = 3.0
    a, lo, hi = wt.pareto_tail_mle(w, np.zeros(w.size, bool), t_min=t_min, discrete=False)
    tail = w[w >= t_min]
    S = np.log(tail / t_min).sum()
    assert a == pytest.approx(tail.size / S, rel=1e-12)
    assert lo == pytest.approx(scipy_stats.chi2.ppf(0.025, 2 * tail.size) / (2 * S), rel=1e-9)
    assert hi == pytest.approx(scipy_stats.chi2.ppf(0.975, 2 * tail.size) / (2 * S), rel=1e-9)
    a90 = wt.pareto_tail_mle(w, np.zeros(w.size, bool), t_min=t_min, discrete=False, confidence=0.9)
    assert lo < a90[1] < a < a90[2] < hi


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("alpha", [0.3, 0.6])
def test_pareto_tail_mle_coverage(alpha, discrete):
    """400 seeded samples of Pareto waits (scale 1) under independent Pareto censoring (about a third
    censored), whole periods (floor(w) + Bernoulli(frac w), the frame rounding of a uniform phase) or not; the
    95 % interval must cover the true alpha in 380 +- 13 of them (3 binomial standard deviations)."""
    rng = np.random.default_rng(19 + int(10 * alpha) + discrete)
    covered = 0
    for _ in range(400):
        w, c = pareto(rng, 600, alpha), pareto(rng, 600, 0.5, scale=30.0)
        if discrete:
            w = np.maximum(1.0, np.floor(w) + (rng.random(w.size) < w % 1.0))
            c = np.floor(c) + (rng.random(c.size) < c % 1.0)
        _, lo, hi = wt.pareto_tail_mle(np.minimum(w, c), c < w, t_min=10 if discrete else 1.0, discrete=discrete)
        covered += lo <= alpha <= hi
    assert 367 <= covered <= 393


def test_wait_distribution_is_kaplan_meier_of_the_waits():
    w, c = wt.waiting_times([3, 7, 8], 20, first="drop")
    km = wt.wait_distribution(w, c)
    # waits 4, 1, 12 (censored): S drops to 2/3 at 1, to 1/3 at 4, censored at 12
    np.testing.assert_allclose(km.time, [1, 4])
    np.testing.assert_allclose(km.survival, [2 / 3, 1 / 3])
    assert km.n_censored == 1


# ------------------------------------------------------------------------------------ many series at once
@pytest.mark.parametrize("workers", [1, 2])
def test_detect_all_gives_each_series_its_own_jumps_in_order(monkeypatch, workers):
    """Six series of different lengths (the longest is detected first in processes): each gets exactly the jumps
    detect_jumps gives it alone, in the input's order, in this process or in two (SERIAL_FRAMES lowered so that
    these small series do go to the processes), with a start line and a progress line after each series."""
    rng = np.random.default_rng(40)
    series = [wt.synthetic_series(rng, f, 2, 0.5, jitter=0.1, jump_size=1.0)[0] for f in (300, 900, 120, 600, 50, 400)]
    expected = [wt.detect_jumps(x) for x in series]
    monkeypatch.setattr(wt, "SERIAL_FRAMES", 0)
    lines = []
    got = wt.detect_all(series, workers=workers, log=lines.append, log_interval=0.0)
    assert len(got) == len(series)
    for g, e in zip(got, expected):
        np.testing.assert_array_equal(g, e)
    assert lines[0] == "jump detection: 6 series, 2370 frames" + (", 2 processes" if workers == 2 else "")
    assert any(line.startswith("jump detection: ") and "/6 series" in line for line in lines[1:])


def test_python_m_warpgran_runs_no_command_in_a_spawned_process():
    """A process that multiprocessing spawns (analyze's jump detection) imports the parent's main module as
    __mp_main__: ``python -m warpgran``'s must then not run the command again (it would parse the child's argv)."""
    import subprocess
    import sys

    code = "import runpy; runpy.run_module('warpgran.__main__', run_name='__mp_main__'); print('imported')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout == "imported\n", proc.stderr[-500:]


def test_detect_all_refuses_a_bad_worker_count():
    with pytest.raises(ConfigError, match="workers"):
        wt.detect_all([np.zeros((30, 1))], workers=0)


# ------------------------------------------------------------------------------------------- event counts
def test_event_counts_hand_example():
    ev = wt.event_counts([[5, 10, 20], [1], [30]], 15, frames=[40, 40, 10])
    np.testing.assert_array_equal(ev.series, [0, 1])
    np.testing.assert_array_equal(ev.counts, [2, 1])
    assert ev.eb == pytest.approx(np.var([2, 1]) / 1.5**2) and math.isnan(ev.eb_limit)
    assert math.isnan(wt.event_counts([[20]], 10).eb)


def test_event_counts_of_one_series_have_no_eb():
    """One series' count n = 3 has no spread to measure: Var(n) = 0 over one series is not an EB of 0 (the value
    of a deterministic clock); the EB is undefined, NaN, as it is for measure()'s longest T held by one arch."""
    ev = wt.event_counts([[5, 10, 20], [1]], 30, frames=[40, 10])
    np.testing.assert_array_equal(ev.counts, [3])
    assert math.isnan(ev.eb)
    assert math.isnan(wt.event_counts([[5, 10, 20]], 30).eb)
    # two series (counts 3 and 1) do: Var = 1, <n>^2 = 4
    assert wt.event_counts([[5, 10, 20], [1]], 30).eb == pytest.approx(0.25)


def test_event_count_eb_reaches_the_trap_model_limit():
    """EB of n(T) for Pareto renewals, alpha = 0.5, T = 1e6 frames, 4000 series: the limit 2 Gamma(1.5)^2 - 1
    = 0.5708; the standard error from 8 batches of 500 is ~0.006, and the finite-T excess (SPEC §5: +0.012 at
    alpha = 0.3, T = 1e6; smaller at 0.5) is allowed 0.01. Exponential waits of the same mean count give ~0."""
    rng = np.random.default_rng(20)
    T, alpha = 1_000_000, 0.5
    jumps = [np.ceil(stats._jump_times(float(T), alpha, rng, 1.0, None)) for _ in range(4000)]
    ev = wt.event_counts(jumps, T, alpha=alpha)
    assert ev.eb_limit == pytest.approx(2.0 * math.gamma(1.5) ** 2 - 1.0)
    batches = [wt.event_counts(jumps[k::8], T).eb for k in range(8)]
    se = np.std(batches, ddof=1) / math.sqrt(8)
    assert se < 0.02
    assert abs(ev.eb - ev.eb_limit) <= 3.0 * se + 0.01, (ev.eb, se)
    poisson = [np.cumsum(rng.exponential(1000.0, 2000)) for _ in range(500)]
    assert wt.event_counts(poisson, T).eb < 0.01


@pytest.mark.parametrize("kind, m, low", [("exponential", 60, 0.8), ("pareto", 60, 0.8),
                                          ("exponential", wt.EB_SE_MIN_SERIES, 0.65),
                                          ("pareto", wt.EB_SE_MIN_SERIES, 0.65)])
def test_event_count_eb_se_is_the_spread_over_independent_ensembles(kind, m, low):
    """The bootstrap se of EB_n from one ensemble of m series estimates the standard deviation of EB_n over
    independent ensembles of m: exponential waits of mean 10 (Poisson counts, EB ~ 1/20) and Pareto waits of
    alpha = 0.5 (EB ~ 0.6), T = 200, 160 ensembles each. Measured mean se / spread: 0.97 and 0.94 at 60 series,
    0.79 and 1.00 at the fewest an error is given for (10; 0.37 at 2, which is why none is given there). The
    spread of 160 ensembles is known to ~6 %; a bootstrap's small-sample shortfall is allowed down to ``low``."""
    rng = np.random.default_rng(31)
    T = 200

    def series():
        if kind == "exponential":
            return np.cumsum(rng.exponential(10.0, 80))
        return np.ceil(stats._jump_times(float(T), 0.5, rng, 1.0, None))

    got = [wt.event_counts([series() for _ in range(m)], T, resamples=200, rng=np.random.default_rng(k))
           for k in range(160)]
    spread = np.std([g.eb for g in got], ddof=1)
    ratio = np.mean([g.eb_se for g in got]) / spread
    assert low < ratio < 1.2, (ratio, spread)


def test_event_count_eb_se_is_nan_where_it_understates_or_measures_nothing():
    """Counts 3, 1, 2, 3, 1, ... : an error from EB_SE_MIN_SERIES series on, none with one fewer (it would
    understate the spread); equal counts: EB = 0 and every resample gives 0, a spread of round-off, no error."""
    k = wt.EB_SE_MIN_SERIES
    pattern = [[5, 10, 20], [1], [3, 4]]
    jumps = [pattern[i % 3] for i in range(k)]
    assert math.isfinite(wt.event_counts(jumps[:k - 1], 30).eb) and math.isnan(wt.event_counts(jumps[:k - 1], 30).eb_se)
    assert wt.event_counts(jumps, 30).eb_se > 0
    same = [wt.event_counts(jumps, 30).eb_se for _ in range(2)]
    assert same[0] == same[1]  # the default generator is seeded: the same data give the same error
    equal = wt.event_counts([[5, 10]] * k, 30)
    assert equal.eb == 0.0 and math.isnan(equal.eb_se)


# ---------------------------------------------------------------------------------------------- the inputs
def test_inputs_are_not_mutated():
    rng = np.random.default_rng(21)
    x, tj = wt.synthetic_series(rng, 400, 2, 0.5, jitter=0.1, jump_size=1.0)
    copies = x.copy(), tj.copy()
    dj = wt.detect_jumps(x)
    w, c = wt.waiting_times(tj, 400)
    wc = w.copy(), c.copy()
    wt.pareto_tail_mle(w, c, t_min=2)
    wt.wait_distribution(w, c)
    wt.event_counts([tj, dj], 200)
    wt.jitter_of([x])
    wt.jump_size_of([x], [tj])
    np.testing.assert_array_equal(x, copies[0])
    np.testing.assert_array_equal(tj, copies[1])
    np.testing.assert_array_equal(w, wc[0])
    np.testing.assert_array_equal(c, wc[1])


@pytest.mark.parametrize("call, name", [
    (lambda: wt.detect_jumps(np.zeros(100)), "series"),
    (lambda: wt.detect_jumps(np.zeros((1, 3))), "series"),
    (lambda: wt.detect_jumps(np.full((50, 2), np.nan)), "series"),
    (lambda: wt.detect_jumps(np.zeros((50, 2)), min_size=0), "min_size"),
    (lambda: wt.detect_jumps(np.zeros((50, 2)), penalty=0.0), "penalty"),
    (lambda: wt.detect_jumps(np.zeros((50, 2)), sigma=[1.0, 1.0, 1.0]), "sigma"),
    (lambda: wt.waiting_times([5, 3], 10), "jumps"),
    (lambda: wt.waiting_times([0, 3], 10), "jumps"),
    (lambda: wt.waiting_times([3, 10], 10), "jumps"),
    (lambda: wt.waiting_times([2.5], 10), "jumps"),
    (lambda: wt.waiting_times([], 0), "frames"),
    (lambda: wt.waiting_times([3], 10, first="left"), "first"),
    (lambda: wt.pareto_tail_mle([5, 6], [False, False], t_min=0), "t_min"),
    (lambda: wt.pareto_tail_mle([5, 6], [False, False], t_min=-2), "t_min"),
    (lambda: wt.pareto_tail_mle([5, 6], [False, False], t_min=float("nan")), "t_min"),
    (lambda: wt.pareto_tail_mle([], [], t_min=2), "waits"),
    (lambda: wt.pareto_tail_mle([[5, 6]], [[False, False]], t_min=2), "waits"),
    (lambda: wt.pareto_tail_mle([5, 0], [False, False], t_min=2), "waits"),
    (lambda: wt.pareto_tail_mle([5, 6.5], [False, False], t_min=2), "waits"),
    (lambda: wt.pareto_tail_mle([5, 6], [False], t_min=2), "censored"),
    (lambda: wt.pareto_tail_mle([5, 6], [False, False], t_min=2, confidence=1.0), "confidence"),
    (lambda: wt.wait_distribution([], []), "waits"),
    (lambda: wt.measure([], t_min=-1.0), "t_min"),
    (lambda: wt.measure([np.zeros((5, 2))], t_min=float("nan")), "t_min"),
    (lambda: wt.measure([], confidence=95), "confidence"),
    (lambda: wt.measure(np.zeros((100, 2))), "series_list"),
    (lambda: wt.event_counts([], 10), "jumps_per_series"),
    (lambda: wt.event_counts([[1]], 0), "T"),
    (lambda: wt.event_counts([[1], [2]], 10, frames=[5]), "frames"),
    (lambda: wt.jitter_of([]), "series_list"),
    (lambda: wt.jitter_of([np.zeros(10)]), "series_list[0]"),
    (lambda: wt.jump_size_of([np.zeros((10, 2))], []), "jumps_list"),
    (lambda: wt.synthetic_series(np.random.default_rng(0), 100, 2, 0.5, jitter=-1.0, jump_size=1.0), "jitter"),
    (lambda: wt.synthetic_series(np.random.default_rng(0), 100, 0, 0.5, jitter=0.1, jump_size=1.0), "n_phi"),
    (lambda: wt.synthetic_series(np.random.default_rng(0), 100, 2, 0.0, jitter=0.1, jump_size=1.0), "alpha"),
    (lambda: wt.synthetic_series(np.random.default_rng(0), 100, 2, 0.5, jitter=0.1, jump_size=0.0), "jump_size"),
])
def test_bad_input_is_refused_with_one_line_naming_the_argument(call, name):
    with pytest.raises(ConfigError) as err:
        call()
    message = str(err.value)
    assert message.startswith((name + " ", name + ":")), message
    assert "\n" not in message


def test_degenerate_series_have_no_jumps():
    assert wt.detect_jumps(np.full((100, 3), 150.0)).size == 0  # no jitter, no jump
    assert wt.detect_jumps(np.random.default_rng(0).normal(size=(3, 2))).size == 0  # too short to split
    step = np.concatenate([np.zeros((50, 1)), np.ones((50, 1))]) + np.random.default_rng(1).normal(0, 0.01, (100, 1))
    np.testing.assert_array_equal(wt.detect_jumps(step), [50])


def _steps(jumps, frames=100, n_phi=2, seed=0):
    """Angles constant between ``jumps`` (each a 1 degree step of every angle) under a jitter of 0.01 degrees."""
    x = np.zeros((frames, n_phi))
    for j in jumps:
        x[j:] += 1.0
    return 150.0 + x + np.random.default_rng(seed).normal(0.0, 0.01, x.shape)


def test_draw_marks_the_censored_waits_and_anchors_the_tail_where_the_fit_starts():
    """Two series of 100 frames with jumps at (30, 60) and (20, 70, 90): the first waits dropped, the waits are
    30, 40 (censored) and 50, 20, 10 (censored). Kaplan-Meier by hand: S = 3/4 at 20 (4 at risk), 1/2 at 30,
    0 at 50; the censored waits sit on the curve at S(10) = 1 and S(40) = 1/2, and must be marked there. The
    tail fit (t_min = 20: waits >= 20, tau = 19.5, r = 3 of 20, 30, 40, 50) models P(wait > t) =
    P(wait >= 20) (t / tau)^-alpha = (t / 19.5)^-alpha, all four waits >= 20 being at least 20."""
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    got = wt.measure([_steps([30, 60]), _steps([20, 70, 90], seed=1)], t_min=20)
    assert (got["waits"], got["censored"]) == (5, 2)
    alpha = 3.0 / sum(math.log(w / 19.5) for w in (20, 30, 40, 50))
    assert got["alpha_wait"] == pytest.approx(alpha, rel=1e-12)
    fig, axes = plt.subplots(1, 2)
    try:
        wt.draw(got, axes)
        marks = [ln for ln in axes[0].get_lines() if ln.get_marker() == "|"]
        assert len(marks) == 1
        np.testing.assert_allclose(marks[0].get_xdata(), [10, 40])
        np.testing.assert_allclose(marks[0].get_ydata(), [1.0, 0.5])
        fit = [ln for ln in axes[0].get_lines() if ln.get_linestyle() == "--"]
        assert len(fit) == 1
        x, y = np.asarray(fit[0].get_xdata()), np.asarray(fit[0].get_ydata())
        np.testing.assert_allclose(y, (x / 19.5) ** -alpha, rtol=1e-12)
        assert axes[0].collections  # the bands
        # the curve: S = 1 from one period, 3/4 from 20, 1/2 from 30 drawn on up to 50, where S falls to 0 (no
        # place on a log axis): the last positive step is not lost
        (curve,) = [ln for ln in axes[0].get_lines() if ln.get_drawstyle() == "steps-post"]
        np.testing.assert_allclose(curve.get_xdata(), [1, 20, 30, 50])
        np.testing.assert_allclose(curve.get_ydata(), [1.0, 0.75, 0.5, 0.5])
        # the EB panel: one point per T that two or more arches lasted, with the number of arches behind it
        # written beside it, hollow and without an error bar (two arches are too few for one)
        rows = [r for r in got["event_counts"] if math.isfinite(r["eb"])]
        assert rows and all(r["arches"] == 2 and math.isnan(r["eb_se"]) for r in rows)
        assert [t.get_text() for t in axes[1].texts] == ["n=2"] * len(rows)
        assert not axes[1].containers
        (hollow,) = [ln for ln in axes[1].get_lines() if ln.get_marker() == "o"]
        assert hollow.get_markerfacecolor() == "none" and len(hollow.get_xdata()) == len(rows)
    finally:
        plt.close(fig)


def test_draw_of_censored_waits_only_says_so():
    """Jumps at 30 only: the one wait after it (70 frames) is censored; no event, S = 1 throughout, no tail."""
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    got = wt.measure([_steps([30])])
    assert (got["waits"], got["censored"]) == (1, 1) and math.isnan(got["alpha_wait"])
    fig, axes = plt.subplots(1, 2)
    try:
        said = wt.draw(got, axes)
        marks = [ln for ln in axes[0].get_lines() if ln.get_marker() == "|"]
        np.testing.assert_allclose(marks[0].get_xdata(), [70])
        np.testing.assert_allclose(marks[0].get_ydata(), [1.0])
        assert any("no complete wait" in line for line in said)
        # one arch that lasted every T: counts, but no EB (one series has no spread), and the panel says why
        assert got["event_counts"] and all(math.isnan(r["eb"]) for r in got["event_counts"])
        assert "no EB of n(T): fewer than 2 arches lasted any T, or none had an event" in said
    finally:
        plt.close(fig)


def test_summarize_censors_a_failed_replicas_waits_at_its_last_sound_look(tmp_path):
    """A censored replica with jumps at 30 and 60 of 100 frames (waits 30, and 40 censored) and a failed one whose
    series has jumps at 20 and 50 and is sound up to healthy_until = 80 periods (frames 0 .. 80), garbage after:
    its waits 30, and 31 censored at the last sound look, are observations, not dropped. Pooled: 4 waits, 2
    censored, Kaplan-Meier S(30) = 1 - 2/4 = 1/2."""
    from warpgran.analyze import summarize
    from warpgran.io import ResultsWriter, read_ensemble

    failed = _steps([20, 50], seed=1)
    failed[81:] += np.random.default_rng(2).normal(0.0, 30.0, (19, 2))  # the numerical trouble after the look
    path = tmp_path / "failed.h5"
    with ResultsWriter(path, attrs={"scene": "synthetic", "steps_per_period": 1000}) as w:
        w.add_replica(angles=[150.0, 150.0], series=_steps([30, 60]), gamma=8.4, outlet_width=4.2,
                      unclog_time=np.nan, censored=True, grains_left=100, arch_size=4, t_max=100.0, seed=1,
                      pool_state=0, failed=False)
        w.add_replica(angles=[150.0, 150.0], series=failed, gamma=8.4, outlet_width=4.2, unclog_time=np.nan,
                      censored=False, grains_left=100, arch_size=4, t_max=100.0, seed=2, pool_state=1, failed=True,
                      healthy_until=80.0)
    summary, _ = summarize(read_ensemble([path]), waiting_times=True, reference_batches=2)
    got = summary[0]["arches"]["2"]["waiting_times"]
    assert (got["waits"], got["censored"], got["series_used"]) == (4, 2, 2)
    assert got["psi"]["t"] == [30.0] and got["psi"]["survival"] == [0.5]
    assert got["psi"]["censored_t"] == [31.0, 40.0]


def test_a_failed_replicas_arch_size_is_measured_where_no_sound_replica_has_it(tmp_path):
    """A sound replica of N_phi = 2 and a failed one of N_phi = 3 (jumps at 20 and 50, sound up to 80 periods):
    the failed one's waits (30, and 31 censored at its last sound look) are measured under N_phi = 3, whose TAMSD
    numbers say there is no usable series; they used to be left out without a word."""
    from warpgran.analyze import summarize
    from warpgran.io import ResultsWriter, read_ensemble

    failed = np.concatenate([_steps([20, 50], seed=1), 150.0 + np.zeros((100, 1))], axis=1)
    failed[81:] += np.random.default_rng(2).normal(0.0, 30.0, (19, 3))
    path = tmp_path / "failed.h5"
    with ResultsWriter(path, attrs={"scene": "synthetic", "steps_per_period": 1000}) as w:
        w.add_replica(angles=[150.0, 150.0], series=_steps([30, 60]), gamma=8.4, outlet_width=4.2,
                      unclog_time=np.nan, censored=True, grains_left=100, arch_size=4, t_max=100.0, seed=1,
                      pool_state=0, failed=False)
        w.add_replica(angles=[150.0] * 3, series=failed, gamma=8.4, outlet_width=4.2, unclog_time=np.nan,
                      censored=False, grains_left=100, arch_size=5, t_max=100.0, seed=2, pool_state=1, failed=True,
                      healthy_until=80.0)
    summary, _ = summarize(read_ensemble([path]), waiting_times=True, reference_batches=2)
    arches = summary[0]["arches"]
    assert set(arches) == {"2", "3"}
    got = arches["3"]["waiting_times"]
    assert (got["waits"], got["censored"], got["series_used"], got["series_failed"]) == (2, 1, 1, 1)
    assert got["psi"]["t"] == [30.0] and got["psi"]["censored_t"] == [31.0]
    assert arches["3"]["n_arches"] == 0 and arches["3"]["alpha_tamsd"] is None
    summary, _ = summarize(read_ensemble([path]), reference_batches=2)  # without the waiting times: no N_phi = 3
    assert set(summary[0]["arches"]) == {"2"}


@pytest.mark.slow  # measured 4-12 s
def test_analyze_measures_the_waits_of_a_synthetic_results_file(tmp_path, capsys):
    """``warpgran analyze --waiting-times`` end to end on a results file of known truth: 60 censored arches whose
    angle series are a Pareto CTRW (alpha = 0.3) of 1500 frames with a tenth of a jump's jitter. The measured
    alpha's interval holds 0.3, the waits and the EB of n(T) are in summary.json, and the figure is written."""
    import json

    from warpgran.cli import main
    from warpgran.io import ResultsWriter

    rng = np.random.default_rng(12)
    path = tmp_path / "ctrw.h5"
    with ResultsWriter(path, attrs={"scene": "synthetic", "steps_per_period": 1000}) as w:
        for k in range(60):
            series, _ = wt.synthetic_series(rng, 1500, 3, 0.3, jitter=0.1, jump_size=1.0)
            w.add_replica(angles=series[0], series=series, gamma=8.4, outlet_width=4.2, unclog_time=np.nan,
                          censored=True, grains_left=100, arch_size=5, t_max=1500.0, seed=k + 1, pool_state=k,
                          failed=False)
    out = tmp_path / "analysis"
    assert main(["analyze", str(path), "--out", str(out), "--waiting-times", "--reference-batches", "2",
                 "--workers", "2"]) == 0
    # the jump detection says what it does (90 000 frames: fewer than SERIAL_FRAMES, so in this process)
    printed = capsys.readouterr()
    assert "N_phi = 3: jump detection: 60 series, 90000 frames\n" in printed.err
    doc = json.loads((out / "summary.json").read_text())
    got = doc["groups"][0]["arches"]["3"]["waiting_times"]
    lo, hi = got["alpha_wait_ci"]
    assert lo < 0.3 < hi and got["series_used"] == 60 and got["waits"] > 300
    assert got["event_counts"] and all(r["arches"] == 60 for r in got["event_counts"])
    # 60 arches: every EB has its bootstrap error, a fraction of the EB (~0.7 at alpha = 0.3 and a few
    # hundred events per arch), not 0 and not all of it
    assert all(0.02 * r["eb"] < r["eb_se"] < 0.5 * r["eb"] for r in got["event_counts"])
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2)
    try:
        wt.draw(got, axes)
        (bars,) = axes[1].containers
        ys = [seg[:, 1] for seg in bars.lines[2][0].get_segments()]
        np.testing.assert_allclose([y[1] - y[0] for y in ys], [2 * r["eb_se"] for r in got["event_counts"]])
        assert not [ln for ln in axes[1].get_lines() if ln.get_marker() == "o" and ln.get_markerfacecolor() == "none"]
    finally:
        plt.close(fig)
    assert "waiting_times_gamma8.4_L4.2_nphi3.png" in doc["figures"]
    assert "alpha_wait = " in printed.out


def test_measure_recovers_a_ctrw_and_flags_creep():
    """measure() on 40 Pareto-CTRW series (alpha = 0.3, jitter a tenth of a jump): its interval holds 0.3, the
    residuals about the segment means are white (lag-1 correlation ~ 0), and the T-grid stops at the longest
    series. The control: angles that creep (a random walk under the same jitter) give residuals correlated
    from frame to frame and no heavy tail (alpha_wait > 1): what the data's numbers are read against
    (docs/statistics.md)."""
    rng = np.random.default_rng(3)
    series = [wt.synthetic_series(rng, 1500, 3, 0.3, jitter=0.1, jump_size=1.0)[0] for _ in range(40)]
    got = wt.measure(series, alpha_reference={"tamsd": 0.3})
    lo, hi = got["alpha_wait_ci"]
    assert lo < 0.3 < hi and got["series_used"] == 40 and abs(got["residual_lag1"]) < 0.05
    assert [r["T"] for r in got["event_counts"]] == [50, 100, 200, 500, 1000]
    assert got["event_counts"][0]["eb_limit_alpha_tamsd"] == pytest.approx(stats.eb_limit(0.3))
    creep = [np.cumsum(rng.normal(0, 0.1, (1000, 3)), axis=0) + rng.normal(0, 0.1, (1000, 3)) for _ in range(20)]
    control = wt.measure(creep)
    assert control["residual_lag1"] > 0.1 and control["alpha_wait"] > 1.0
    short = wt.measure([np.zeros((5, 2))])
    assert short["series_used"] == 0 and "at least 20 frames" in short["note"] and math.isnan(short["alpha_wait"])


def test_measure_says_which_series_it_left_out_and_why():
    """Series that are not (frames, N_phi) arrays, too short or not finite are left out and counted by why; the
    note names them where none is left (a caller other than analyze learns why there is no estimate)."""
    good = _steps([30, 60])
    bad_nan = good.copy()
    bad_nan[5, 0] = np.nan
    got = wt.measure([good, good[:, 0], good[: wt.MIN_FRAMES - 1], bad_nan], t_min=20)
    assert got["series"] == 4 and got["series_used"] == 1
    assert got["series_left_out"] == {"not a (frames, N_phi) array": 1,
                                      f"shorter than {wt.MIN_FRAMES} frames": 1, "not finite": 1}
    none = wt.measure([good[:, 0], bad_nan])
    assert none["series_used"] == 0 and math.isnan(none["alpha_wait"])
    assert none["note"] == (f"no finite (frames, N_phi) arch series of at least {wt.MIN_FRAMES} frames (left out: "
                            "1 not a (frames, N_phi) array; 1 not finite)")
