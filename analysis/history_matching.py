"""History matching of a stochastic simulator in waves: emulators, implausibility, the space
not yet ruled out.

The method (Bower, Goldstein & Vernon 2010; Andrianakis et al. 2015 for stochastic models):

- Parameters live in a box; each is mapped to [0, 1] (linearly or on a log scale), and every
  computation here works in that unit cube.
- A wave runs the simulator at a space-filling design of points inside the space not yet ruled
  out (NROY, "not ruled out yet"), with a few replicates each. At each design point and for
  each observation, the replicates give an estimate of the statistic and the variance of that
  *estimate* (its sampling noise: s²/r for a mean, the Poisson variance for a count).
- One emulator per observation, a Gaussian process over the unit cube, is fitted on a scale on
  which that noise is close to Gaussian with a variance that hardly depends on the value:
  log for positive continuous statistics (the variance of log x̄ is the squared relative
  error), square root for counts and rates (the variance of √λ̂ of a Poisson count over an
  exposure E is 1/(4E), whatever λ). Each design point's own estimator variance is its noise
  (scikit-learn's ``GaussianProcessRegressor`` with a per-point ``alpha``), so a point with
  few replicates pulls the emulator less than a precise one; the emulator's variance is then
  that of the *mean* statistic, which is what the observation measures.
- The implausibility of x for observation j is

      I_j(x) = |E[f_j(x)] − z_j| / √(Var_emulator,j(x) + Var_observation,j + Var_discrepancy,j)

  on the emulation scale, and x is ruled out when the largest (or the second largest, for
  robustness to one poor emulator) I_j(x) exceeds a cutoff, 3 by default (Pukelsheim's 3σ
  rule: at least 95 % of any unimodal distribution lies within 3 standard deviations).
- Each wave's emulators are fitted on every run so far (the new ones fill the previous NROY,
  so that is where they are precise) and are trusted only there: a point is in the NROY of
  wave k when no wave 1 … k rules it out.

This module is pure: numpy, scipy.stats.qmc and scikit-learn, no MPI and no kernel, so the
synthetic-truth validation (bench.calibration) exercises exactly the code a DEM calibration
runs (campaign.calibrate).

References
----------
R. G. Bower, M. Goldstein & I. Vernon, Bayesian Analysis 5, 619 (2010).
I. Andrianakis et al., PLoS Comput. Biol. 11, e1003968 (2015).
I. Vernon, M. Goldstein & R. G. Bower, Bayesian Analysis 5, 697 (2010) (the cutoff, waves).
F. Pukelsheim, The American Statistician 48, 88 (1994) (the three-sigma rule).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import qmc

SCALES = ("linear", "log")
MIN_AMPLITUDE = 0.25
"""Least variance of the Matérn term, in units of the standardised data (see Emulator)."""
MAX_LENGTH_SCALE = 1.0
"""Longest Matérn length scale, in unit-cube widths (see Emulator)."""
TRANSFORMS = ("log", "sqrt", "identity")


@dataclass(frozen=True)
class Parameter:
    """One calibrated scene parameter: its range [low, high] and the scale of the design."""

    name: str
    low: float
    high: float
    scale: str = "linear"

    def to_unit(self, value):
        """Values of the parameter -> [0, 1]."""
        value = np.asarray(value, dtype=float)
        if self.scale == "log":
            return (np.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (value - self.low) / (self.high - self.low)

    def from_unit(self, u):
        """[0, 1] -> values of the parameter."""
        u = np.asarray(u, dtype=float)
        if self.scale == "log":
            return np.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


def to_scale(value, variance, transform: str, floor_variance: float = 0.0):
    """An estimate and its variance on the emulation scale (delta method).

    ``log``: (log v, var/v²); ``sqrt``: (√v, var/(4 max(v, √var))), with ``floor_variance``
    (on the sqrt scale) as the lower bound, which is what a zero count still says (1/(4E) for
    a count over an exposure E); ``identity``: unchanged.
    """
    value = np.asarray(value, dtype=float)
    variance = np.asarray(variance, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        if transform == "log":
            return np.log(value), variance / value**2
        if transform == "sqrt":
            root = np.sqrt(np.maximum(value, 0.0))
            # The delta method's 1/(4v) blows up as v -> 0 (an observed 0 ± se would be exact,
            # 1e-6 ± se would say nothing); below its own standard error v is not resolved,
            # so the standard error takes its place there.
            scale = np.maximum(value, np.sqrt(np.maximum(variance, 0.0)))
            var = np.where(scale > 0, variance / (4.0 * scale), np.inf)
            return root, np.maximum(np.where(np.isfinite(var), var, floor_variance),
                                    floor_variance)
    return value, variance


def from_scale(y, transform: str):
    """Emulation scale -> the statistic's own scale."""
    y = np.asarray(y, dtype=float)
    if transform == "log":
        return np.exp(y)
    if transform == "sqrt":
        return np.maximum(y, 0.0) ** 2
    return y


@dataclass(frozen=True)
class Target:
    """An observation on the emulation scale: z, and the variances of the observation and of
    the model discrepancy."""

    name: str
    transform: str
    z: float
    observation_variance: float
    discrepancy_variance: float = 0.0

    @classmethod
    def of(cls, name: str, value: float, variance: float, transform: str,
           relative_discrepancy: float = 0.0, floor_variance: float = 0.0) -> "Target":
        """From the observed value, its variance (natural scale) and a relative model
        discrepancy (a standard deviation as a fraction of the value)."""
        z, var = to_scale(value, variance, transform, floor_variance)
        _, disc = to_scale(value, (relative_discrepancy * value) ** 2, transform)
        return cls(name, transform, float(z), float(var), float(disc))


class Emulator:
    """A Gaussian process of one statistic over the unit cube, with known per-point noise.

    The covariance is a Matérn (ν = 5/2) term plus a linear one (a straight line with
    random coefficients in the centred unit coordinates): the line carries the trend across
    the box with its own uncertainty in the predicted variance, so far from the runs the
    prediction neither falls back to the runs' average nor pretends to know the slope. Two
    bounds on the Matérn term keep a wave's emulator from believing it knows more than a
    dozen noisy runs can tell (bench.calibration, docs/calibration.md): its amplitude is at
    least a quarter of the standardised variance (:data:`MIN_AMPLITUDE`), and its length
    scales at most the box's width (:data:`MAX_LENGTH_SCALE`). Without them the likelihood
    of a first wave often prefers "a line and almost nothing else", and that emulator rules
    out the truth where the function curves, at the box's corners and edges: the truth
    survived in 90 % of 40 synthetic trials with bounds (0.05, 10), in 100 % with (0.25, 1).
    Targets are standardised here (not by scikit-learn's ``normalize_y``, which
    would leave ``alpha`` in the wrong units): y' = (y − m)/s and alpha' = var/s².

    After the fit, the leave-one-out errors of the runs, each over its predicted standard
    deviation (noise included), should be standard normal; when their mean square exceeds 1
    the emulator was overconfident and every predicted variance is multiplied by it (the
    diagnostic of Bastos & O'Hagan 2009, used as a correction).
    """

    def __init__(self, seed: int = 0, restarts: int = 3):
        self.seed, self.restarts = seed, restarts
        self.gp = None
        self.inflation = 1.0

    def fit(self, u: np.ndarray, y: np.ndarray, variance: np.ndarray) -> "Emulator":
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, DotProduct, Matern

        u = np.atleast_2d(np.asarray(u, dtype=float)) - 0.5
        y = np.asarray(y, dtype=float)
        variance = np.maximum(np.asarray(variance, dtype=float), 1e-12)
        d = u.shape[1]
        self.mean = float(y.mean())
        self.scale = float(y.std()) if y.size > 1 and y.std() > 0 else 1.0
        alpha = np.maximum(variance / self.scale**2, 1e-10)
        kernel = (ConstantKernel(1.0, (MIN_AMPLITUDE, 1e2))
                  * Matern(length_scale=np.full(d, 0.4),
                           length_scale_bounds=(0.05, MAX_LENGTH_SCALE), nu=2.5)
                  + ConstantKernel(1.0, (1e-4, 1e2))
                  * DotProduct(sigma_0=1e-3, sigma_0_bounds="fixed"))
        self.gp = GaussianProcessRegressor(kernel=kernel, alpha=alpha, normalize_y=False,
                                           n_restarts_optimizer=self.restarts,
                                           random_state=self.seed)
        target = (y - self.mean) / self.scale
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            self.gp.fit(u, target)
        kinv = np.linalg.inv(self.gp.kernel_(u) + np.diag(alpha))
        diag = np.diag(kinv)
        self.loo_z = (kinv @ target) / np.sqrt(diag)  # LOO error over its LOO s.d.
        # Mean square, and the 90th percentile against the normal's 1.645: a few poorly
        # predicted runs (at the box's edges, where the function curves most) must count
        # even when the many well predicted ones dilute the mean.
        tail = float(np.quantile(np.abs(self.loo_z), 0.9)) / 1.6449
        self.inflation = max(1.0, float(np.mean(self.loo_z**2)), tail**2)
        return self

    def predict(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of the emulated (mean) statistic at ``u``, emulation scale."""
        mu, sd = self.gp.predict(np.atleast_2d(u) - 0.5, return_std=True)
        return self.mean + self.scale * mu, self.inflation * (self.scale * sd) ** 2

@dataclass
class Wave:
    """The emulators of one wave and the rule that rules points out."""

    targets: list[Target]
    emulators: list[Emulator | None]
    """None for an observation none of whose design points measured it (it rules nothing out)."""
    cutoff: float = 3.0
    order: int = 1
    """1: the largest implausibility over the observations decides; 2: the second largest."""

    def implausibility(self, u: np.ndarray) -> np.ndarray:
        """[m, observations] implausibilities at ``u`` [m, d] (0 where no emulator)."""
        u = np.atleast_2d(u)
        out = np.zeros((u.shape[0], len(self.targets)))
        for j, (t, em) in enumerate(zip(self.targets, self.emulators)):
            if em is None:
                continue
            mu, var = em.predict(u)
            out[:, j] = np.abs(mu - t.z) / np.sqrt(var + t.observation_variance
                                                   + t.discrepancy_variance)
        return out

    def measure(self, u: np.ndarray) -> np.ndarray:
        """The implausibility that decides (largest or second largest), [m]."""
        imp = np.sort(self.implausibility(u), axis=1)[:, ::-1]
        k = min(self.order, imp.shape[1]) - 1
        return imp[:, k]

    def plausible(self, u: np.ndarray) -> np.ndarray:
        return self.measure(u) <= self.cutoff


@dataclass
class HistoryMatch:
    """The waves so far, and what follows from them: the NROY space, designs, the best point."""

    parameters: list[Parameter]
    cutoff: float = 3.0
    order: int = 1
    seed: int = 0
    waves: list[Wave] = field(default_factory=list)

    @property
    def dim(self) -> int:
        return len(self.parameters)

    def to_unit(self, values: np.ndarray) -> np.ndarray:
        values = np.atleast_2d(values)
        return np.column_stack([p.to_unit(values[:, i]) for i, p in enumerate(self.parameters)])

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        u = np.atleast_2d(u)
        return np.column_stack([p.from_unit(u[:, i]) for i, p in enumerate(self.parameters)])

    def plausible(self, u: np.ndarray, waves: int | None = None) -> np.ndarray:
        """Whether each point is in the NROY space of the first ``waves`` waves (all)."""
        u = np.atleast_2d(u)
        keep = np.ones(u.shape[0], bool)
        for wave in self.waves[:waves]:
            if keep.any():
                keep[keep] = wave.plausible(u[keep])
        return keep

    def measure(self, u: np.ndarray) -> np.ndarray:
        """The implausibility that rules each point out over all waves: the largest of each
        wave's deciding one (a point is out when any wave rules it out); 0 before any wave."""
        u = np.atleast_2d(u)
        if not self.waves:
            return np.zeros(len(u))
        return np.max([w.measure(u) for w in self.waves], axis=0)

    def candidates(self, n: int, salt: int = 0) -> np.ndarray:
        """A scrambled Sobol' sample of ``n`` points of the unit cube (deterministic)."""
        m = max(1, math.ceil(math.log2(max(n, 2))))
        return qmc.Sobol(self.dim, scramble=True, seed=self.seed * 1009 + salt).random_base2(m)

    def nroy_sample(self, n: int = 16384, salt: int = 0, minimum: int = 256
                    ) -> tuple[np.ndarray, float]:
        """Points of the NROY space and its volume fraction of the box.

        Sobol' points are kept when no wave rules them out; when fewer than ``minimum``
        survive, more are drawn around the survivors (Gaussian steps of the survivors' own
        spread, kept if plausible) so that a design can still fill a small NROY space. The
        fraction is that of the Sobol' sample (0 when none survived).
        """
        u = self.candidates(n, salt)
        keep = self.plausible(u)
        fraction = float(keep.mean())
        pool = u[keep]
        rng = np.random.default_rng(self.seed * 7919 + salt)
        tries = 0
        while 0 < len(pool) < minimum and tries < 20:
            spread = np.maximum(pool.std(axis=0), 0.5 / n ** (1 / self.dim))
            step = pool[rng.integers(len(pool), size=4 * minimum)] + \
                rng.normal(size=(4 * minimum, self.dim)) * spread
            step = step[np.all((step >= 0) & (step <= 1), axis=1)]
            pool = np.vstack([pool, step[self.plausible(step)]])
            tries += 1
        return pool, fraction

    def design(self, n: int, wave: int, avoid: np.ndarray | None = None,
               candidates: int = 16384) -> np.ndarray:
        """``n`` design points of wave ``wave`` (0-based) in the unit cube.

        Wave 0: an optimised Latin hypercube of the box. Later waves: a maximin subset of the
        NROY sample (greedy farthest-point selection, started from the sample point farthest
        from the earlier design points ``avoid``), so that the points fill the space left and
        keep away from runs already made, drawn from ``candidates`` Sobol' points (the same
        sample the space left is measured on). Empty when nothing is left.
        """
        if wave == 0:
            lhs = qmc.LatinHypercube(self.dim, seed=self.seed, optimization="random-cd")
            return lhs.random(n)
        pool, _ = self.nroy_sample(n=candidates, salt=wave)
        if len(pool) == 0:
            return np.zeros((0, self.dim))
        chosen: list[int] = []
        dist = np.full(len(pool), np.inf)
        if avoid is not None and len(avoid):
            for a in np.atleast_2d(avoid):
                dist = np.minimum(dist, np.linalg.norm(pool - a, axis=1))
        for _ in range(min(n, len(pool))):
            k = int(np.argmax(dist))
            chosen.append(k)
            dist = np.minimum(dist, np.linalg.norm(pool - pool[k], axis=1))
        return pool[chosen]

    def fit_wave(self, targets: list[Target], u: np.ndarray, values: np.ndarray,
                 variances: np.ndarray, restarts: int = 3,
                 units: np.ndarray | None = None) -> Wave:
        """Fit the next wave's emulators and append the wave.

        Parameters
        ----------
        targets : the observations on the emulation scale.
        u : [n, d] design points run so far (all waves), unit cube.
        values, variances : [n, observations] estimates and their variances on the emulation
            scale (NaN where a point did not measure an observation).
        units : [n, observations] what each estimate averages over (realizations, survival
            intervals, seconds of flow). When given, the variances are pooled: each point's
            variance becomes the pooled variance of one unit over its units (see
            :func:`pooled_variances`).

        Every run so far is used, also those outside the current NROY space: a later wave's
        design fills the space left, so its emulator is most precise there, while the
        earlier runs keep it from extrapolating wildly at the edges of that space (fitting
        on the few runs inside a small space alone gave overconfident, flat emulators that
        ruled the truth out; bench.calibration).
        """
        u = np.atleast_2d(u)
        if units is not None:
            variances = pooled_variances(variances, units)
        emulators: list[Emulator | None] = []
        for j, _ in enumerate(targets):
            ok = np.isfinite(values[:, j]) & np.isfinite(variances[:, j])
            if ok.sum() < 3:
                emulators.append(None)
                continue
            em = Emulator(seed=self.seed + 31 * len(self.waves) + j, restarts=restarts)
            emulators.append(em.fit(u[ok], values[ok, j], variances[ok, j]))
        wave = Wave(targets, emulators, self.cutoff, self.order)
        self.waves.append(wave)
        return wave

    def best(self, u: np.ndarray) -> int:
        """Index of the point of ``u`` with the least deciding implausibility: the last wave's
        among the NROY points (its emulators are the ones to trust there); when every point is
        ruled out, the largest over all waves (a point an earlier wave ruled out strongly is
        not the least implausible because the last wave's emulators never looked there)."""
        keep = self.plausible(u)
        if keep.any():
            return int(np.argmin(np.where(keep, self.waves[-1].measure(u), np.inf)))
        return int(np.argmin(self.measure(u)))


def pooled_variances(variances: np.ndarray, units: np.ndarray) -> np.ndarray:
    """Each estimate's variance from the variance of one unit pooled over the design points.

    With four replicates a point's own s² has three degrees of freedom: a fifth of the time it
    is less than a third of the truth, and the emulator then trusts that point three times too
    much (bench.calibration: a tenth of the truths were ruled out so). On the emulation scales
    the variance of one unit hardly depends on the parameters (the squared coefficient of
    variation of a flux on the log scale, 1/4 times the dispersion of a count on the square-root
    scale, about 1 for a survival interval on the log scale), so its units-weighted mean over
    the points, divided by a point's own units, is the better estimate of that point's
    variance.
    """
    variances = np.array(variances, dtype=float)
    units = np.asarray(units, dtype=float)
    for j in range(variances.shape[1]):
        ok = np.isfinite(variances[:, j]) & (units[:, j] > 0)
        if ok.sum() < 2:
            continue
        per_unit = variances[ok, j] * units[ok, j]
        pooled = float(np.sum(per_unit * units[ok, j]) / np.sum(units[ok, j]))
        variances[ok, j] = pooled / units[ok, j]
    return variances


def replicate_scores(measure: np.ndarray, estimator_variance: np.ndarray,
                     total_variance: np.ndarray, replicates: np.ndarray, cost: np.ndarray,
                     cutoff: float = 3.0) -> np.ndarray:
    """Value of one more replicate at each earlier design point, per core-second.

    A replicate shrinks a point's estimator variance from v/r to v/(r + 1), i.e. by
    v/(r(r + 1)) where v/r is today's; relative to the point's total implausibility variance
    that is how much it sharpens the verdict there. It matters most where the verdict is
    close: the gain is weighted by exp(−(I − c)²/2), I the point's implausibility and c the
    cutoff. Summed over the observations and divided by the expected cost of a replicate.

    Parameters
    ----------
    measure : [n] or [n, obs] implausibility of each point.
    estimator_variance : [n, obs] variance of each point's estimates (v/r), emulation scale.
    total_variance : [n, obs] Var_emulator + Var_observation + Var_discrepancy there.
    replicates : [n] replicates so far; cost : [n] core-seconds of one replicate.
    """
    measure = np.asarray(measure, dtype=float)
    if measure.ndim == 1:
        measure = measure[:, None]
    r = np.asarray(replicates, dtype=float)[:, None]
    v = np.nan_to_num(np.asarray(estimator_variance, dtype=float), nan=0.0, posinf=0.0)
    gain = v / (r + 1.0) / np.maximum(np.asarray(total_variance, dtype=float), 1e-300)
    weight = np.exp(-0.5 * (np.nan_to_num(measure, nan=cutoff + 10) - cutoff) ** 2)
    return (weight * gain).sum(axis=1) / np.maximum(np.asarray(cost, dtype=float), 1e-9)


def allocate_replicates(scores_of, n: int, replicates: np.ndarray) -> np.ndarray:
    """Greedy allocation of ``n`` replicates: each to the point whose score (``scores_of``,
    a function of the replicate counts) is highest, the counts updated after each. Returns
    the replicates added per point."""
    added = np.zeros(len(replicates), int)
    for _ in range(n):
        scores = scores_of(np.asarray(replicates) + added)
        if not np.any(scores > 0):
            break
        added[int(np.argmax(scores))] += 1
    return added


STOP_REASONS = {
    "max_waves": "the last wave allowed has run",
    "converged": "the space not ruled out stopped shrinking",
    "empty": "every point is ruled out: no parameters in the box match all observations",
    "budget": "the budget cannot pay for another wave",
}


@dataclass(frozen=True)
class Settings:
    """How the waves run (the calibration file's [calibration] table)."""

    design_points: int = 12
    """New design points per wave."""
    realizations: int = 4
    """Replicates of each new design point (at every observation's scene point)."""
    max_waves: int = 4
    stop_shrinkage: float = 0.8
    """Stop when a wave leaves more than this fraction of the previous NROY volume."""
    replicate_fraction: float = 0.25
    """Share of a wave's realizations (after the first wave) that go to more replicates of
    earlier points, where they sharpen the verdict most per core-second."""
    budget_core_hours: float | None = None
    candidates: int = 16384
    """Sobol' points on which the NROY volume is measured and designs are chosen."""


@dataclass
class Runs:
    """Every design point run so far, its estimates pooled over all its replicates."""

    u: np.ndarray
    """[n, d] unit-cube coordinates."""
    replicates: np.ndarray
    """[n] realizations run at each point (at each observation's scene point)."""
    values: np.ndarray
    """[n, obs] estimates on the emulation scale (NaN: not measured)."""
    variances: np.ndarray
    """[n, obs] their estimator variances."""
    cost: np.ndarray
    """[n] mean core-seconds of one replicate (all scene points of the design point)."""
    units: np.ndarray | None = None
    """[n, obs] what each estimate averages over (:func:`pooled_variances`)."""


@dataclass(frozen=True)
class Plan:
    """What the next wave runs: new design points and more replicates of earlier ones, or
    why there is no next wave."""

    new_points: np.ndarray
    replicates: np.ndarray
    """[n_runs] replicates to add to each earlier point."""
    stop: str | None = None


def nroy_fractions(hm: HistoryMatch, n: int) -> list[float]:
    """NROY volume fraction after each wave (1 before any), on one Sobol' sample."""
    u = hm.candidates(n, salt=0)
    keep = np.ones(len(u), bool)
    out = [1.0]
    for wave in hm.waves:  # one pass: each wave judges only what the earlier ones kept
        if keep.any():
            keep[keep] = wave.plausible(u[keep])
        out.append(float(keep.mean()))
    return out


def plan_wave(hm: HistoryMatch, runs: Runs | None, settings: Settings,
              spent_core_seconds: float = 0.0, expected_cost: float | None = None) -> Plan:
    """The next wave, from the waves fitted so far (``hm.waves``) and the runs made.

    ``expected_cost``: core-seconds of one replicate of a new point (default: the mean of the
    runs'); with the budget, a wave that cannot be paid for is not started.
    """
    d = hm.dim
    none = np.zeros(0 if runs is None else len(runs.u), int)
    total = settings.design_points * settings.realizations
    per_new = expected_cost if expected_cost is not None else (
        float(np.mean(runs.cost)) if runs is not None and len(runs.cost) else None)
    unpaid = (settings.budget_core_hours is not None and per_new is not None
              and settings.budget_core_hours * 3600.0 - spent_core_seconds < per_new * total)
    if runs is None or len(hm.waves) == 0:  # the first wave too: never start what cannot be paid
        if unpaid:
            return Plan(np.zeros((0, d)), none, "budget")
        return Plan(hm.design(settings.design_points, 0), none)
    if len(hm.waves) >= settings.max_waves:
        return Plan(np.zeros((0, d)), none, "max_waves")
    fractions = nroy_fractions(hm, settings.candidates)
    if fractions[-1] == 0.0:
        return Plan(np.zeros((0, d)), none, "empty")
    if len(fractions) >= 3 and fractions[-1] > settings.stop_shrinkage * fractions[-2]:
        return Plan(np.zeros((0, d)), none, "converged")
    if unpaid:
        return Plan(np.zeros((0, d)), none, "budget")
    n_replicates = int(round(settings.replicate_fraction * total))
    inside = hm.plausible(runs.u)
    wave = hm.waves[-1]
    imp = wave.implausibility(runs.u)
    emu_var = np.zeros_like(imp)
    for j, em in enumerate(wave.emulators):
        if em is not None:
            emu_var[:, j] = em.predict(runs.u)[1]
    obs_var = np.array([t.observation_variance + t.discrepancy_variance for t in wave.targets])
    variances = runs.variances if runs.units is None else \
        pooled_variances(runs.variances, runs.units)
    per_real = variances * runs.replicates[:, None]  # variance of one realization

    def scores(counts):
        est = per_real / counts[:, None]
        s = replicate_scores(imp, est, emu_var + obs_var + est, counts, runs.cost, hm.cutoff)
        return np.where(inside, s, 0.0)

    added = allocate_replicates(scores, n_replicates, runs.replicates.astype(int))
    # What no earlier point is worth replicating goes to new points: a wave runs its size.
    n_new = max(1, (total - int(added.sum())) // settings.realizations)
    new = hm.design(n_new, len(hm.waves), avoid=runs.u, candidates=settings.candidates)
    if len(new) == 0:
        return Plan(new, none, "empty")
    return Plan(new, added)
