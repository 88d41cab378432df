"""bench.preset: the rate-ratio interval and the verdict of the preset study."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.preset import mean_ratio, rate_ratio, verdict


def test_equal_rates_give_ratio_one_and_the_poisson_width():
    ratio, low, high, p = rate_ratio(400, 8000.0, 400, 8000.0)
    assert ratio == pytest.approx(1.0)
    assert p == pytest.approx(1.0)
    # Large counts: close to exp(±1.96 √(1/n + 1/n_ref)).
    half = 1.96 * math.sqrt(2 / 400)
    assert low == pytest.approx(math.exp(-half), rel=0.01)
    assert high == pytest.approx(math.exp(half), rel=0.01)


def test_ratio_scales_with_exposure_and_is_exact_for_small_counts():
    ratio, low, high, _ = rate_ratio(10, 100.0, 10, 200.0)
    assert ratio == pytest.approx(2.0)
    assert low < 2.0 < high
    # No events on one side: the ratio is 0 with a finite upper bound.
    ratio, low, high, p = rate_ratio(0, 100.0, 8, 100.0)
    assert ratio == 0.0 and low == 0.0 and 0 < high < 1 and p < 0.01
    assert all(math.isnan(v) for v in rate_ratio(0, 100.0, 0, 100.0))
    assert all(math.isnan(v) for v in rate_ratio(3, 0.0, 3, 100.0))


def test_rate_ratio_interval_covers_at_the_stated_rate():
    rng = np.random.default_rng(7)
    covered = 0
    for _ in range(400):
        n, m = rng.poisson(50 * 1.3), rng.poisson(40)
        _, low, high, _ = rate_ratio(n, 50.0, m, 40.0)
        covered += low <= 1.3 <= high
    assert covered / 400 >= 0.93  # exact intervals are conservative


def test_mean_ratio_of_fluxes():
    ratio, low, high, p = mean_ratio([1.02, 0.98, 1.0], [1.0, 1.01, 0.99])
    assert ratio == pytest.approx(1.0, abs=1e-9) and low < 1.0 < high and p > 0.5
    assert all(math.isnan(v) for v in mean_ratio([1.0], [1.0, 1.1]))


def row(jl, jh, sl, sh):
    return {"jam_probability_ratio_low": jl, "jam_probability_ratio_high": jh,
            "mean_survival_ratio_low": sl, "mean_survival_ratio_high": sh}


def test_verdict_distinguishes_equivalent_undecided_and_different():
    assert verdict(row(0.93, 1.08, 0.95, 1.06)) == "indistinguishable"
    assert verdict(row(0.85, 1.15, 0.95, 1.06)).startswith("no difference detected")
    assert verdict(row(1.02, 1.2, 0.95, 1.06)) == "different"
    assert verdict(row(0.9, 1.1, 0.8, 0.97)) == "different"
    assert verdict(row(math.nan, 1.1, 0.9, 1.0)) == "not measured"
