"""Survival-time estimators recover known truth from synthetic campaigns (analysis.survival).

Coverage tests draw many synthetic data sets with known truth. For N draws and a nominal
coverage q, the number of draws whose interval covers the truth is Binomial(N, q); the bands
below are q ± 3 binomial standard deviations √(q(1−q)/N) (a false alarm ~ 1 in 400), with
the upper band relaxed where the interval is exact-conservative by construction (Garwood).
"""

import math

import numpy as np
import pytest
from scipy import stats

from analysis import survival, synthetic
from analysis.survival import Intervals


def _band(q, n):
    half = 3 * math.sqrt(q * (1 - q) / n)
    return q - half, q + half


def _truth_tau(ds, point=0):
    return synthetic.truth(ds)["points"][point]["mean_survival_time"]


def test_exponential_mean_interval_formula():
    # n jams in exposure T: rate interval [χ²(α/2; 2n)/2T, χ²(1−α/2; 2n+2)/2T].
    tau, low, high = survival.exponential_mean(10, 50.0, 0.95)
    assert tau == pytest.approx(5.0)
    assert low == pytest.approx(2 * 50.0 / stats.chi2.ppf(0.975, 22))
    assert high == pytest.approx(2 * 50.0 / stats.chi2.ppf(0.025, 20))


def test_zero_jams_gives_a_lower_bound_only():
    tau, low, high = survival.exponential_mean(0, 30.0, 0.95)
    assert math.isinf(tau) and math.isinf(high)
    assert low == pytest.approx(30.0 / (stats.chi2.ppf(0.975, 2) / 2))


def test_censored_mle_covers_truth_at_stated_rate():
    # 300 draws of one point with ~15 jams over 4 realizations, censored final intervals.
    n_draws, covered, estimates = 300, 0, []
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=(0.036,), wall_angles=(60.0,),
                                     n_realizations=4, seed=seed)
        iv = survival.intervals(ds, 0)
        tau, low, high = survival.exponential_mean(iv.observed.size, iv.exposure)
        truth = _truth_tau(ds)
        covered += low <= truth <= high
        estimates.append(iv.exposure / max(iv.observed.size, 1) / truth)
    low_band, _ = _band(0.95, n_draws)
    assert low_band <= covered / n_draws <= 0.995   # Garwood is conservative, not absurdly
    # The MLE is nearly unbiased (T/n is biased up by ~1/n; median close to 1).
    assert np.median(estimates) == pytest.approx(1.0, abs=0.08)


def test_algebraic_mean_is_biased_low_where_censoring_matters():
    # Large outlet: few jams per realization, the censored final interval is long.
    ds = synthetic.make_campaign(outlet_widths=(0.042,), wall_angles=(60.0,),
                                 n_realizations=60, seed=1)
    result = survival.fit(ds, n_resamples=49)
    truth = _truth_tau(ds)
    assert float(result["mean_survival_algebraic"][0]) < 0.7 * truth
    assert float(result["mean_survival_low"][0]) <= truth <= float(result["mean_survival_high"][0])


def test_fit_recovers_tau_and_accepts_exponential():
    ds = synthetic.make_campaign(outlet_widths=(0.030, 0.036), wall_angles=(60.0,),
                                 n_realizations=10, seed=4)
    result = survival.fit(ds, n_resamples=199)
    for i in range(2):
        truth = _truth_tau(ds, i)
        low, high = result["mean_survival_low"][i], result["mean_survival_high"][i]
        assert float(low) <= truth <= float(high)
    assert result["n_jams"].values[0] >= 50
    assert str(result["verdict"].values[0]).startswith("consistent with exponential")
    assert 0.5 < float(result["weibull_shape"][0]) < 1.5
    assert float(result["r2_log_survival"][0]) > 0.8


def _renewal_intervals(rng, draw_gap, n_realizations, duration):
    """Renewal process with gaps from draw_gap over [0, duration) per realization."""
    observed, censored = [], []
    for _ in range(n_realizations):
        t = 0.0
        while True:
            gap = draw_gap()
            if t + gap >= duration:
                censored.append(duration - t)
                break
            observed.append(gap)
            t += gap
    return Intervals(np.array(observed), np.array(censored), np.full(n_realizations, duration))


def test_goodness_of_fit_and_weibull_test_hold_their_size_under_the_null():
    # 200 exponential data sets (~40 jams, censored): rejection rate at 5 % within its band.
    rng = np.random.default_rng(11)
    n_draws, gof_rejects, weibull_rejects = 200, 0, 0
    for _ in range(n_draws):
        iv = _renewal_intervals(rng, lambda: rng.exponential(1.0), 5, 8.0)
        _, p = survival.goodness_of_fit(iv, n_resamples=99, rng=rng)
        gof_rejects += p < 0.05
        weibull_rejects += survival.weibull_test(iv)[3] < 0.05
    low, high = _band(0.05, n_draws)
    assert max(low, 0.0) <= gof_rejects / n_draws <= high
    assert max(low, 0.0) <= weibull_rejects / n_draws <= high


def test_tests_detect_a_weibull_law():
    # Shape 0.5 (clustered jams): both tests should reject nearly always with ~100 jams.
    rng = np.random.default_rng(5)
    rejects_gof = rejects_w = 0
    for _ in range(20):
        iv = _renewal_intervals(rng, lambda: rng.weibull(0.5) * 0.5, 8, 12.0)
        rejects_gof += survival.goodness_of_fit(iv, n_resamples=99, rng=rng)[1] < 0.05
        shape, _, _, p = survival.weibull_test(iv)
        rejects_w += p < 0.05
        assert shape < 1
    assert rejects_w >= 18 and rejects_gof >= 15


def test_too_few_jams_and_no_jams_are_said_plainly():
    ds = synthetic.make_campaign(outlet_widths=(0.034, 0.06), wall_angles=(60.0,),
                                 n_realizations=1, seed=2)
    result = survival.fit(ds, n_resamples=19)
    verdicts = [str(v) for v in result["verdict"].values]
    n = result["n_jams"].values
    for v, count in zip(verdicts, n):
        if count == 0:
            assert v.startswith("no jams")
        elif count < 10:
            assert v.startswith("too few jams to decide")


def test_kaplan_meier_matches_empirical_survival_without_censoring():
    ds = synthetic.make_campaign(outlet_widths=(0.030,), wall_angles=(60.0,),
                                 n_realizations=3, seed=3)
    ds["final_flow_time"][:] = 0.0      # drop the censored intervals
    km = survival.kaplan_meier(ds, 0)
    times = np.sort(ds["survival_time"].values)
    empirical = 1 - np.arange(1, times.size + 1) / times.size
    np.testing.assert_allclose(km["survival"].values, empirical, atol=1e-12)
    assert np.all(km["survival_low"].values[:-1] <= km["survival"].values[:-1] + 1e-12)


def test_uncensored_survival_times_use_scipy_goodness_of_fit():
    # Runs that all end at a jam (shaking off) leave no censored interval.
    rng = np.random.default_rng(8)
    accept = reject = 0
    for _ in range(10):
        x = rng.exponential(2.0, 60)
        accept += survival.goodness_of_fit(Intervals(x, np.zeros(0), x.copy()), 99, rng)[1] > 0.05
        y = rng.weibull(0.5, 60)
        reject += survival.goodness_of_fit(Intervals(y, np.zeros(0), y.copy()), 99, rng)[1] < 0.05
    assert accept >= 8 and reject >= 9


def test_dispersion_test_size_and_power():
    # Size: 300 draws of 4 realizations sharing one rate; Pearson χ² rejections ~ 5 %.
    from analysis import data

    n_draws, rejects = 300, 0
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=(0.036,), wall_angles=(60.0,),
                                     n_realizations=4, seed=seed)
        iv = survival.intervals(ds, 0)
        tasks = data.tasks_of_point(ds, 0)
        rejects += survival.dispersion_test(ds["n_jams"].values[tasks], iv.flow_duration)[1] < 0.05
    low, high = _band(0.05, n_draws)
    assert max(low, 0.0) <= rejects / n_draws <= high
    # Power: one realization jams far more often than the others.
    dispersion, p = survival.dispersion_test([1, 2, 25, 1], [5.0, 5.0, 5.0, 5.0])
    assert dispersion > 5 and p < 1e-6
    assert np.isnan(survival.dispersion_test([3], [5.0])[1])


def test_weibull_shape_interval_covers_truth_with_censoring():
    # 300 Weibull(c = 0.7) samples of 60 with random right-censoring of 10 of them.
    rng = np.random.default_rng(21)
    n_draws, covered = 300, 0
    for _ in range(n_draws):
        x = rng.weibull(0.7, 60) * 2.0
        limit = rng.exponential(3.0, 10)
        head = x[:10]
        iv = Intervals(np.concatenate([x[10:], head[head <= limit]]), limit[head > limit],
                       np.zeros(1))
        low, high = survival.weibull_shape_interval(iv)
        covered += low <= 0.7 <= high
    low_band, high_band = _band(0.95, n_draws)
    assert low_band <= covered / n_draws <= high_band


def test_zero_length_survival_time_is_handled():
    # Real campaigns record 0 when a jam re-forms at once after a shake (seen in the demo).
    import warnings

    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=3,
                                 seed=6)
    ds["survival_time"][0] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = survival.fit(ds, n_resamples=19)
    assert np.isfinite(float(result["weibull_shape"][0]))
    assert np.isfinite(float(result["weibull_shape_low"][0]))
