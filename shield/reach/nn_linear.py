"""Fast path of `nn_reach` when every model stays linear (Bernstein order 1, input degree <= 1).

With order-1 fits (the chord, the Bernstein polynomial of order 1) and linear input models,
every intermediate model is `c + sum_j g_j z_j + [-rad, rad]` with each z_j in [-1, 1] (the
domain variables t and the symbols eps alike): a zonotope. This module propagates such models
as plain arrays, G (rows, neurons, columns) and rad (rows, neurons), with a handful of fused
numpy calls per layer instead of the generic Taylor-model operations - the same mathematics
as `nn_reach` (one matmul per layer, the three-case ReLU law, symbolic remainders) and the
same rounding rules (every bound from `shield.reach.rounding`):

- affine: G' = W G (+ b on column 0); rad' = |W| rad + (rounding of the matmul, Higham's
  gamma bound on |W| (|G| 1 + 2 rad) + |b|, as in `arithmetic.affine`).
- bound: c +- (sum_j |g_j| + rad), outward rounded.
- fit of order 1 on [a, b]: P(y) = lam y + mu with lam = (f(b) - f(a)) / (b - a),
  mu = f(a) - lam a (ReLU: exact chord, error [-(-a b / (b - a)), 0] when a < 0 < b, else 0,
  plus 8 U (|a| + |b|) for the float lam, mu; tanh/sigmoid: `bernstein_fit` order 1 in y).
  The composed model is lam G + mu with the error interval re-centred into c and its radius
  either a new symbol (symbolic mode) or added to rad.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.bernstein import fit_unchecked
from shield.reach.rounding import ETA, U

if TYPE_CHECKING:
    from shield.reach.network import Layer

__all__ = ["LinearModels", "linear_affine", "linear_bound", "linear_activation"]


class LinearModels:
    """Zonotope models: G (R, N, C) with column 0 the constant, rad (R, N) >= 0."""

    __slots__ = ("G", "rad")

    def __init__(self, G: np.ndarray, rad: np.ndarray) -> None:
        self.G = G
        self.rad = rad


def linear_affine(layer: Layer, models: LinearModels) -> LinearModels:
    """W @ models + b for the whole batch: one matmul (see the module docstring)."""
    weight, bias, abs_weight = layer.weight, layer.bias, layer.abs_weight
    G = np.matmul(weight, models.G)
    G[..., 0] += bias
    n_in = weight.shape[1]
    # |W| (sum_j |g_j| + 2 rad) + |b|: the magnitude of every dot product's terms; the
    # spread |W| rad is a dot product of n_in terms of that magnitude or less, so one
    # error bound with n_in + 2 terms covers both
    magnitude = np.abs(models.G).sum(axis=-1) + 2.0 * models.rad
    spread = models.rad @ abs_weight.T
    error = rounding.accumulated_error(
        magnitude @ abs_weight.T + np.abs(bias) + spread, n_in + 2, G.shape[-1] + 3
    )
    return LinearModels(G, rounding.add_up(spread, error))


def linear_bound(models: LinearModels) -> tuple[np.ndarray, np.ndarray, bool]:
    """Sound (lo, hi, all_finite), lo/hi (R, N): c -+ (sum |g_j| + rad).

    Non-finite bounds become (-inf, inf); all_finite tells whether there were none.
    """
    G = models.G
    centre = G[..., 0]
    spread = np.abs(G[..., 1:]).sum(axis=-1)
    width = rounding.sum_up(
        spread,
        models.rad,
        rounding.accumulated_error(spread + np.abs(centre), G.shape[-1], 1),
    )
    lo = rounding.down(centre - width)
    hi = rounding.up(centre + width)
    bad = ~np.isfinite(hi - lo)
    if bad.any():
        lo = np.where(bad, -np.inf, lo)
        hi = np.where(bad, np.inf, hi)
        return lo, hi, False
    return lo, hi, True


def _order_one_fits(
    name: str, a: np.ndarray, b: np.ndarray, straddling: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lam, mu, err_lo, err_hi) with act(y) - (lam y + mu) in [err_lo, err_hi] on [a, b].

    straddling: every interval has a < 0 < b (ReLU in optimized mode): a shorter formula.
    """
    if name != "relu":
        fit = fit_unchecked(name, a, b, 1, "y")
        return fit.coeffs[:, 1], fit.coeffs[:, 0], fit.err_lo, fit.err_hi
    if straddling:
        # chord lam (y - a), lam = b / (b - a); relu - chord in [-(-lam a), 0]; float lam, mu
        # are within 8 U (|a| + |b|) = 8 U (b - a) of the chord (see the module docstring)
        span = b - a
        lam = b / span
        mu = -lam * a
        slop = rounding.up(8.0 * U * span + 4.0 * ETA)
        return lam, mu, -rounding.add_up(rounding.up(mu * (1.0 + 4.0 * U)), slop), slop
    relu_a = np.maximum(a, 0.0)
    relu_b = np.maximum(b, 0.0)
    span = b - a
    degenerate = span <= 0.0
    # lam = (relu(b) - relu(a)) / (b - a); a point interval: the slope of relu there
    lam = np.where(
        degenerate, (a > 0.0).astype(np.float64), (relu_b - relu_a) / np.where(degenerate, 1, span)
    )
    mu = relu_a - lam * a
    # chord - relu is largest at 0: mu = -a b / (b - a) when a < 0 < b (exact chord), else 0
    straddling = (a < 0.0) & (b > 0.0)
    kink = np.where(straddling, rounding.up(mu * (1.0 + 4.0 * U)), 0.0)
    # float lam, mu vs the exact chord: |dlam| |y| + |dmu| <= 8 U (|a| + |b|) (see docstring)
    slop = rounding.up(8.0 * U * (np.abs(a) + np.abs(b)) + 4.0 * ETA)
    return lam, mu, -rounding.add_up(kink, slop), slop


def linear_activation(
    name: str,
    pre: LinearModels,
    lo: np.ndarray,
    hi: np.ndarray,
    optimized: bool,
    symbolic: bool,
    all_finite: bool = False,
) -> LinearModels:
    """act(pre) with order-1 fits; `optimized` applies the three-case ReLU law.

    lo, hi: bounds of pre (R, N) from `linear_bound` (non-finite ones are -inf/inf).
    """
    if name == "affine":
        return pre
    R, N, C = pre.G.shape
    if name == "relu" and optimized:
        # lo >= 0: active (kept); hi <= 0: inactive (zero); else fitted (inf bounds too)
        keep = lo >= 0.0
        fitted = ~(keep | (hi <= 0.0))
        if not all_finite:
            keep &= np.isfinite(hi)
            fitted = ~(keep | ((hi <= 0.0) & np.isfinite(lo)))
    else:
        keep = None
        fitted = np.ones(lo.shape, dtype=bool)
    if all_finite:
        index = np.flatnonzero(fitted)
        broken = index[:0]
    else:
        finite = np.isfinite(lo) & np.isfinite(hi)
        index = np.flatnonzero(fitted & finite)
        broken = np.flatnonzero(fitted & ~finite)
    # new symbols: the fitted models of a row get consecutive new columns after the C old ones
    n_new = 0
    if symbolic and index.size:
        rows = index // N
        counts = np.bincount(rows, minlength=R)
        rank = np.arange(index.size) - (np.cumsum(counts) - counts)[rows]
        n_new = int(counts.max())
    G = np.zeros((R, N, C + n_new))
    if keep is not None:
        np.multiply(pre.G, keep[..., None], out=G[..., :C])
        rad = pre.rad * keep
    else:
        rad = np.zeros_like(pre.rad)
    G_flat = G.reshape(R * N, C + n_new)
    rad_flat = rad.reshape(R * N)
    if index.size:
        a, b = lo.reshape(-1)[index], hi.reshape(-1)[index]
        lam, mu, err_lo, err_hi = _order_one_fits(name, a, b, keep is not None)
        sub = pre.G.reshape(R * N, C)[index] * lam[:, None]
        # re-centre the fit error: e = mid + [-half, half]
        mid = 0.5 * (err_lo + err_hi)
        half = np.maximum(rounding.up(err_hi - mid), rounding.up(mid - err_lo))
        shift = mu + mid
        sub[:, 0] += shift
        # each coefficient one rounded product; the constant two more roundings (the shift's
        # sum and the addition), bounded by U (|shift| + |c0'|) each
        op_error = rounding.single_op_error(
            np.abs(sub).sum(axis=-1) + np.abs(sub[:, 0]) + np.abs(shift), C + 3
        )
        carried = rounding.mul_up(np.abs(lam), pre.rad.reshape(R * N)[index])
        G_flat[index, :C] = sub
        if symbolic:
            rad_flat[index] = carried
            G_flat[index, C + rank] = rounding.add_up(half, op_error)
        else:
            rad_flat[index] = rounding.sum_up(carried, half, op_error)
    if broken.size:
        _unbounded(name, G_flat, rad_flat, broken)
    return LinearModels(G, rad)


def _unbounded(name: str, G: np.ndarray, rad: np.ndarray, index: np.ndarray) -> None:
    """Neurons without a finite input bound: the activation's range (ReLU: infinite)."""
    G[index] = 0.0
    if name == "tanh":
        rad[index] = 1.0
    elif name == "sigmoid":
        G[index, 0] = 0.5
        rad[index] = 0.5
    else:
        rad[index] = np.inf
