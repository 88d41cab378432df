"""Mass flux per point and the 2D Beverloo fit recover known truth (analysis.flux).

Coverage band: q ± 3 √(q(1−q)/N) for N draws (binomial; ~1 in 400 false alarm).
"""

import math

import numpy as np
import pytest

from analysis import flux, synthetic
from kernel.scene import GRAVITY

WIDTHS = tuple(np.linspace(0.028, 0.05, 5))


def _band(q, n):
    half = 3 * math.sqrt(q * (1 - q) / n)
    return q - half, q + half


def test_beverloo_formula():
    V = flux.beverloo(0.04, 0.6, 1.5, 2.6, 0.0067)
    assert V == pytest.approx(0.6 * 2.6 * math.sqrt(GRAVITY) * (0.04 - 1.5 * 0.0067) ** 1.5)
    assert flux.beverloo(0.005, 0.6, 1.5, 2.6, 0.0067) == 0.0


def test_beverloo_intervals_cover_truth():
    # 300 curves of 5 widths x 4 realizations with 3 % flux noise and one failed task.
    n_draws, cover_k, cover_c = 300, 0, 0
    for seed in range(n_draws):
        ds = synthetic.make_campaign(outlet_widths=WIDTHS, wall_angles=(60.0,),
                                     n_realizations=4, n_failed=1, seed=seed)
        fit = flux.fit(ds)
        k_true = synthetic.default_k(60.0)
        cover_k += float(fit["k_low"][0]) <= k_true <= float(fit["k_high"][0])
        cover_c += float(fit["C_low"][0]) <= 0.6 <= float(fit["C_high"][0])
    low, high = _band(0.95, n_draws)
    assert low <= cover_k / n_draws <= high
    assert low <= cover_c / n_draws <= high


def test_k_of_theta_and_exponent_recovered():
    ds = synthetic.make_campaign(outlet_widths=tuple(np.linspace(0.026, 0.06, 7)),
                                 wall_angles=(20.0, 45.0, 70.0), n_realizations=12, seed=1)
    fit = flux.fit(ds)
    for c, theta in enumerate(fit["wall_angle"].values):
        assert float(fit["k_low"][c]) <= synthetic.default_k(theta) <= float(fit["k_high"][c])
        assert abs(float(fit["exponent"][c]) - 1.5) < 4 * float(fit["exponent_se"][c])
    assert fit["k"].values[0] > fit["k"].values[-1]      # truth: k falls with θ


def test_per_point_interval_is_student_t_on_the_realizations():
    ds = synthetic.make_campaign(outlet_widths=(0.04,), wall_angles=(60.0,),
                                 n_realizations=8, seed=2)
    points = flux.per_point(ds, confidence=0.9)
    values = ds["mass_flux"].values
    se = values.std(ddof=1) / math.sqrt(values.size)
    half = 1.894579 * se       # t_{0.95} with 7 degrees of freedom (tables)
    assert float(points["mass_flux_se"][0]) == pytest.approx(se, rel=1e-12)
    assert float(points["mass_flux_low"][0]) == pytest.approx(values.mean() - half, rel=1e-6)
    assert float(points["mass_flux_high"][0]) == pytest.approx(values.mean() + half, rel=1e-6)


def test_flux_interval_covers_the_truth_at_its_nominal_rate_with_few_realizations():
    # The adaptive campaigns stop points at ~10 realizations; the percentile bootstrap covered
    # 91-92 % there for a nominal 95 %. 2,000 normal samples of 10: coverage's s.e. is 0.5 %.
    rng = np.random.default_rng(7)
    samples = rng.normal(0.05, 0.0015, size=(2000, 10))
    bounds = np.array([flux.mean_interval(s, 0.95)[1:] for s in samples])
    coverage = np.mean((bounds[:, 0] <= 0.05) & (0.05 <= bounds[:, 1]))
    assert 0.935 <= coverage <= 0.965


def test_single_realization_and_too_few_widths():
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.04), wall_angles=(60.0,),
                                 n_realizations=1, seed=0)
    points = flux.per_point(ds)
    assert np.isnan(points["mass_flux_se"].values).all()
    fit = flux.fit(ds, points)
    assert np.isnan(fit["C"].values).all()
    assert "at least 3" in str(fit["verdict"].values[0])
    # One realization at each of three widths still fits (no replicates: no lack-of-fit test).
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.04, 0.05), wall_angles=(60.0,),
                                 n_realizations=1, seed=0)
    fit = flux.fit(ds)
    assert np.isfinite(fit["k"].values).all()
    assert np.isnan(fit["lack_of_fit_pvalue"].values).all()


def test_lack_of_fit_detected():
    # Flux that does not follow the 3/2 law (power 2.2): the F test should reject.
    ds = synthetic.make_campaign(outlet_widths=tuple(np.linspace(0.026, 0.06, 7)),
                                 wall_angles=(60.0,), n_realizations=10, flux_noise=0.01, seed=4)
    D = ds["outlet_width"].values
    ds["mass_flux"][:] = ds["mass_flux"].values * ((D - 0.0075) / 0.03) ** 0.7
    fit = flux.fit(ds)
    assert float(fit["lack_of_fit_pvalue"][0]) < 1e-3
    assert "depart from the law" in str(fit["verdict"].values[0])


def test_lack_of_fit_pvalue_is_uniform_when_the_law_holds():
    """Flux that follows the law, with each realization's bulk density 10 % off its point's
    (the law holds per realization): the F test's p-value is uniform (mean 1/2, a tenth below
    0.1). The pure error used to be taken from the raw fluxes, which then carry the density
    scatter the model explains; the lack-of-fit sum came out negative and p as 1."""
    pvalues = []
    for seed in range(200):
        ds = synthetic.make_campaign(outlet_widths=WIDTHS, wall_angles=(60.0,),
                                     n_realizations=4, seed=seed)
        factor = 1.0 + 0.1 * np.random.default_rng(seed).standard_normal(ds["task"].size)
        ds["bulk_density"][:] = ds["bulk_density"].values * factor
        ds["mass_flux"][:] = ds["mass_flux"].values * factor
        pvalues.append(float(flux.fit(ds)["lack_of_fit_pvalue"][0]))
    pvalues = np.array(pvalues)
    assert np.isfinite(pvalues).all()
    # Mean of 200 uniforms: s.d. 0.02; fraction below 0.1: binomial band.
    assert abs(pvalues.mean() - 0.5) < 0.07
    low, high = _band(0.1, len(pvalues))
    assert low <= (pvalues < 0.1).mean() <= high
