"""warpgran.lab_analysis on synthetic labs with known answers, against independent references (lifelines, scipy,
hand-computed Kaplan-Meier and Holm values) and warpgran.stats on each waveform's rows alone."""

import json
import math
import warnings

import numpy as np
import pytest

from warpgran import stats
from warpgran.errors import ConfigError
from warpgran.lab_analysis import (
    DEFAULT_BUDGET_QUANTILES,
    analyze_lab,
    binomial_two_sided_p,
    common_horizon,
    holm,
    paired_sign_test,
    stratified_logrank,
)

KINDS = ("sine", "pulse", "noise", "trapezoid", "two_frequency", "ramp")


def synthetic_lab(rng, rates, powers, *, states=60, t_max=8.0, sigma=0.5, failed=0.0, running=0.0):
    """A lab with known answers: per pool state s a frailty z_s ~ lognormal(0, sigma), per waveform w a rate
    lambda_w; the unclogging time of (s, w) is exponential of rate z_s lambda_w, censored at t_max; a fraction
    ``failed`` (``running``) of the replicas is stopped at a uniform time in [0, t_max) by the numerical watch
    (left running), censored there unless it unclogged before. Wall work = time x power_w (the walls' power,
    constant per waveform), so the work to unclog under w is exponential of rate z_s lambda_w / power_w."""
    rates, powers = np.asarray(rates, dtype=float), np.asarray(powers, dtype=float)
    z = rng.lognormal(0.0, sigma, states)
    wf = np.repeat(np.arange(rates.size), states)
    st = np.tile(np.arange(states), rates.size)
    t = rng.exponential(1.0 / (z[st] * rates[wf]))
    stop = np.full(t.size, t_max)
    u = rng.random(t.size)
    is_failed, is_running = u < failed, (u >= failed) & (u < failed + running)
    stop[is_failed | is_running] = rng.uniform(0.0, t_max, int((is_failed | is_running).sum()))
    unclogged = t <= stop
    is_failed &= ~unclogged
    is_running &= ~unclogged
    observed = np.where(unclogged, t, stop)
    return {"waveform": wf, "pool_state": st, "unclog_time": np.where(unclogged, t, np.nan),
            "censored": ~unclogged & ~is_failed & ~is_running, "failed": is_failed, "running": is_running,
            "t_max": stop, "wall_work": observed * powers[wf], "rms_acceleration": np.full(t.size, 2.0),
            "peak_acceleration": np.full(t.size, 3.0), "peak_velocity": np.full(t.size, 0.5)}


def waveform_list(names, rms=None, peak=None):
    rms = rms if rms is not None else [2.0] * len(names)
    peak = peak if peak is not None else [3.0] * len(names)
    return [{"name": n, "kind": KINDS[i % len(KINDS)], "rms_acceleration": r, "peak_acceleration": p}
            for i, (n, r, p) in enumerate(zip(names, rms, peak))]


# the known lab: pulse is fastest (rate 2) and cheapest (power 0.8); two_freq is second fastest but costs 10 times
# the power, so that it ranks behind sine on the work scale; noise and trapezoid are the same; ramp never unclogs
# within t_max (S(8) ~ exp(-0.08) > 1/2: its median is not reached)
NAMES = ["sine", "pulse", "noise", "trapezoid", "two_freq", "ramp"]
RATES = [0.3, 2.0, 0.6, 0.6, 1.0, 0.01]
POWERS = [1.0, 0.8, 1.0, 1.0, 10.0, 1.0]


@pytest.fixture(scope="module")
def known():
    rep = synthetic_lab(np.random.default_rng(11), RATES, POWERS, failed=0.05, running=0.05)
    wfs = waveform_list(NAMES, rms=[2.0, 2.5, 3.0, 2.2, 1.5, math.nan], peak=[2.8, 6.0, math.nan, 3.1, 2.5, None])
    return rep, wfs, analyze_lab(rep, wfs)


def pair(result, a, b):
    (p,) = [p for p in result["pairs"] if {p["a"], p["b"]} == {a, b}]
    return p


def test_the_known_best_waveform_ranks_first_and_its_difference_is_resolved(known):
    _, _, res = known
    r = res["ranking"]
    assert r["median_time"][0] == r["rmst"][0] == r["p_within_median_budget"][0] == "pulse"
    # the work scale sees the power: two_freq is ahead of sine in time, behind it in the budget
    assert r["median_time"].index("two_freq") < r["median_time"].index("sine")
    assert r["rmst"].index("two_freq") < r["rmst"].index("sine")
    assert r["p_within_median_budget"].index("two_freq") > r["p_within_median_budget"].index("sine")
    # the median not reached is a lower bound, ranked last
    assert r["median_time_lower_bounds"] == ["ramp"] and r["median_time"][-1] == "ramp"
    ramp = res["waveforms"][NAMES.index("ramp")]
    assert not ramp["median_time_reached"] and math.isnan(ramp["median_time"])
    assert ramp["median_time_lower_bound"] == ramp["largest_observed_time"]

    best_worst = pair(res, "pulse", "ramp")
    assert best_worst["resolved"] and best_worst["logrank_p_holm"] < 1e-6 and best_worst["faster"] == "pulse"
    assert pair(res, "pulse", "sine")["resolved"] and pair(res, "pulse", "sine")["faster"] == "pulse"
    same = pair(res, "noise", "trapezoid")
    assert not same["resolved"] and same["logrank_p_holm"] > 0.05
    assert all(b == "pulse" for b in res["best_at_budget"])
    assert len(res["pairs"]) == len(NAMES) * (len(NAMES) - 1) // 2


def test_the_stratified_logrank_holds_its_level_under_the_null():
    """300 seeded labs of two waveforms with the same rate (frailty, censoring, failed and running rows): the
    fraction with p < 0.05 must be within a binomial tolerance of 0.05 (sd 0.013 at 300 labs; the paired test
    is discrete), and the exact sign test may not exceed its level by more."""
    rng = np.random.default_rng(0)
    wfs = waveform_list(["a", "b"])
    logrank, sign = [], []
    for _ in range(300):
        res = analyze_lab(synthetic_lab(rng, [0.5, 0.5], [1.0, 1.0], states=50, t_max=4.0, failed=0.05,
                                        running=0.05), wfs)
        logrank.append(res["pairs"][0]["logrank_p"])
        sign.append(res["pairs"][0]["sign_p"])
    assert 0.02 <= np.mean(np.array(logrank) < 0.05) <= 0.09
    assert np.mean(np.array(sign) < 0.05) <= 0.09


def test_one_stratum_is_lifelines_logrank_test_exactly():
    """With one stratum the statistic is the ordinary log-rank test, and lifelines' logrank_test uses the same
    hypergeometric variance with the (n - d) / (n - 1) correction for tied events: equal to round-off, ties
    included (the times here are rounded to thirds)."""
    from lifelines.statistics import logrank_test

    rng = np.random.default_rng(5)
    for _ in range(5):
        n = 80
        g = rng.random(n) < 0.4
        t = np.round(3 * rng.exponential(1.0 / np.where(g, 1.5, 1.0)), 0) / 3
        e = rng.random(n) < 0.75
        ours = stratified_logrank(t, e, g)
        ref = logrank_test(t[g], t[~g], e[g], e[~g])
        assert ours.strata == 1
        assert ours.statistic == pytest.approx(ref.test_statistic, rel=1e-10)
        assert ours.p_value == pytest.approx(ref.p_value, rel=1e-9)
        assert ours.observed_a + ours.observed_b == e.sum()


def test_several_strata_are_lifelines_stratified_cox_score_test_exactly():
    """The stratified log-rank test is the score test of beta = 0 in the stratified Cox model h_s(t) exp(beta x),
    x = 1 in arm a (with distinct event times; Klein & Moeschberger §8.3): the scores are the same sum of d_aj - d_j
    n_aj / n_j, and without tied events the information at beta = 0 is sum n_aj / n_j (1 - n_aj / n_j), the
    hypergeometric variance with d_j = 1 (with ties the Breslow and Efron informations lack the (n - d) / (n - 1)
    factor, so the times here are continuous). lifelines' CoxPHFitter(strata=...) has no score test, but its
    Newton-Raphson gives it exactly: one step (max_steps=1) stops at beta = 0 with variance I(0)^-1, two steps of size 1
    reach beta_1 = I(0)^-1 U(0), and U I^-1 U = beta_1^2 / var_0."""
    import pandas as pd
    from lifelines import CoxPHFitter

    rng = np.random.default_rng(7)
    n = 120
    strata = rng.integers(0, 5, n)
    g = rng.random(n) < 0.5
    t = rng.exponential(1.0 / (np.exp(0.5 * g) * (1.0 + strata)))
    c = rng.exponential(1.0, n)
    obs, ev = np.minimum(t, c), t <= c
    assert np.unique(obs).size == n
    df = pd.DataFrame({"t": obs, "e": ev, "x": g.astype(float), "s": strata})

    def newton(steps):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # lifelines warns that two steps did not converge
            return CoxPHFitter().fit(df, "t", "e", strata=["s"], fit_options={"max_steps": steps, "step_size": 1.0})

    at_zero, one_step = newton(1), newton(2)
    assert at_zero.params_["x"] == 0.0
    score = one_step.params_["x"] ** 2 / at_zero.variance_matrix_.loc["x", "x"]
    ours = stratified_logrank(obs, ev, g, strata)
    assert ours.strata == 5
    assert ours.statistic == pytest.approx(score, rel=1e-9)
    # ... and not the unstratified test: the strata matter here
    assert abs(stratified_logrank(obs, ev, g).statistic - ours.statistic) > 0.1


def test_the_paired_logrank_is_mcnemar_on_the_sign_test_counts(known):
    """With one replica per arm per stratum, each determined pair adds +-1/2 to O - E and 1/4 to V:
    X^2 = (A - B)^2 / (A + B)."""
    _, _, res = known
    for p in res["pairs"]:
        a, b = p["sign_a_first"], p["sign_b_first"]
        assert p["logrank_statistic"] == pytest.approx((a - b) ** 2 / (a + b), rel=1e-12)
        assert p["logrank_observed_minus_expected_a"] == pytest.approx((a - b) / 2, abs=1e-12)
        assert p["logrank_variance"] == pytest.approx((a + b) / 4, rel=1e-12)
        assert a + b + p["sign_ties"] + p["sign_undetermined"] == p["n_states"]


def test_sign_test_counts_by_hand_and_p_against_scipy():
    from scipy.stats import binomtest

    #                a: time, event     b: time, event   ->
    pairs = [((1.0, True), (2.0, True)),    # a first
             ((1.0, False), (2.0, True)),   # a censored before b: undetermined
             ((2.0, True), (2.0, False)),   # a unclogged, b censored at the same time (at risk): a first
             ((2.0, True), (2.0, True)),    # tie
             ((3.0, True), (1.0, False)),   # b censored first: undetermined
             ((5.0, False), (1.0, True))]   # b first
    (ta, ea), (tb, eb) = (zip(*[p[k] for p in pairs]) for k in (0, 1))
    st = paired_sign_test(ta, ea, tb, eb)
    assert (st.a_first, st.b_first, st.ties, st.undetermined) == (2, 1, 1, 2)
    assert st.p_value == pytest.approx(binomtest(2, 3).pvalue, rel=1e-12)
    for n in list(range(1, 41)) + [99, 250]:
        for k in sorted({0, 1, n // 3, n // 2, (n + 1) // 2, n - 1, n}):
            assert binomial_two_sided_p(k, n) == pytest.approx(binomtest(k, n).pvalue, rel=1e-9), (k, n)
    assert math.isnan(binomial_two_sided_p(0, 0))


def test_holm_against_a_hand_computed_example():
    # sorted: 0.005 x 4 = 0.02; 0.01 x 3 = 0.03; 0.03 x 2 = 0.06; 0.04 x 1 = 0.04 -> max(0.06, 0.04) = 0.06
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02], rtol=1e-12)
    # a test that could not be made (NaN) is no member of the family: m = 2, and it stays NaN
    out = holm([0.02, math.nan, 0.6])
    np.testing.assert_allclose(out[[0, 2]], [0.04, 0.6], rtol=1e-12)
    assert math.isnan(out[1])
    np.testing.assert_allclose(holm([0.5, 0.7]), [1.0, 1.0])  # capped at 1
    assert holm([]).size == 0


def test_each_waveform_is_warpgran_stats_on_its_rows_alone(known):
    rep, _, res = known
    unclogged = ~(rep["censored"] | rep["failed"] | rep["running"])
    assert rep["failed"].any() and rep["running"].any() and rep["censored"].any()
    last = []
    for w, row in enumerate(res["waveforms"]):
        rows = rep["waveform"] == w
        times = np.where(unclogged, rep["unclog_time"], rep["t_max"])[rows]
        km = stats.kaplan_meier(times, ~unclogged[rows])
        last.append(km.last_time if km.survival[-1] > 0 else math.inf)
        m = km.median()
        if math.isfinite(m):
            assert row["median_time"] == m
        else:
            assert math.isnan(row["median_time"]) and row["median_time_lower_bound"] == km.last_time
        np.testing.assert_array_equal(row["median_time_ci"], km.median_ci())
        rmst, se = stats.restricted_mean(km, res["rmst_horizon"])
        assert row["rmst"] == rmst and (row["rmst_se"] == se or math.isnan(se) and math.isnan(row["rmst_se"]))
        work = rep["wall_work"][rows]
        kmw = stats.kaplan_meier(work, ~unclogged[rows])
        assert row["median_work"] == kmw.median() or not row["median_work_reached"]
        assert row["n_unclogged"] == unclogged[rows].sum() and row["n"] == rows.sum()
        assert row["n_failed"] == rep["failed"][rows].sum() and row["n_running"] == rep["running"][rows].sum()
        assert row["n_censored"] == rep["censored"][rows].sum()
        p = 1.0 - kmw(np.asarray(res["work_budgets"]))
        beyond = np.asarray(res["work_budgets"]) > kmw.last_time
        np.testing.assert_allclose(np.where(beyond, np.nan, row["p_within_budget"]), np.where(beyond, np.nan, p))
    assert res["rmst_horizon"] == min(last)
    pooled = rep["wall_work"][unclogged]
    np.testing.assert_allclose(res["work_budgets"], np.quantile(pooled, DEFAULT_BUDGET_QUANTILES))
    assert res["median_budget"] == np.median(pooled)


def hand_lab():
    """Two waveforms on pool states 0..4. Waveform 0 ("slow"): state 0 unclogs at 1, state 1 at 3, state 2 fails
    at 2 (wall work NaN), state 3 is censored at t_max = 5, state 4 left running at 4. Waveform 1 ("fast"):
    state s unclogs at s + 1. Wall work 10 t (slow) and 2 t (fast)."""
    nan = math.nan
    return {"waveform": np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 1]),
            "pool_state": np.array([0, 1, 2, 3, 4, 0, 1, 2, 3, 4]),
            "unclog_time": np.array([1.0, 3.0, nan, nan, nan, 1.0, 2.0, 3.0, 4.0, 5.0]),
            "censored": np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0], dtype=bool),
            "failed": np.array([0, 0, 1, 0, 0, 0, 0, 0, 0, 0], dtype=bool),
            "running": np.array([0, 0, 0, 0, 1, 0, 0, 0, 0, 0], dtype=bool),
            "t_max": np.array([5.0, 5.0, 2.0, 5.0, 4.0, 5.0, 5.0, 5.0, 5.0, 5.0]),
            "wall_work": np.array([10.0, 30.0, nan, 50.0, 40.0, 2.0, 4.0, 6.0, 8.0, 10.0]),
            "rms_acceleration": np.full(10, 2.0), "peak_acceleration": np.full(10, 2.8),
            "peak_velocity": np.full(10, 0.4)}


def test_censored_failed_and_running_rows_by_hand():
    res = analyze_lab(hand_lab(), waveform_list(["slow", "fast"]), work_budgets=[20.0, 30.0, 60.0])
    slow, fast = res["waveforms"]
    assert (slow["n"], slow["n_unclogged"], slow["n_censored"], slow["n_failed"], slow["n_running"]) == (5, 2, 1, 1, 1)
    # times 1 (event), 2 (failed: censored), 3 (event), 4 (running: censored), 5 (censored):
    # S(1) = 4/5, S(3) = 4/5 x 2/3 = 8/15 > 1/2 -> median not reached, > 5
    assert not slow["median_time_reached"] and slow["median_time_lower_bound"] == 5.0
    # fast falls to 0 at 5 and sets no limit: tau = 5, the slow waveform's largest time
    assert res["rmst_horizon"] == 5.0
    assert slow["rmst"] == pytest.approx(1.0 + 0.8 * 2 + 8 / 15 * 2, rel=1e-12)
    assert fast["rmst"] == pytest.approx(3.0, rel=1e-12) and fast["median_time"] == 3.0
    # work scale: the failed row has no work and is left out: events 10, 30; censored 40, 50:
    # S(10) = 3/4, S(30) = 3/4 x 2/3 = 1/2: the median work is reached at 30 (while the median time is not)
    assert slow["n_work_left_out"] == 1
    assert slow["median_work_reached"] and slow["median_work"] == 30.0
    np.testing.assert_allclose(slow["p_within_budget"][:2], [0.25, 0.5])
    # 60 lies beyond the largest observed work, 50, with S = 1/2 there: not estimated, at least 1/2
    assert math.isnan(slow["p_within_budget"][2]) and slow["p_within_budget_at_least"][2] == pytest.approx(0.5)
    assert fast["p_within_budget"] == [1.0, 1.0, 1.0]
    # the pair: state 0 tie (both at 1); 1: fast first (2 < 3); 2: slow censored at 2 first: undetermined;
    # 3: fast first (4 < censored 5); 4: slow censored at 4 first: undetermined
    (p,) = res["pairs"]
    assert (p["sign_a_first"], p["sign_b_first"], p["sign_ties"], p["sign_undetermined"]) == (0, 2, 1, 2)
    assert p["logrank_statistic"] == pytest.approx(2.0) and p["faster"] == "fast"
    assert p["sign_p"] == 0.5 and not p["resolved"]
    assert res["ranking"]["median_time"] == ["fast", "slow"] and res["ranking"]["rmst"] == ["fast", "slow"]


def test_the_common_horizon_is_the_smallest_follow_up_of_the_curves_still_open():
    open_5 = stats.kaplan_meier([1.0, 5.0], [False, True])   # ends censored at 5, S = 1/2
    open_3 = stats.kaplan_meier([2.0, 3.0], [False, True])   # ends censored at 3
    closed_10 = stats.kaplan_meier([4.0, 10.0])              # falls to 0 at 10: sets no limit
    closed_2 = stats.kaplan_meier([1.0, 2.0])
    assert common_horizon([open_5, open_3, closed_10])[0] == 3.0
    assert common_horizon([open_5, closed_10])[0] == 5.0
    assert common_horizon([closed_2, closed_10])[0] == 10.0  # every curve at 0: the whole means
    assert math.isnan(common_horizon([])[0])
    # in a lab: the slow waveform's last replica is censored at 4 instead of 5 -> tau = 4 for both
    rep = hand_lab()
    rep["t_max"][3] = 4.0
    res = analyze_lab(rep, waveform_list(["slow", "fast"]))
    assert res["rmst_horizon"] == 4.0
    assert res["waveforms"][1]["rmst"] == pytest.approx(1.0 + 0.8 + 0.6 + 0.4, rel=1e-12)


def test_figures_json_and_text_are_written(known, tmp_path):
    rep, wfs, _ = known
    res = analyze_lab(rep, wfs, out_dir=tmp_path)
    for name in ("lab_frontier.png", "lab_median_vs_acceleration.png", "lab.json", "lab.txt"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert res["figures"] == ["lab_frontier.png", "lab_median_vs_acceleration.png"]
    # the median not reached is drawn as a lower-bound marker, and only it
    assert res["figure_lower_bounds"] == res["ranking"]["median_time_lower_bounds"] == ["ramp"]

    def no_nan(token):
        raise AssertionError(f"lab.json holds {token}: not strict JSON")

    doc = json.loads((tmp_path / "lab.json").read_text(), parse_constant=no_nan)
    ramp = doc["waveforms"][NAMES.index("ramp")]
    assert (ramp["median_time"] is None
            and ramp["median_time_lower_bound"] == res["waveforms"][5]["largest_observed_time"])
    assert doc["figures"] == res["figures"] and doc["ranking"] == res["ranking"]
    assert doc["pairs"][0]["logrank_p"] == pytest.approx(res["pairs"][0]["logrank_p"])
    text = res["text"]
    assert text == (tmp_path / "lab.txt").read_text()
    for n in NAMES:
        assert any(line.startswith(n + " ") for line in text.splitlines()), n
    assert ">" + format(ramp["median_time_lower_bound"], ".4g") in text
    assert "by median time:" in text and "resolved" in text
    assert sum(line.rstrip().endswith("yes  pulse") for line in text.splitlines()) >= 1


def test_inputs_are_not_mutated(known):
    rep, wfs, _ = known
    copies = {k: v.copy() for k, v in rep.items()}
    wf_copies = [dict(w) for w in wfs]
    analyze_lab(rep, wfs, work_budgets=[1.0])
    for k, v in rep.items():
        np.testing.assert_array_equal(v, copies[k])
    assert [dict(w) for w in wfs] == wf_copies


def _drop(col):
    def change(rep, wfs):
        del rep[col]
    return change


def _set(col, row, value):
    def change(rep, wfs):
        rep[col] = rep[col].astype(float) if isinstance(value, float) and rep[col].dtype != float else rep[col]
        rep[col][row] = value
    return change


@pytest.mark.parametrize("change, names", [
    (_drop("wall_work"), "'wall_work'"),
    (_drop("pool_state"), "'pool_state'"),
    (lambda rep, wfs: rep.update(t_max=rep["t_max"][:-1]), "'t_max'"),
    (lambda rep, wfs: rep.update(censored=np.zeros((10, 1), dtype=bool)), "'censored'"),
    (_set("waveform", 3, 2), "'waveform'"),
    (_set("waveform", 3, -1), "'waveform'"),
    (_set("pool_state", 1, 0), "'pool_state'"),
    (_set("unclog_time", 0, math.nan), "'unclog_time'"),
    (_set("unclog_time", 3, 4.0), "'unclog_time'"),
    (_set("t_max", 3, math.nan), "'t_max'"),
    (_set("wall_work", 0, math.inf), "'wall_work'"),
    (_set("wall_work", 5, math.nan), "'wall_work'"),
    (lambda rep, wfs: rep.update(failed=np.full(10, 2)), "'failed'"),
    (lambda rep, wfs: rep.update(waveform=rep["waveform"] + 0.5), "'waveform'"),
    (lambda rep, wfs: wfs[1].pop("kind"), "'kind'"),
    (lambda rep, wfs: wfs[1].update(name="slow"), "'name'"),
    (lambda rep, wfs: wfs[0].update(rms_acceleration="high"), "'rms_acceleration'"),
])
def test_bad_input_is_refused_in_one_line_naming_the_column(change, names):
    rep, wfs = hand_lab(), waveform_list(["slow", "fast"])
    change(rep, wfs)
    with pytest.raises(ConfigError) as err:
        analyze_lab(rep, wfs)
    message = str(err.value)
    assert names in message and "\n" not in message, message


def test_negative_net_work_counts_as_no_work():
    """Walls that took energy from the grains before an early unclogging: spent nothing (work 0 on the work scale)."""
    rep, wfs = hand_lab(), waveform_list(["slow", "fast"])
    unclogged = np.flatnonzero(~rep["censored"] & ~rep["failed"])
    rep["wall_work"] = rep["wall_work"].astype(float)
    zero = dict(rep, wall_work=rep["wall_work"].copy())
    rep["wall_work"][unclogged[0]] = -0.5
    zero["wall_work"][unclogged[0]] = 0.0
    a, b = analyze_lab(rep, wfs), analyze_lab(zero, wfs)
    assert [w["median_work"] for w in a["waveforms"]] == [w["median_work"] for w in b["waveforms"]]
    assert [w["p_within_budget"] for w in a["waveforms"]] == [w["p_within_budget"] for w in b["waveforms"]]


def test_a_results_files_failed_row_is_followed_to_its_last_sound_look():
    """A results file's rows: the failed one carries its planned t_max (5) and healthy_until = 2, and reads as the
    hand lab's row censored at 2; with healthy_until NaN (a file before the column) it is left out and said."""
    wfs = waveform_list(["slow", "fast"])
    hand = analyze_lab(hand_lab(), wfs)
    rows = dict(hand_lab(), t_max=np.array([5.0, 5.0, 5.0, 5.0, 4.0, 5.0, 5.0, 5.0, 5.0, 5.0]),
                healthy_until=np.array([math.nan, math.nan, 2.0] + [math.nan] * 7))
    filed = analyze_lab(rows, wfs)
    for a, b in zip(hand["waveforms"], filed["waveforms"]):
        assert (a["rmst"], a["median_time_lower_bound"], a["n_failed"]) == (b["rmst"], b["median_time_lower_bound"],
                                                                            b["n_failed"])
        assert b["n_failed_left_out"] == 0
    rows["healthy_until"][2] = math.nan
    slow = analyze_lab(rows, wfs)["waveforms"][0]
    assert (slow["n"], slow["n_failed_left_out"]) == (4, 1) and any("healthy_until" in n for n in slow["notes"])
    # times 1 (event), 3 (event), 4 (running), 5 (censored): S = 3/4 after 1, 3/4 x 2/3 = 1/2 after 3
    assert slow["rmst"] == pytest.approx(1.0 + 0.75 * 2 + 0.5 * 2, rel=1e-12)


def test_a_failed_row_without_work_is_accepted_and_bad_options_are_refused():
    analyze_lab(hand_lab(), waveform_list(["slow", "fast"]))  # row 2: failed, wall work NaN
    for kwargs, word in (({"confidence": 1.0}, "confidence"), ({"alpha": 0.0}, "alpha"),
                         ({"work_budgets": [1.0, -2.0]}, "work_budgets"), ({"work_budgets": []}, "work_budgets")):
        with pytest.raises(ConfigError, match=word):
            analyze_lab(hand_lab(), waveform_list(["slow", "fast"]), **kwargs)
    with pytest.raises(ConfigError, match="waveforms"):
        analyze_lab(hand_lab(), [])
    with pytest.raises(ConfigError, match="replicas"):
        analyze_lab({k: v[:0] for k, v in hand_lab().items()}, waveform_list(["slow", "fast"]))


# -- bounds against estimates in the rankings, the best at a budget and the frontier ------------------------------

def bounded_lab(spec):
    """A lab from ``spec``: per waveform a list of (time, unclogged) per pool state 0, 1, ...; the wall work equals
    the time (so the work scale is the time scale), a censored row's t_max its time, an unclogged row's t_max
    the largest time of its waveform."""
    cols = {k: [] for k in ("waveform", "pool_state", "unclog_time", "censored", "failed", "t_max", "wall_work")}
    for w, rows in enumerate(spec):
        last = max(t for t, _ in rows)
        for s, (t, unclogged) in enumerate(rows):
            for k, v in (("waveform", w), ("pool_state", s), ("unclog_time", t if unclogged else math.nan),
                         ("censored", not unclogged), ("failed", False), ("t_max", last if unclogged else t),
                         ("wall_work", t)):
                cols[k].append(v)
    rep = {k: np.array(v) for k, v in cols.items()}
    n = rep["waveform"].size
    rep.update(rms_acceleration=np.full(n, 2.0), peak_acceleration=np.full(n, 3.0), peak_velocity=np.full(n, 0.5))
    return rep


def test_a_lower_bound_above_an_estimate_ranks_ahead_and_is_the_best_and_the_frontier_rises():
    """The audit's lab: A unclogs 6 of 10 states at work 1..6, the other 4 are censored at work 8; B unclogs all
    10 at work 10, 20, ..., 100. Pooled unclogging work 1..6, 10..100: W50 = (20 + 30) / 2 = 25. B: P(W <= 25)
    = 2/10. A's curve ends at 8 with S = 4/10: P(W <= 25) is not estimated, but at least 0.6 > 0.2, so A ranks
    ahead of B (determined), and is the best at 25."""
    a = [(float(w), True) for w in range(1, 7)] + [(8.0, False)] * 4
    b = [(10.0 * (s + 1), True) for s in range(10)]
    res = analyze_lab(bounded_lab([a, b]), waveform_list(["A", "B"]), work_budgets=[5.0, 9.0, 25.0, 60.0, 70.0])
    A, B = res["waveforms"]
    assert res["median_budget"] == 25.0
    assert math.isnan(A["p_within_median_budget"]) and A["p_within_median_budget_at_least"] == pytest.approx(0.6)
    assert B["p_within_median_budget"] == pytest.approx(0.2)
    r = res["ranking"]
    assert r["p_within_median_budget"] == ["A", "B"]
    assert r["p_within_median_budget_not_estimated"] == ["A"]
    assert r["p_within_median_budget_undetermined"] == [] and r["p_within_median_budget_groups"] == [["A"], ["B"]]
    # budgets 5, 9, 25, 60, 70: A 0.5 (estimated), then >= 0.6; B 0, 0, 0.2, 0.6, 0.7. At 60 A's bound equals
    # B's estimate (A is at least as good); at 70 B's 0.7 is the best, A's bound 0.6 below it: undetermined
    assert res["best_at_budget"] == ["A", "A", "A", "A", "B"]
    np.testing.assert_allclose(res["best_at_budget_p"], [0.5, 0.6, 0.6, 0.6, 0.7])
    assert res["best_at_budget_is_bound"] == [False, True, True, True, False]
    assert res["best_at_budget_undetermined"] == [[], [], [], [], ["A"]]
    # the frontier at every vertex (A's events 1..6 and its end 8; B's events 10..100): nondecreasing, a bound
    # (A's 0.6) from 10 to 60, B's estimate from 70
    f = res["frontier"]
    assert f["work"] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0] + [10.0 * k for k in range(1, 11)]
    np.testing.assert_allclose(f["p"], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.6] + [0.6] * 6 + [0.7, 0.8, 0.9, 1.0])
    assert f["is_bound"] == [False] * 7 + [True] * 6 + [False] * 4
    assert f["best"] == ["A"] * 13 + ["B"] * 4
    assert np.all(np.diff(f["p"]) >= 0)
    assert "by P(W<=25): A (>=bound) > B" in res["text"]
    assert "W = 25: A (P >= 0.600)" in res["text"]


def test_a_lower_bound_below_an_estimate_is_undetermined():
    """A unclogs 3 of 10 states at 1, 2, 3 and the other 7 are censored at 4 (P >= 0.3 beyond 4, median time not
    reached, > 4); C unclogs all at 5..14; D all at 20..29. Pooled unclogging work 1, 2, 3, 5..14, 20..29 (23
    values): W50 = the 12th, 13. P(W <= 13): C 9/10, A >= 0.3, D 0. A's bound passes D's 0 (A ahead of D) but
    not C's 0.9 (undetermined). Medians: C 9, D 24, A > 4: below both, so undetermined against both."""
    a = [(1.0, True), (2.0, True), (3.0, True)] + [(4.0, False)] * 7
    c = [(float(t), True) for t in range(5, 15)]
    d = [(float(t), True) for t in range(20, 30)]
    res = analyze_lab(bounded_lab([a, c, d]), waveform_list(["A", "C", "D"]), work_budgets=[13.0, 30.0])
    A, C, D = res["waveforms"]
    assert res["median_budget"] == 13.0
    assert A["p_within_median_budget_at_least"] == pytest.approx(0.3) and math.isnan(A["p_within_median_budget"])
    assert C["p_within_median_budget"] == pytest.approx(0.9) and D["p_within_median_budget"] == 0.0
    r = res["ranking"]
    assert r["p_within_median_budget"] == ["C", "A", "D"]
    assert r["p_within_median_budget_undetermined"] == [["C", "A"]]
    assert r["p_within_median_budget_groups"] == [["C", "A"], ["D"]]
    # at 13 C is the best, but A's bound lies below it: undetermined; at 30 C and D are at 1, A >= 0.3: C (the
    # first of the two at 1) is the best, determined (no P exceeds 1)
    assert res["best_at_budget"] == ["C", "C"] and res["best_at_budget_is_bound"] == [False, False]
    assert res["best_at_budget_undetermined"] == [["A"], []]
    np.testing.assert_allclose(res["best_at_budget_p"], [0.9, 1.0])
    assert (C["median_time"], D["median_time"]) == (9.0, 24.0)
    assert not A["median_time_reached"] and A["median_time_lower_bound"] == 4.0
    assert r["median_time"] == ["C", "D", "A"]
    assert r["median_time_undetermined"] == [["C", "A"], ["D", "A"]]
    assert r["median_time_groups"] == [["C", "D", "A"]]
    text = res["text"]
    assert "by P(W<=13): C ? A (>=bound) > D" in text
    assert "by median time:      C < D ? A (>bound)" in text
    assert "C ? A, D ? A" in text and "W = 13: C (P = 0.900; undetermined against A)" in text


def test_medians_not_reached_under_different_follow_ups():
    """X unclogs all 10 at 1..10 (median 5); W all 10 at 25..34 (median 29); Y and Z unclog 2 of 10 at 1 and 2,
    the others censored at 3 (Y) and at 20 (Z): medians not reached, > 3 and > 20. Z is slower than X (20 >= 5)
    but undetermined against W (20 < 29); Y (> 3) is undetermined against both, and the two bounds against each
    other. The old rule put both bounds after both medians as if determined."""
    x = [(float(t), True) for t in range(1, 11)]
    w = [(float(t), True) for t in range(25, 35)]
    y = [(1.0, True), (2.0, True)] + [(3.0, False)] * 8
    z = [(1.0, True), (2.0, True)] + [(20.0, False)] * 8
    res = analyze_lab(bounded_lab([x, w, y, z]), waveform_list(["X", "W", "Y", "Z"]))
    X, W, Y, Z = res["waveforms"]
    assert (X["median_time"], W["median_time"]) == (5.0, 29.0)
    assert (Y["median_time_lower_bound"], Z["median_time_lower_bound"]) == (3.0, 20.0)
    r = res["ranking"]
    assert r["median_time"] == ["X", "W", "Y", "Z"] and r["median_time_lower_bounds"] == ["Y", "Z"]
    assert r["median_time_undetermined"] == [["X", "Y"], ["W", "Y"], ["W", "Z"], ["Y", "Z"]]
    assert r["median_time_groups"] == [["X", "W", "Y", "Z"]]
    # with one follow-up for all (Y censored at 40 too, beyond W's 34) every bound is determined slower
    y40 = [(1.0, True), (2.0, True)] + [(40.0, False)] * 8
    z40 = [(1.0, True), (2.0, True)] + [(40.0, False)] * 8
    r = analyze_lab(bounded_lab([x, w, y40, z40]), waveform_list(["X", "W", "Y", "Z"]))["ranking"]
    assert r["median_time"] == ["X", "W", "Y", "Z"]
    assert r["median_time_undetermined"] == [["Y", "Z"]]
    assert r["median_time_groups"] == [["X"], ["W"], ["Y", "Z"]]


@pytest.mark.parametrize("seed", range(4))
def test_the_frontier_is_nondecreasing_and_no_waveform_beats_the_best(seed):
    """Synthetic labs with heavy censoring (curves that end above 0 at different works): the frontier never
    falls, and at every budget the best's value is at least every waveform's P or bound."""
    rng = np.random.default_rng(100 + seed)
    rep = synthetic_lab(rng, [0.05, 0.3, 1.0], [0.2, 1.0, 5.0], states=30, t_max=3.0)
    res = analyze_lab(rep, waveform_list(["a", "b", "c"]), work_budgets=[0.1, 0.5, 1.0, 3.0, 10.0, 30.0])
    assert np.all(np.diff(res["frontier"]["p"]) >= 0)
    assert np.all(np.diff(res["best_at_budget_p"]) >= 0)
    for k, best in enumerate(res["best_at_budget_p"]):
        for row in res["waveforms"]:
            assert best >= row["p_within_budget_at_least"][k]


def test_median_upper_limit_undefined_where_no_replica_is_left_at_risk():
    """One replica unclogged at 7, or three at 300: the median's upper limit is undefined (S falls from 1 to 0,
    no replica left at risk), NaN with a note, printed "-", not the zero-width [7, 7] of lifelines' reading."""
    from warpgran.lab_analysis import _median_numbers, _median_text

    for times, lo in (([7.0], 7.0), ([300.0] * 3, 300.0)):
        out, notes = {}, []
        _median_numbers(stats.kaplan_meier(times), "median_time", "time", out, notes)
        assert out["median_time"] == lo and out["median_time_ci"][0] == lo and math.isnan(out["median_time_ci"][1])
        assert any(f"upper CI limit undefined: no replica left at risk after time {lo:g}" in n for n in notes)
        assert _median_text(out, "median_time") == f"{lo:g} [{lo:g},-]"


def test_the_probability_within_a_budget_has_no_certain_interval_where_no_replica_is_left():
    """Every replica unclogged (work 1, 2, 3): within 2.5 P = 2/3 with a proper interval; within 10 P = 1, and its
    lower limit is undefined (NaN), not the [1, 1] that Greenwood's placeholder band at S = 0 would give."""
    from warpgran.lab_analysis import probability_within

    km = stats.kaplan_meier([1.0, 2.0, 3.0], [False, False, False])
    res = probability_within(km, [2.5, 10.0])
    assert res.probability.tolist() == pytest.approx([2 / 3, 1.0])
    assert 0.0 < res.lower[0] < 2 / 3 < res.upper[0] <= 1.0
    assert math.isnan(res.lower[1]) and res.upper[1] == 1.0


def test_equal_estimates_are_written_as_ties_not_as_an_order():
    """E and F unclog the same 10 states at the same times 1..10 (median 5.5, RMST and P alike); G at 11..20.
    The summary writes E = F (either is as good as the other), never E < F, and lists the pair as a tie; G
    follows determined."""
    e = [(float(t), True) for t in range(1, 11)]
    g = [(float(t), True) for t in range(11, 21)]
    res = analyze_lab(bounded_lab([e, e, g]), waveform_list(["E", "F", "G"]))
    r = res["ranking"]
    assert r["median_time"] == ["E", "F", "G"] and r["median_time_ties"] == [["E", "F"]]
    assert r["rmst_ties"] == [["E", "F"]]
    assert r["p_within_median_budget_ties"] == [["E", "F"]]
    assert r["median_time_undetermined"] == [] and r["median_time_groups"] == [["E", "F"], ["G"]]
    text = res["text"]
    assert "by median time:      E = F < G" in text
    assert "by RMST:             E = F < G" in text
    assert f"by P(W<={res['median_budget']:.4g}): E = F > G" in text
    # the best within each budget names both: neither is better
    assert res["best_at_budget_tied"] == [["F"]] * len(res["work_budgets"])
    assert f"W = {res['median_budget']:.4g}: E = F (P = " in text


def test_the_frontier_figure_draws_no_band_where_a_curve_reaches_one():
    """Every replica unclogs (S falls to 0 at the last event): Greenwood's band is undefined there, and the
    figure's step curve carries NaN (no band) rather than the placeholder's [1, 1]; before it the band is the
    Kaplan-Meier band, 1 - upper <= P <= 1 - lower."""
    from warpgran.lab_analysis import _steps

    km = stats.kaplan_meier(np.array([1.0, 2.0, 3.0, 4.0]), np.zeros(4, dtype=bool))
    x, p, lo, hi = _steps(km, 0.5)
    np.testing.assert_array_equal(x, [0.5, 1.0, 2.0, 3.0, 4.0, 4.0])
    np.testing.assert_allclose(p, [0.0, 0.25, 0.5, 0.75, 1.0, 1.0])
    assert np.isnan(lo[-2:]).all() and np.isnan(hi[-2:]).all()
    np.testing.assert_allclose(lo[1:4], 1.0 - km.upper[:3])
    np.testing.assert_allclose(hi[1:4], 1.0 - km.lower[:3])
    assert np.all(lo[1:4] <= p[1:4]) and np.all(p[1:4] <= hi[1:4])
