"""Operational profile (OP): a density over initial states fitted from mission samples.

Both fits are mixtures of axis-aligned Gaussians,

    G(x) = sum_k w_k prod_j N(x_j; mu_kj, s_kj^2),

because then the OP mass of any box is exact (a sum of products of normal CDFs, see
`OperationalProfile.box_mass`) instead of a density at the centre times a volume:

- "kde": a Gaussian product-kernel KDE, one component per sample (w_k = 1/n, mu_k = x_k),
  bandwidth s_j = c * sigma_j with sigma_j the sample standard deviation of component j and c
  by Scott's rule n^(-1/(d+4)), Silverman's rule (4 / ((d+2) n))^(1/(d+4)), or maximum
  leave-one-out likelihood ("cv"). A product kernel (diagonal bandwidth) rather than
  scipy.stats.gaussian_kde's full-covariance kernel: the latter has no closed-form box mass.
- "gmm": scikit-learn's GaussianMixture with diagonal covariances on standardised data, the
  number of components chosen by BIC.

Degenerate components: a state component with (near) zero spread over the whole sample set
(e.g. every mission starts at rest, u = v = w = r = 0) is "fixed": the OP is a point mass at
that value there (s_kj = 0). Densities (`logpdf`) are then w.r.t. Lebesgue measure on the
other ("active") components only, and a box's mass carries the factor [lo_j <= v_j <= hi_j].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.special import logsumexp, ndtr

__all__ = [
    "OperationalProfile",
    "ProfileSettings",
    "bandwidth_factor",
    "find_fixed_dims",
    "fit_profile",
]

# Rows of components x boxes x dims evaluated at once in box_mass (bounds memory to ~32 MB).
_MASS_CHUNK_ELEMENTS = 4_000_000


@dataclass(frozen=True)
class ProfileSettings:
    """How to fit the OP.

    method: "kde" or "gmm". bandwidth: "scott" | "silverman" | "cv" or a positive factor c
    (KDE only). gmm_max_components: largest mixture tried (BIC picks); gmm_components: use
    exactly this many instead (the bootstrap refits with the full-data count).
    fixed_tol: a component whose sample range is <= fixed_tol (in its own unit) is fixed.
    min_scale: smallest kernel width in any active component (same unit as the component),
    so that a prefix of the data with a repeated value still gives a proper density.
    """

    method: Literal["kde", "gmm"] = "kde"
    bandwidth: str | float = "scott"
    gmm_max_components: int = 6
    gmm_components: int | None = None
    seed: int = 0
    fixed_tol: float = 0.0
    min_scale: float = 1e-9

    def __post_init__(self) -> None:
        if self.method not in ("kde", "gmm"):
            raise ValueError(f"ProfileSettings.method must be 'kde' or 'gmm', got {self.method!r}")
        if isinstance(self.bandwidth, str):
            if self.bandwidth not in ("scott", "silverman", "cv"):
                raise ValueError(
                    "ProfileSettings.bandwidth must be 'scott', 'silverman', 'cv' or a positive"
                    f" number, got {self.bandwidth!r}"
                )
        elif not (math.isfinite(self.bandwidth) and self.bandwidth > 0):
            raise ValueError(f"ProfileSettings.bandwidth must be > 0, got {self.bandwidth!r}")
        if self.gmm_max_components < 1:
            raise ValueError("ProfileSettings.gmm_max_components must be >= 1")
        if self.gmm_components is not None and self.gmm_components < 1:
            raise ValueError("ProfileSettings.gmm_components must be >= 1")
        if not (self.fixed_tol >= 0 and self.min_scale > 0):
            raise ValueError("ProfileSettings.fixed_tol must be >= 0 and min_scale > 0")


@dataclass(frozen=True)
class OperationalProfile:
    """A mixture of axis-aligned Gaussians over the d state components.

    weights (K,) summing to 1; means (K, d); scales (K, d) standard deviations, > 0 on active
    components and exactly 0 on fixed ones (the same components for every k).
    """

    weights: np.ndarray
    means: np.ndarray
    scales: np.ndarray
    method: str
    description: str = ""
    n_samples: int = 0
    _active: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        w, mu, s = (
            np.asarray(a, dtype=np.float64) for a in (self.weights, self.means, self.scales)
        )
        if mu.ndim != 2 or s.shape != mu.shape or w.shape != (mu.shape[0],):
            raise ValueError(f"shapes: weights {w.shape}, means {mu.shape}, scales {s.shape}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(s))):
            raise ValueError("OperationalProfile: non-finite weights, means or scales")
        if np.any(w < 0) or abs(w.sum() - 1.0) > 1e-9:
            raise ValueError("OperationalProfile: weights must be >= 0 and sum to 1")
        active = s[0] > 0
        if np.any((s > 0) != active[None, :]):
            raise ValueError("OperationalProfile: fixed components must be fixed in every term")
        if np.any(np.ptp(mu[:, ~active], axis=0) > 0):
            raise ValueError("OperationalProfile: a fixed component must have one value")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "means", mu)
        object.__setattr__(self, "scales", s)
        object.__setattr__(self, "_active", active)

    @property
    def n_dims(self) -> int:
        return self.means.shape[1]

    @property
    def n_components(self) -> int:
        return self.means.shape[0]

    @property
    def active_dims(self) -> np.ndarray:
        """Indices of the components with a continuous density."""
        return np.flatnonzero(self._active)

    @property
    def fixed_dims(self) -> np.ndarray:
        return np.flatnonzero(~self._active)

    @property
    def fixed_values(self) -> np.ndarray:
        """(len(fixed_dims),) the point-mass values."""
        return self.means[0, ~self._active]

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """log density at x (B, d) w.r.t. Lebesgue measure on the active components (B,).

        Points off a fixed component's value get -inf.
        """
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        a = self._active
        xa, mu, s = x[:, a], self.means[:, a], self.scales[:, a]
        out = np.empty(x.shape[0])
        step = max(1, _MASS_CHUNK_ELEMENTS // max(1, mu.size))
        log_norm = -np.sum(np.log(s), axis=1) - 0.5 * a.sum() * math.log(2 * math.pi)
        log_w = np.log(np.where(self.weights > 0, self.weights, 1e-300))
        for i in range(0, x.shape[0], step):
            z = (xa[i : i + step, None, :] - mu[None]) / s[None]
            out[i : i + step] = logsumexp(log_w + log_norm - 0.5 * np.sum(z * z, axis=2), axis=1)
        off = np.any(x[:, ~a] != self.fixed_values, axis=1)
        out[off] = -np.inf
        return out

    def component_box_masses(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(B, K) mass of each box under each mixture term (weights not applied).

        P_k(box) = prod_j [Phi((hi_j - mu_kj)/s_kj) - Phi((lo_j - mu_kj)/s_kj)] over active
        j, times the indicator lo_j <= v_j <= hi_j over fixed j.
        """
        lo, hi = _check_boxes(lo, hi, self.n_dims)
        a = self._active
        fixed_ok = np.all((lo[:, ~a] <= self.fixed_values) & (self.fixed_values <= hi[:, ~a]), 1)
        mu, s = self.means[:, a], self.scales[:, a]
        out = np.zeros((lo.shape[0], self.n_components))
        step = max(1, _MASS_CHUNK_ELEMENTS // max(1, mu.size))
        for i in range(0, lo.shape[0], step):
            zl = (lo[i : i + step, None, a] - mu[None]) / s[None]
            zh = (hi[i : i + step, None, a] - mu[None]) / s[None]
            # Phi(zh) - Phi(zl), taken in the upper tail as Phi(-zl) - Phi(-zh) when zl > 0
            # so that a box far in the right tail does not lose its mass to cancellation.
            upper = zl > 0
            p = np.where(upper, ndtr(-zl) - ndtr(-zh), ndtr(zh) - ndtr(zl))
            out[i : i + step] = np.prod(np.clip(p, 0.0, 1.0), axis=2)
        out[~fixed_ok] = 0.0
        return out

    def box_mass(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(B,) OP probability mass of each box [lo_b, hi_b] (lo, hi (B, d))."""
        return self.component_box_masses(lo, hi) @ self.weights

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, d) draws from the OP."""
        return self.sample_with_components(n, rng)[0]

    def sample_with_components(
        self, n: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """(n, d) draws from the OP and (n,) the mixture term each came from (for a KDE: the
        mission whose kernel it was drawn from). Same draws as `sample` for the same rng."""
        k = rng.choice(self.n_components, size=n, p=self.weights)
        return self.means[k] + self.scales[k] * rng.standard_normal((n, self.n_dims)), k


def _check_boxes(lo: np.ndarray, hi: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.atleast_2d(np.asarray(lo, dtype=np.float64))
    hi = np.atleast_2d(np.asarray(hi, dtype=np.float64))
    if lo.shape != hi.shape or lo.shape[1] != d:
        raise ValueError(f"boxes: lo {lo.shape} and hi {hi.shape} must both be (B, {d})")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        raise ValueError("boxes: need lo <= hi with no NaN")
    return lo, hi


def find_fixed_dims(samples: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Components whose sample range is <= tol: (d,) bool."""
    return np.ptp(samples, axis=0) <= tol


def bandwidth_factor(rule: str | float, n: int, d: int) -> float:
    """Scott's n^(-1/(d+4)) or Silverman's (4/((d+2)n))^(1/(d+4)), or the given number."""
    if not isinstance(rule, str):
        return float(rule)
    if rule == "scott":
        return n ** (-1.0 / (d + 4))
    if rule == "silverman":
        return (4.0 / ((d + 2) * n)) ** (1.0 / (d + 4))
    raise ValueError(f"no closed-form bandwidth for rule {rule!r}")


def _loo_log_likelihood(x: np.ndarray, h: np.ndarray) -> float:
    """Leave-one-out log likelihood of a product-kernel KDE with widths h on x (n, d)."""
    n = x.shape[0]
    z = (x[:, None, :] - x[None, :, :]) / h
    log_k = (
        -0.5 * np.sum(z * z, axis=2) - np.sum(np.log(h)) - 0.5 * x.shape[1] * math.log(2 * math.pi)
    )
    np.fill_diagonal(log_k, -np.inf)
    return float(np.sum(logsumexp(log_k, axis=1) - math.log(n - 1)))


def _cv_factor(x: np.ndarray, sigma: np.ndarray, min_scale: float) -> float:
    """Bandwidth factor maximising the leave-one-out likelihood, searched around Scott's."""
    from scipy.optimize import minimize_scalar

    n, d = x.shape
    scott = bandwidth_factor("scott", n, d)

    def neg(log_c: float) -> float:
        return -_loo_log_likelihood(x, np.maximum(math.exp(log_c) * sigma, min_scale))

    # Bounded search: [Scott/20, 3*Scott]; repeated samples would otherwise drive c to 0.
    res = minimize_scalar(
        neg,
        bounds=(math.log(scott / 20), math.log(scott * 3)),
        method="bounded",
        options={"xatol": 1e-3},
    )
    return math.exp(float(res.x))


def fit_profile(
    samples: np.ndarray,
    settings: ProfileSettings = ProfileSettings(),
    fixed_dims: Sequence[bool] | np.ndarray | None = None,
) -> OperationalProfile:
    """Fit the OP to samples (n, d); fixed_dims (d,) bool overrides the detection."""
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"fit_profile: need at least 2 samples as an (n, d) array, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("fit_profile: samples contain non-finite values")
    n, d = x.shape
    fixed = (
        find_fixed_dims(x, settings.fixed_tol)
        if fixed_dims is None
        else np.asarray(fixed_dims, bool)
    )
    if fixed.shape != (d,):
        raise ValueError(f"fit_profile: fixed_dims must have shape ({d},)")
    active = ~fixed
    if not np.any(active):
        raise ValueError("fit_profile: every component is fixed; the OP is a single point")
    fixed_values = np.median(x[:, fixed], axis=0)
    if settings.method == "gmm":
        return _fit_gmm(x, active, fixed_values, settings)
    xa = x[:, active]
    sigma = np.maximum(np.std(xa, axis=0, ddof=1), settings.min_scale)
    if settings.bandwidth == "cv":
        c = _cv_factor(xa, sigma, settings.min_scale)
    else:
        c = bandwidth_factor(settings.bandwidth, n, xa.shape[1])
    scales = np.zeros((n, d))
    scales[:, active] = np.maximum(c * sigma, settings.min_scale)
    means = x.copy()
    means[:, fixed] = fixed_values
    label = settings.bandwidth if isinstance(settings.bandwidth, str) else "given"
    return OperationalProfile(
        np.full(n, 1.0 / n),
        means,
        scales,
        "kde",
        f"Gaussian product-kernel KDE, bandwidth factor {c:.4g} ({label})",
        n,
    )


def _fit_gmm(
    x: np.ndarray, active: np.ndarray, fixed_values: np.ndarray, settings: ProfileSettings
) -> OperationalProfile:
    from sklearn.mixture import GaussianMixture

    n, d = x.shape
    xa = x[:, active]
    centre, spread = xa.mean(axis=0), np.maximum(xa.std(axis=0), settings.min_scale)
    z = (xa - centre) / spread
    best, best_bic = None, math.inf
    if settings.gmm_components is not None:
        candidates = [settings.gmm_components]
    else:
        candidates = list(range(1, min(settings.gmm_max_components, max(1, n // 5)) + 1))
    for k in candidates:
        gmm = GaussianMixture(
            n_components=k, covariance_type="diag", random_state=settings.seed, reg_covar=1e-6
        ).fit(z)
        bic = gmm.bic(z)
        if bic < best_bic:
            best, best_bic = gmm, bic
    assert best is not None
    k = best.n_components
    means = np.tile(np.zeros(d), (k, 1))
    scales = np.zeros((k, d))
    means[:, active] = centre + spread * best.means_
    scales[:, active] = np.maximum(spread * np.sqrt(best.covariances_), settings.min_scale)
    means[:, ~active] = fixed_values
    weights = best.weights_ / best.weights_.sum()
    return OperationalProfile(
        weights, means, scales, "gmm", f"diagonal GMM, {k} components (BIC)", n
    )
