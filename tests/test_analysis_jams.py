"""Jam probability (Poisson GLM with exposure) and jam rate (constant-rate tests).

Coverage and size bands are q ± 3 √(q(1−q)/N) for N draws (binomial; ~1 in 400 false alarm).
"""

import math

import numpy as np
import pytest
from scipy import stats

from analysis import data, jamprob, jamrate, synthetic
from analysis.glm import garwood_interval, poisson_fit

WIDTHS = tuple(np.linspace(0.028, 0.044, 5))


def _band(q, n):
    half = 3 * math.sqrt(q * (1 - q) / n)
    return max(q - half, 0.0), q + half


def test_poisson_fit_matches_closed_form_for_one_rate():
    counts, exposure = np.array([3, 0, 5]), np.array([100.0, 50.0, 150.0])
    f = poisson_fit(counts, exposure, np.ones((3, 1)))
    assert math.exp(f.params[0]) == pytest.approx(8 / 300)
    assert f.stderr[0] == pytest.approx(1 / math.sqrt(8), rel=1e-6)


def test_garwood_zero_count_upper_bound():
    rate, low, high = garwood_interval(0, 1000.0, 0.95)
    assert rate == 0 and low == 0
    assert high == pytest.approx(stats.chi2.ppf(0.975, 2) / 2000.0)


def test_glm_coefficient_and_critical_width_cover_truth():
    # 250 campaigns of 5 widths x 3 realizations (~80 jams, zero counts at the large widths).
    n_draws, cover_a, cover_d = 250, 0, 0
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=WIDTHS, wall_angles=(60.0,),
                                     n_realizations=3, seed=seed)
        fit = jamprob.fit(ds)
        truth = synthetic.truth(ds)
        law = fit.sel(law="exponential").isel(curve=0)
        z = stats.norm.ppf(0.975)
        cover_a += abs(float(law["coefficient"]) - truth["jam_coefficient"]) <= z * float(
            law["coefficient_se"])
        x_star = (truth["jam_intercept"] + math.log(2000)) / truth["jam_coefficient"]
        d_star = x_star * truth["jam_diameter"]
        cover_d += float(law["critical_width_low"]) <= d_star <= float(law["critical_width_high"])
    low, high = _band(0.95, n_draws)
    assert low <= cover_a / n_draws <= high
    assert low <= cover_d / n_draws <= high


def test_aic_prefers_the_true_law():
    for law in ("exponential", "gaussian"):
        coefficient = 1.8 if law == "exponential" else 0.17
        intercept = 2.7 if law == "exponential" else -1.7
        ds = synthetic.make_campaign(outlet_widths=tuple(np.linspace(0.024, 0.046, 8)),
                                     wall_angles=(60.0,), n_realizations=40, jam_law=law,
                                     jam_coefficient=coefficient, jam_intercept=intercept,
                                     seed=7)
        fit = jamprob.fit(ds)
        assert str(fit["preferred_law"].values[0]) == law
        assert float(fit["delta_aic"].sel(law=law)[0]) == 0.0


def test_zero_jam_points_and_curves_are_handled():
    ds = synthetic.make_campaign(outlet_widths=(0.030, 0.034, 0.07, 0.08), wall_angles=(60.0,),
                                 n_realizations=2, seed=3)
    points = jamprob.per_point(ds)
    zero = points["n_jams"].values == 0
    assert zero.any()
    assert np.all(points["jam_probability"].values[zero] == 0)
    expected = stats.chi2.ppf(0.975, 2) / (2 * points["grains_discharged"].values[zero])
    np.testing.assert_allclose(points["jam_probability_high"].values[zero], expected)
    fit = jamprob.fit(ds)
    assert np.isfinite(float(fit["coefficient"].sel(law="exponential")[0]))
    # A curve with no jams at all: no fit, said plainly.
    none = synthetic.make_campaign(outlet_widths=(0.07, 0.08, 0.09), wall_angles=(60.0,),
                                   n_realizations=2, seed=3)
    fit = jamprob.fit(none)
    assert str(fit["verdict"].values[0]).startswith("no jams")
    assert np.isnan(fit["coefficient"].values).all()


def test_points_that_differ_only_in_run_length_lie_on_one_curve():
    """Wide outlets given a longer max_time (a [[grid]] table of their own) are still one
    hopper: one curve, fitted as if the grid had no such axis; a wall angle still splits."""
    ds = synthetic.make_campaign(outlet_widths=(0.030, 0.034, 0.038, 0.042),
                                 wall_angles=(45.0, 60.0), n_realizations=6, seed=4)
    plain = jamprob.fit(ds)
    longer = np.where(ds["outlet_width"].values > 0.035, 400.0, 200.0)
    timed = ds.assign_coords(max_time=("task", longer))
    fit = jamprob.fit(timed)
    assert fit.sizes["curve"] == 2 and "max_time" not in fit.coords
    np.testing.assert_allclose(fit["coefficient"].values, plain["coefficient"].values)
    assert jamprob.critical_fit(timed).sizes["curve"] == 2
    # One max_time per D (a [[grid]] table each) does not make D and max_time one axis.
    from analysis import data

    per_width = ds.assign_coords(max_time=("task", 1e4 * ds["outlet_width"].values))
    axes, _ = data.grid_axes(jamprob.per_point(per_width))
    assert ("outlet_width",) in [axis.parameters for axis in axes]


def test_a_grid_of_fills_is_a_grid_axis_though_n_grains_is_a_variable():
    """n_grains stays a result variable (tagged scene_parameter); when it varies over the grid
    its values are separate curves, and the figure names them without the run length."""
    from analysis import data, figures

    ds = synthetic.make_campaign(outlet_widths=(0.030, 0.034, 0.038), wall_angles=(45.0,),
                                 n_realizations=4, seed=4)
    fill = np.where(ds["realization"].values % 2 == 0, 1000, 2000)
    ds["n_grains"] = ("task", fill, {**ds["n_grains"].attrs, "scene_parameter": "n_grains"})
    ds["point"] = ("task", ds["point"].values * 2 + (fill == 2000))
    ds = ds.set_coords("point").assign_coords(max_time=("task", np.full(fill.size, 600.0)))
    assert "n_grains" in data.grid_parameters(ds)
    fit = jamprob.fit(ds)
    assert list(fit["n_grains"].values) == [1000, 2000]
    pts = jamprob.per_point(ds)
    labels = {figures._curve_label(pts, members) for members in data.group_points(pts)}
    assert labels == {"θ = 45°, n_grains = 1000", "θ = 45°, n_grains = 2000"}


def test_constant_rate_test_holds_its_size():
    # 200 single-point campaigns (~40 jams each) with a constant rate: rejections ~ 5 %.
    n_draws, rejects_any, rejects_trend = 200, 0, 0
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=(0.032,), wall_angles=(60.0,),
                                     n_realizations=4, seed=seed)
        rate = jamrate.fit(ds, "time")
        rejects_any += float(rate["pvalue_any"][0]) < 0.05
        rejects_trend += float(rate["pvalue_trend"][0]) < 0.05
    low, high = _band(0.05, n_draws)
    assert low <= rejects_any / n_draws <= high
    assert low <= rejects_trend / n_draws <= high


@pytest.mark.parametrize("axis", ["time", "grains"])
def test_jam_rate_detects_dependence_on_material_left(axis):
    ds = synthetic.make_campaign(outlet_widths=(0.030,), wall_angles=(60.0,),
                                 n_realizations=30, hazard_slope=1.6, seed=2)
    rate = jamrate.fit(ds, axis)
    assert float(rate["pvalue_trend"][0]) < 1e-3
    # The rate rises with grains remaining, so it falls with elapsed time.
    assert (float(rate["trend"][0]) > 0) == (axis == "grains")
    assert str(rate["verdict"].values[0]).startswith("rate changes")


def test_jam_rate_exposure_is_the_flowing_time():
    ds = synthetic.make_campaign(outlet_widths=(0.030, 0.034), wall_angles=(60.0,),
                                 n_realizations=3, n_failed=1, n_pending=1, seed=9)
    rate = jamrate.fit(ds, "time")
    from analysis import survival

    for i, point in enumerate(rate["point"].values):
        flowing = survival.intervals(ds, point).exposure
        assert np.nansum(rate["exposure"].values[i]) == pytest.approx(flowing, rel=1e-9)
        assert np.nansum(rate["n_jams"].values[i]) == survival.intervals(ds, point).observed.size


def test_jams_at_a_single_width_give_no_fit():
    # The likelihood has its maximum at an infinitely steep fall-off: report no law.
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.08, 0.09), wall_angles=(60.0,),
                                 n_realizations=2, seed=3)
    assert (jamprob.per_point(ds)["n_jams"].values > 0).sum() == 1
    fit = jamprob.fit(ds)
    assert np.isnan(fit["coefficient"].values).all()
    assert "single outlet width" in str(fit["verdict"].values[0])


def test_rate_ratio_interval_and_test():
    from analysis.glm import rate_ratio

    # Equal rates: ratio 1, p = 1; exposure share enters as the binomial's p.
    r, low, high, p = rate_ratio(20, 10.0, 20, 10.0)
    assert r == pytest.approx(1.0) and low < 1 < high and p == pytest.approx(1.0)
    # 40 jams in 10 s against 10 in 10 s: a fourfold rate, far outside equality.
    r, low, high, p = rate_ratio(40, 10.0, 10, 10.0)
    assert r == pytest.approx(4.0) and 1.9 < low < 4 < high < 10 and p < 1e-4
    # Coverage of the exact interval over Poisson draws at a true ratio of 2.
    rng = np.random.default_rng(3)
    covered = 0
    for _ in range(400):
        a, b = rng.poisson(2 * 3.0 * 5), rng.poisson(3.0 * 7)
        _, lo, hi, _ = rate_ratio(a, 5.0, b, 7.0)
        covered += lo <= 2.0 <= hi
    assert covered / 400 >= 0.93
    assert rate_ratio(0, 1.0, 0, 1.0)[3] == 1.0
    with pytest.raises(ValueError, match="exposures"):
        rate_ratio(1, 0.0, 1, 1.0)


def test_shake_effect_splits_the_flowing_time_at_the_first_jam():
    from analysis import survival

    ds = synthetic.make_campaign(outlet_widths=(0.030, 0.034), wall_angles=(60.0,),
                                 n_realizations=5, n_failed=1, seed=4)
    effect = jamrate.shake_effect(ds)
    for i, point in enumerate(effect["point"].values):
        iv = survival.intervals(ds, point)
        total = float(effect["exposure_before"][i] + effect["exposure_after"][i])
        assert total == pytest.approx(iv.exposure, rel=1e-9)
        assert effect["jams_before"][i] + effect["jams_after"][i] == iv.observed.size
        jammed = sum(int(ds["jam_count"].values[k] > 0) for k in data.tasks_of_point(ds, point))
        assert int(effect["jams_before"][i]) == jammed


def test_shake_effect_holds_its_size_under_a_constant_rate():
    rejects, n_draws = 0, 120
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=(0.030,), wall_angles=(60.0,),
                                     n_realizations=6, seed=100 + seed)
        rejects += float(jamrate.shake_effect(ds)["pvalue"][0]) < 0.05
    low, high = _band(0.05, n_draws)
    assert rejects / n_draws <= high


CRITICAL_WIDTHS = tuple(np.linspace(0.028, 0.050, 9))


def test_critical_fit_finds_a_finite_critical_width_where_there_is_one():
    covered, favoured, n_draws = 0, 0, 20
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=CRITICAL_WIDTHS, wall_angles=(45.0,),
                                     n_realizations=30, n_grains=8750, jam_law="critical",
                                     jam_intercept=-10.8, jam_coefficient=3.0,
                                     jam_critical=8.0, seed=seed)
        cf = jamprob.critical_fit(ds)
        true = 8.0 * cf.attrs["diameter"]  # x_c in (measured) mean diameters
        low, high = float(cf["critical_width_low"][0]), float(cf["critical_width_high"][0])
        covered += low <= true <= high
        favoured += float(cf["delta_aic_smooth"][0]) < -2
    assert covered >= 16 and favoured >= 16


def test_critical_fit_wants_no_finite_width_under_an_exponential_law():
    unbounded = 0
    for seed in range(20):
        ds = synthetic.make_campaign(outlet_widths=CRITICAL_WIDTHS, wall_angles=(45.0,),
                                     n_realizations=30, n_grains=8750, seed=seed)
        cf = jamprob.critical_fit(ds)
        unbounded += bool(np.isinf(cf["critical_width_high"][0]))
        assert str(cf["verdict"].values[0])
        # Wherever the bound lies, it lies beyond every outlet that jammed.
        assert float(cf["critical_width_low"][0]) > 0.028
    assert unbounded >= 16


def test_critical_fit_refuses_jams_at_a_single_width():
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.08, 0.09), wall_angles=(60.0,),
                                 n_realizations=4, seed=1)
    cf = jamprob.critical_fit(ds)
    assert np.isnan(cf["critical_width"][0])
    assert "fewer than two" in str(cf["verdict"].values[0])
