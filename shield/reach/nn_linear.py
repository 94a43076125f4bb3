"""Fast path of `nn_reach` when every model stays linear (Bernstein order 1, input degree <= 1).

With order-1 fits (the chord, the Bernstein polynomial of order 1) and linear input models,
every intermediate model is `c + sum_j g_j z_j + [-rad, rad]` with each z_j in [-1, 1] (the
domain variables t and the symbols eps alike): a zonotope. This module propagates such models
as plain arrays, G (rows, columns, neurons) - column 0 the constant, neurons last, so that a
layer's affine map is ONE matrix product (rows * columns, n_in) @ W^T - and rad (rows,
neurons), with a handful of fused numpy calls per layer instead of the generic Taylor-model
operations: the same mathematics as `nn_reach` (the three-case ReLU law, symbolic
remainders) and the same rounding rules (every bound from `shield.reach.rounding`):

- affine: G' = G W^T (+ b on column 0); rad' = |W| rad + (rounding of the matmul, Higham's
  gamma bound on |W| (|G| 1 + 2 rad) + |b|, as in `arithmetic.affine`).
- bound: c +- (sum_j |g_j| + rad), outward rounded.
- activation, optimized mode (eq. 6): ReLU neurons with lo >= 0 keep their model, hi <= 0
  become 0, and only the straddling ones (gathered) get the order-1 fit, with the EXACT chord
  error of ReLU, P(y) = lam y + mu, lam = b / (b - a), mu = -lam a, error
  [-(-a b / (b - a)), 0] plus 8 U (|a| + |b|) for the float lam, mu (a second improvement
  over POLAR: no sampling, and the one-sided error is half as wide as a symmetric one).
  tanh/sigmoid: `bernstein_fit` order 1 in y (tight sampled error).
- activation, POLAR mode (plain POLAR, the paper's baseline): EVERY neuron gets the order-1
  Bernstein fit with the paper's sampled error bound BernErr (m = `n_cells` samples, made
  rigorous with the true Lipschitz constant; shield.reach.bernstein_error), I = [-eps, eps].
- The composed model is lam G + mu with the error interval re-centred into c and its radius
  either a fresh symbol (symbolic mode; at most `max_new_symbols` per row, the largest
  errors, the others join rad) or added to rad. Fresh symbols are kept sparse (one owning
  neuron each) until the next affine map, which makes them the rows value * W[:, owner] and
  bounds their magnitudes by one small product (|W| m) instead of a pass over those rows.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from shield.reach import rounding
from shield.reach.bernstein import fit_unchecked
from shield.reach.rounding import ETA, U

#: Sampling steps m of the paper's error bound (POLAR mode, and tanh/sigmoid fits).
SAMPLING_CELLS = 32

if TYPE_CHECKING:
    from shield.reach.network import Layer

__all__ = [
    "LinearModels",
    "linear_affine",
    "linear_bound",
    "linear_activation",
    "symbol_slots",
    "densify",
    "SAMPLING_CELLS",
]


class LinearModels:
    """Zonotope models: G (R, C, N) with G[:, 0] the constant, rad (R, N) >= 0, and
    optionally a block of S fresh symbols (the errors of the last activation's fitted
    neurons), each owned by ONE neuron of its row: owner (R, S) int, value (R, S) >= 0, i.e.
    the rows C..C+S-1 of G would be zero but for G[r, C + k, owner[r, k]] = value[r, k].
    Kept sparse, the next affine map turns them into value * W[:, owner] (R S N products)
    instead of a matmul over S more columns (R S N^2 multiply-adds)."""

    __slots__ = ("G", "rad", "owner", "value", "abs_sum", "fresh_rows", "fresh_abs")

    def __init__(
        self,
        G: np.ndarray,
        rad: np.ndarray,
        owner: np.ndarray | None = None,
        value: np.ndarray | None = None,
        abs_sum: np.ndarray | None = None,
    ) -> None:
        self.G = G
        self.rad = rad
        self.owner = owner
        self.value = value
        # (R, N) or None: a floating-point sum of |G[r, :, n]| (fresh symbols excluded), when
        # already known (saves the affine map a pass over G)
        self.abs_sum = abs_sum
        # set by linear_affine: rows fresh_rows.. of G came from fresh symbols, and fresh_abs
        # (R, N) bounds the sum of their magnitudes (saves linear_bound a pass over them)
        self.fresh_rows: int | None = None
        self.fresh_abs: np.ndarray | None = None


#: Contiguous transposes of weight matrices, by id (the array kept to check identity).
_COLUMNS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _columns(weight: np.ndarray) -> np.ndarray:
    """W^T as a contiguous array (row j = column j of W), cached per weight array."""
    cached = _COLUMNS.get(id(weight))
    if cached is not None and cached[0] is weight:
        return cached[1]
    if len(_COLUMNS) > 64:
        _COLUMNS.clear()
    columns = np.ascontiguousarray(weight.T)
    columns.setflags(write=False)
    _COLUMNS[id(weight)] = (weight, columns)
    return columns


def _fresh_magnitude(models: LinearModels) -> np.ndarray:
    """(R, N): sum of |value| of the fresh symbols each neuron owns."""
    R, N = models.rad.shape
    flat = (np.arange(R)[:, None] * N + models.owner).reshape(-1)
    return np.bincount(flat, models.value.reshape(-1), minlength=R * N).reshape(R, N)


def densify(models: LinearModels) -> LinearModels:
    """The same models with the fresh symbols as ordinary rows of G (R, C + S, N)."""
    if models.owner is None:
        return models
    R, C, N = models.G.shape
    S = models.owner.shape[1]
    G = np.zeros((R, C + S, N))
    G[:, :C] = models.G
    rows = np.repeat(np.arange(R), S)
    G[rows, C + np.tile(np.arange(S), R), models.owner.reshape(-1)] = models.value.reshape(-1)
    return LinearModels(G, models.rad)


def linear_affine(layer: Layer, models: LinearModels) -> LinearModels:
    """W @ models + b for the whole batch: one matmul (see the module docstring)."""
    weight, bias, abs_weight = layer.weight, layer.bias, layer.abs_weight
    R, C, n_in = models.G.shape
    n_out = weight.shape[0]
    # |W| (sum_j |g_j| + 2 rad) + |b|: the magnitude of every dot product's terms; the
    # spread |W| rad is a dot product of n_in terms of that magnitude or less, so one
    # error bound with n_in + 2 terms covers both
    abs_sum = models.abs_sum if models.abs_sum is not None else np.abs(models.G).sum(axis=1)
    magnitude = abs_sum + 2.0 * models.rad
    if models.owner is None:
        G = (models.G.reshape(R * C, n_in) @ weight.T).reshape(R, C, n_out)
        n_columns = C
    else:
        # the fresh symbols: row k is value * W[:, owner], one rounded product per entry
        # (within the gamma bound below: their magnitudes join `magnitude`)
        S = models.owner.shape[1]
        n_columns = C + S
        G = np.empty((R, n_columns, n_out))
        G[:, :C] = (models.G.reshape(R * C, n_in) @ weight.T).reshape(R, C, n_out)
        np.multiply(_columns(weight)[models.owner], models.value[..., None], out=G[:, C:])
        fresh = _fresh_magnitude(models)
        magnitude += fresh
        # sum_k |fl(W[n, o_k] v_k)| <= (1 + U) (|W| m)[n] (+ underflow), m = the owned values
        fresh_abs = rounding.inflate_nonneg(fresh @ abs_weight.T, n_in + 2, n_in + 2 + S)
    G[:, 0] += bias
    spread = models.rad @ abs_weight.T
    error = rounding.accumulated_error(
        magnitude @ abs_weight.T + np.abs(bias) + spread, n_in + 2, n_columns + 3
    )
    out = LinearModels(G, rounding.add_up(spread, error))
    if models.owner is not None:
        out.fresh_rows, out.fresh_abs = C, fresh_abs
    return out


def linear_bound(models: LinearModels) -> tuple[np.ndarray, np.ndarray, bool]:
    """Sound (lo, hi, all_finite), lo/hi (R, N): c -+ (sum |g_j| + rad).

    Non-finite bounds become (-inf, inf); all_finite tells whether there were none.
    """
    G = models.G
    centre = G[:, 0]
    n_columns = G.shape[1]
    if models.fresh_abs is not None:
        spread = np.abs(G[:, 1 : models.fresh_rows]).sum(axis=1) + models.fresh_abs
    else:
        spread = np.abs(G[:, 1:]).sum(axis=1)
    if models.owner is not None:
        spread = spread + _fresh_magnitude(models)
        n_columns += models.owner.shape[1]
    # sum |g_j| + rad: spread sums at most n_columns terms (|g_j| exact, fresh_abs an upper
    # bound), plus one addition: n_columns + 1 roundings on any path
    width = rounding.inflate_nonneg(spread + models.rad, n_columns + 1)
    lo = rounding.down(centre - width)
    hi = rounding.up(centre + width)
    if models.owner is None:
        models.abs_sum = spread + np.abs(centre)
    bad = ~np.isfinite(hi - lo)
    if bad.any():
        lo = np.where(bad, -np.inf, lo)
        hi = np.where(bad, np.inf, hi)
        return lo, hi, False
    return lo, hi, True


def _order_one_fits(
    name: str,
    a: np.ndarray,
    b: np.ndarray,
    straddling: bool,
    sampled: bool = False,
    n_cells: int = SAMPLING_CELLS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lam, mu, err_lo, err_hi) with act(y) - (lam y + mu) in [err_lo, err_hi] on [a, b].

    straddling: every interval has a < 0 < b (ReLU in optimized mode): a shorter formula.
    sampled: the paper's sampled error bound (plain POLAR), for every activation.
    """
    if sampled or name != "relu":
        fit = fit_unchecked(name, a, b, 1, "y", n_cells, "sampled" if sampled else "tight")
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


def symbol_slots(
    index: np.ndarray, score: np.ndarray, n_rows: int, n_models: int, cap: int | None
) -> tuple[np.ndarray, np.ndarray, int]:
    """Which fitted models get a new symbol, and its column: (chosen (K,) bool, rank (K,), S).

    index: flat positions (sorted) of the K fitted models in a (n_rows, n_models) batch;
    score: (K,) the size of each one's error (the symbol's coefficient). In each row the
    models get consecutive new columns 0..S-1 in order; with `cap`, only the `cap` largest
    scores of a row get one (the others keep their error as an interval: sound either way).
    """
    if n_rows == 1 and (cap is None or index.size <= cap):
        return np.ones(index.size, dtype=bool), np.arange(index.size), int(index.size)
    rows = index // n_models
    counts = np.bincount(rows, minlength=n_rows)
    if cap is None or counts.max(initial=0) <= cap:
        rank = np.arange(index.size) - (np.cumsum(counts) - counts)[rows]
        return np.ones(index.size, dtype=bool), rank, int(counts.max(initial=0))
    table = np.full((n_rows, n_models), -1.0)
    table.reshape(-1)[index] = score
    # the cap-th largest score of each row: models scoring above it, then ties, up to cap
    order = np.argsort(-table, axis=1, kind="stable")[:, :cap]
    chosen_table = np.zeros((n_rows, n_models), dtype=bool)
    np.put_along_axis(chosen_table, order, True, axis=1)
    chosen = chosen_table.reshape(-1)[index]
    chosen_counts = np.bincount(rows[chosen], minlength=n_rows)
    rank = np.zeros(index.size, dtype=np.int64)
    rank[chosen] = (
        np.arange(int(chosen.sum())) - (np.cumsum(chosen_counts) - chosen_counts)[rows[chosen]]
    )
    return chosen, rank, int(chosen_counts.max(initial=0))


def linear_activation(
    name: str,
    pre: LinearModels,
    lo: np.ndarray,
    hi: np.ndarray,
    optimized: bool,
    symbolic: bool,
    all_finite: bool = False,
    max_new_symbols: int | None = None,
    n_cells: int = SAMPLING_CELLS,
) -> LinearModels:
    """act(pre) with order-1 fits; `optimized` applies the three-case ReLU law.

    lo, hi: bounds of pre (R, N) from `linear_bound` (non-finite ones are -inf/inf).
    `pre` is consumed (its G is rewritten in place).
    optimized False: plain POLAR, every neuron a chord with the paper's sampled error.
    max_new_symbols: with `symbolic`, at most this many new symbols per row (the largest
    errors); None: one per fitted neuron. n_cells: sampling steps m of the sampled bounds.
    """
    if name == "affine":
        return pre
    if pre.owner is not None:
        pre = densify(pre)
    R, C, N = pre.G.shape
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
    rad_flat = (pre.rad * keep if keep is not None else np.zeros_like(pre.rad)).reshape(R * N)
    abs_sum = pre.abs_sum * keep if keep is not None and pre.abs_sum is not None else None
    # every neuron fitted (POLAR mode, tanh/sigmoid layers): whole arrays instead of gathers
    dense = index.size == R * N
    owner = value = None
    G = pre.G  # consumed: rewritten in place
    if index.size:
        a, b = lo.reshape(-1)[index], hi.reshape(-1)[index]
        lam, mu, err_lo, err_hi = _order_one_fits(
            name, a, b, keep is not None, sampled=not optimized, n_cells=n_cells
        )
        # re-centre the fit error: e = mid + [-half, half]
        mid = 0.5 * (err_lo + err_hi)
        half = np.maximum(rounding.up(err_hi - mid), rounding.up(mid - err_lo))
        shift = mu + mid
        rows, cols = np.divmod(index, N)
        if dense:
            np.multiply(G, lam.reshape(R, 1, N), out=G)
            G[:, 0] += shift.reshape(R, N)
            sub_abs = np.abs(G).sum(axis=1).reshape(-1)
            constant = G[:, 0].reshape(-1)
        else:
            # the fitted neurons' models (K, C), gathered before the others are masked
            sub = G[rows, :, cols] * lam[:, None]
            sub[:, 0] += shift
            sub_abs = np.abs(sub).sum(axis=-1)
            constant = sub[:, 0]
        # each coefficient one rounded product; the constant two more roundings (the shift's
        # sum and the addition), bounded by U (|shift| + |c0'|) each
        op_error = rounding.single_op_error(sub_abs + np.abs(constant) + np.abs(shift), C + 3)
        carried = rounding.mul_up(np.abs(lam), pre.rad.reshape(R * N)[index])
        error = rounding.add_up(half, op_error)
        if not dense:
            _mask(G, keep)
            G[rows, :, cols] = sub
        if abs_sum is not None or dense:
            abs_sum = np.zeros(R * N) if abs_sum is None else abs_sum.reshape(-1)
            abs_sum[index] = sub_abs
            abs_sum = abs_sum.reshape(R, N)
        # new symbols: the chosen fitted models of a row get consecutive fresh symbols
        n_new = 0
        if symbolic:
            chosen, rank, n_new = symbol_slots(index, error, R, N, max_new_symbols)
        if n_new:
            rad_flat[index] = np.where(chosen, carried, rounding.add_up(carried, error))
            owner = np.zeros((R, n_new), dtype=np.intp)
            value = np.zeros((R, n_new))
            owner[rows[chosen], rank[chosen]] = cols[chosen]
            value[rows[chosen], rank[chosen]] = error[chosen]
        else:
            rad_flat[index] = rounding.add_up(carried, error)
    else:
        _mask(G, keep)
    if broken.size:
        _unbounded(name, G, rad_flat, broken)
        abs_sum = None
    return LinearModels(G, rad_flat.reshape(R, N), owner, value, abs_sum)


def _mask(G: np.ndarray, keep: np.ndarray | None) -> None:
    """Zero (in place) the models of the neurons not kept (all of them when keep is None);
    the fitted and unbounded ones are written afterwards."""
    if keep is None:
        G[...] = 0.0
    else:
        np.multiply(G, keep[:, None, :], out=G)


def _unbounded(name: str, G: np.ndarray, rad: np.ndarray, index: np.ndarray) -> None:
    """Neurons without a finite input bound: the activation's range (ReLU: infinite).

    G (R, C, N) and rad (R * N,) in place; index: flat positions r * N + n.
    """
    rows, cols = np.divmod(index, G.shape[2])
    G[rows, :, cols] = 0.0
    if name == "tanh":
        rad[index] = 1.0
    elif name == "sigmoid":
        G[rows, 0, cols] = 0.5
        rad[index] = 0.5
    else:
        rad[index] = np.inf
