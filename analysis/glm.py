"""Poisson regression with exposure (log link), the counting model behind jam rates.

Counts n_i of jams observed over exposures E_i (grains discharged, or seconds of flow) are
modelled as independent Poisson variables with mean μ_i = E_i exp(x_i·β). Observations with
n_i = 0 carry information through −μ_i in the log-likelihood and need no special treatment.
scipy has no GLM, so the maximum-likelihood fit is :func:`scipy.optimize.minimize` (trust-region
Newton with the analytic gradient and Hessian) on standardized columns; the covariance is the
inverse Fisher information, scaled by the Pearson dispersion when the counts are over-dispersed
(quasi-Poisson).

References
----------
P. McCullagh & J. A. Nelder, Generalized Linear Models, 2nd ed. (Chapman & Hall 1989), ch. 6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize, special


@dataclass(frozen=True)
class PoissonFit:
    """Result of :func:`poisson_fit`.

    Attributes
    ----------
    params : ndarray [p]
        β̂ (columns of the design matrix as given).
    cov : ndarray [p, p]
        Covariance of β̂ (inverse Fisher information, times ``dispersion`` if that is > 1 and
        scaling was asked for).
    loglik : float
        Maximized log-likelihood (including −log n!).
    dispersion : float
        Pearson χ²/(N − p); ≈ 1 for Poisson counts, NaN when N ≤ p.
    converged : bool
        False when the optimizer failed or the maximum is at infinity (e.g. all counts 0).
    n_obs : int
        Number of observations.
    """

    params: np.ndarray
    cov: np.ndarray
    loglik: float
    dispersion: float
    converged: bool
    n_obs: int

    @property
    def aic(self) -> float:
        """Akaike information criterion −2ℓ + 2p."""
        return -2.0 * self.loglik + 2.0 * self.params.size

    @property
    def stderr(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))


def poisson_fit(counts, exposure, design, scale_overdispersion: bool = True) -> PoissonFit:
    """Maximum-likelihood Poisson regression with an exposure offset.

    Parameters
    ----------
    counts : array_like [N]
        Observed counts n_i (≥ 0).
    exposure : array_like [N]
        Exposures E_i (> 0), in whatever unit the rate is per.
    design : array_like [N, p]
        Design matrix X (include a column of ones for an intercept).
    scale_overdispersion : bool
        Multiply the covariance by the Pearson dispersion when it exceeds 1.

    Returns
    -------
    PoissonFit
    """
    n = np.asarray(counts, float)
    exposure = np.asarray(exposure, float)
    X = np.atleast_2d(np.asarray(design, float))
    if X.shape[0] != n.size:
        X = X.T
    keep = exposure > 0
    n, exposure, X = n[keep], exposure[keep], X[keep]
    p = X.shape[1]
    nan_fit = PoissonFit(np.full(p, np.nan), np.full((p, p), np.nan), np.nan, np.nan, False,
                         int(n.size))
    if n.size == 0 or n.sum() == 0:
        return nan_fit
    # Standardize non-constant columns so that the Hessian is well conditioned.
    mean = X.mean(axis=0)
    spread = X.std(axis=0)
    constant = spread == 0
    mean[constant], spread[constant] = 0.0, 1.0
    Z = (X - mean) / spread
    offset = np.log(exposure)
    const_log_fact = special.gammaln(n + 1).sum()

    def negloglik(b):
        eta = offset + Z @ b
        return -(n @ eta - np.exp(eta).sum())

    def grad(b):
        mu = np.exp(offset + Z @ b)
        return -(Z.T @ (n - mu))

    def hess(b):
        mu = np.exp(offset + Z @ b)
        return (Z * mu[:, None]).T @ Z

    start = np.linalg.lstsq(Z, np.full(n.size, np.log(n.sum() / exposure.sum())) - 0.0,
                            rcond=None)[0]
    result = optimize.minimize(negloglik, start, jac=grad, hess=hess, method="trust-exact")
    b = result.x
    info = hess(b)
    try:
        cov_z = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return nan_fit
    # Back to the original columns: β = A b with A mapping standardized to raw coefficients.
    A = np.diag(1.0 / spread)
    A[np.flatnonzero(constant), :] -= (mean / spread)[None, :]
    params = A @ b
    cov = A @ cov_z @ A.T
    mu = np.exp(offset + Z @ b)
    dof = n.size - p
    dispersion = float(((n - mu) ** 2 / mu).sum() / dof) if dof > 0 else np.nan
    if scale_overdispersion and np.isfinite(dispersion) and dispersion > 1:
        cov = cov * dispersion
    # A maximum at infinity shows up as a vanishing fitted count somewhere with a huge slope.
    converged = bool(result.success and np.all(np.isfinite(params))
                     and np.all(np.abs(b) < 50))
    loglik = -result.fun - const_log_fact
    return PoissonFit(params, cov, float(loglik), dispersion, converged, int(n.size))


def garwood_interval(count, exposure, confidence: float = 0.95):
    """Exact (Garwood) interval for a Poisson rate n/E.

    Parameters
    ----------
    count : array_like
        Observed counts n.
    exposure : array_like
        Exposures E (> 0).

    Returns
    -------
    (rate, low, high) : ndarrays
        n/E and [χ²_{α/2}(2n)/2E, χ²_{1−α/2}(2n+2)/2E]; low = 0 when n = 0.
    """
    from scipy import stats

    n = np.asarray(count, float)
    exposure = np.asarray(exposure, float)
    alpha = 1 - confidence
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = n / exposure
        low = np.where(n > 0, stats.chi2.ppf(alpha / 2, 2 * n) / (2 * exposure), 0.0)
        high = stats.chi2.ppf(1 - alpha / 2, 2 * n + 2) / (2 * exposure)
    return rate, low, high


def rate_ratio(count_a, exposure_a, count_b, exposure_b, confidence: float = 0.95):
    """Exact conditional comparison of two Poisson rates, R = (n_a/E_a)/(n_b/E_b).

    Given the total n = n_a + n_b, n_a is binomial with p = R s/(R s + 1 − s), s the share
    E_a/(E_a + E_b) of the exposure; the Clopper–Pearson interval of p maps to one of R, and
    the binomial test of p = s is the test of equal rates.

    Returns
    -------
    (ratio, low, high, pvalue) : floats
        R̂ (NaN when n_b = 0), its exact interval at ``confidence`` (high = inf when n_b = 0,
        low = 0 when n_a = 0), and the two-sided p-value of R = 1 (1 when n = 0).
    """
    from scipy import stats

    n_a, n_b = int(count_a), int(count_b)
    e_a, e_b = float(exposure_a), float(exposure_b)
    if e_a <= 0 or e_b <= 0:
        raise ValueError(f"exposures must be > 0, got {e_a!r} and {e_b!r}")
    n = n_a + n_b
    if n == 0:
        return float("nan"), 0.0, float("inf"), 1.0
    test = stats.binomtest(n_a, n, e_a / (e_a + e_b))
    ci = test.proportion_ci(confidence, method="exact")
    odds = lambda p: p / (1 - p) * e_b / e_a if p < 1 else float("inf")  # noqa: E731
    ratio = (n_a / e_a) / (n_b / e_b) if n_b else float("nan")
    return ratio, odds(ci.low), odds(ci.high), float(test.pvalue)
