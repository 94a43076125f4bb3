"""Monte Carlo baseline: draw initial states from the same OP, simulate, count failures.

The estimate is k/n with a one-sided Clopper-Pearson (exact binomial) upper bound

    p_upper = Beta^{-1}(confidence; k + 1, n - k)     (p_upper = 1 when k = n),

the smallest p with P(Binomial(n, p) <= k) <= 1 - confidence. Running values after every
sample are kept for the plot against the number of samples.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shield.reliability.profile import OperationalProfile

__all__ = ["MonteCarloResult", "clopper_pearson_upper", "monte_carlo"]

FailureFunction = Callable[[np.ndarray], np.ndarray]


def clopper_pearson_upper(failures: np.ndarray | int, n: np.ndarray | int, confidence: float):
    """One-sided upper confidence bound on a binomial proportion (scalar or elementwise)."""
    from scipy.special import betaincinv

    k = np.asarray(failures, dtype=np.float64)
    m = np.asarray(n, dtype=np.float64)
    if np.any(k < 0) or np.any(k > m) or np.any(m < 1):
        raise ValueError("clopper_pearson_upper: need 0 <= failures <= n and n >= 1")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    # p_upper = Beta^{-1}(confidence; k + 1, n - k)
    upper = np.where(k < m, betaincinv(k + 1, np.maximum(m - k, 1e-300), confidence), 1.0)
    return float(upper) if upper.ndim == 0 else upper


@dataclass(frozen=True)
class MonteCarloResult:
    n_samples: int
    failures: int
    pfd: float
    pfd_upper: float
    confidence: float
    running_failures: np.ndarray
    states: np.ndarray | None = None  # (n, d) the initial states drawn, in order
    components: np.ndarray | None = None  # (n,) the OP mixture term of each draw
    failed: np.ndarray | None = None  # (n,) bool, the simulated outcome of each draw

    def running(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n (m,), pfd (m,), upper (m,)) after each sample."""
        n = np.arange(1, self.n_samples + 1)
        k = self.running_failures
        return n, k / n, clopper_pearson_upper(k, n, self.confidence)


def monte_carlo(
    profile: OperationalProfile,
    failure_fn: FailureFunction,
    n_samples: int,
    seed: int = 0,
    confidence: float = 0.95,
    batch_size: int = 1024,
) -> MonteCarloResult:
    """failure_fn(states (B, d)) -> (B,) bool: True when the mission from that state fails."""
    if n_samples < 1:
        raise ValueError(f"monte_carlo: n_samples must be >= 1, got {n_samples}")
    rng = np.random.default_rng(seed)
    failed = np.zeros(n_samples, bool)
    states = np.zeros((n_samples, profile.n_dims))
    components = np.zeros(n_samples, dtype=int)
    for s in range(0, n_samples, batch_size):
        x0, k0 = profile.sample_with_components(min(batch_size, n_samples - s), rng)
        out = np.asarray(failure_fn(x0), dtype=bool).reshape(-1)
        if out.shape[0] != x0.shape[0]:
            raise RuntimeError(f"failure_fn returned {out.shape[0]} values for {x0.shape[0]}")
        failed[s : s + x0.shape[0]] = out
        states[s : s + x0.shape[0]] = x0
        components[s : s + x0.shape[0]] = k0
    k = int(failed.sum())
    return MonteCarloResult(
        n_samples,
        k,
        k / n_samples,
        clopper_pearson_upper(k, n_samples, confidence),
        confidence,
        np.cumsum(failed),
        states,
        components,
        failed,
    )
