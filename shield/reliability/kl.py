"""Convergence of the OP as missions are added: KL divergence between successive fits.

As in the paper (Case 3), the OP is refitted on the first 50, 100, 150, ... missions and the
KL divergence between the fits at successive 50-sample steps is reported; it should approach
zero. For mixtures the KL divergence has no closed form, so it is estimated by Monte Carlo
with draws from the newer fit p (fixed seed, so the curve is reproducible):

    KL(p || q) = E_p[log p(X) - log q(X)] ~ (1/N) sum_i (log p(x_i) - log q(x_i)),  x_i ~ p

with its standard error. The fixed components (see profile.py) are taken from the whole
sample set, so every fit shares them and the divergence is over the active components.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shield.reliability.profile import (
    OperationalProfile,
    ProfileSettings,
    find_fixed_dims,
    fit_profile,
)

__all__ = ["KLPoint", "kl_convergence", "kl_divergence"]


@dataclass(frozen=True)
class KLPoint:
    """KL(fit on the first n_samples || fit on the first n_samples - step), in nats."""

    n_samples: int
    kl: float
    stderr: float


def kl_divergence(
    p: OperationalProfile, q: OperationalProfile, n_draws: int = 4000, seed: int = 0
) -> tuple[float, float]:
    """Monte Carlo KL(p || q) in nats and its standard error (inf where q misses p's mass)."""
    rng = np.random.default_rng(seed)
    x = p.sample(n_draws, rng)
    diff = p.logpdf(x) - q.logpdf(x)
    if not np.all(np.isfinite(diff)):
        return math.inf, math.inf
    return float(diff.mean()), float(diff.std(ddof=1) / math.sqrt(n_draws))


def kl_convergence(
    samples: np.ndarray,
    settings: ProfileSettings | None = None,
    step: int = 50,
    n_draws: int = 4000,
    seed: int = 0,
) -> list[KLPoint]:
    """KL between the OP fitted on the first k*step and on the first (k-1)*step samples.

    samples (n, d) in mission order; returns one point per k = 2 .. n // step.
    """
    settings = settings or ProfileSettings()
    x = np.asarray(samples, dtype=np.float64)
    if step < 2:
        raise ValueError("kl_convergence: step must be >= 2")
    fixed = find_fixed_dims(x, settings.fixed_tol)
    points: list[KLPoint] = []
    previous: OperationalProfile | None = None
    for n in range(step, x.shape[0] + 1, step):
        current = fit_profile(x[:n], settings, fixed_dims=fixed)
        if previous is not None:
            kl, se = kl_divergence(current, previous, n_draws, seed + n)
            points.append(KLPoint(n, kl, se))
        previous = current
    return points
