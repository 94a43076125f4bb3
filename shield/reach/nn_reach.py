"""Propagate Taylor models through a `Network` (the paper's Section III-A and eq. 6).

A layer is ONE `affine(W, tm, b)` call for the whole layer and the whole batch of boxes,
then the activation, vectorised over every neuron of every box:

- mode "polar": PLAIN POLAR, the paper's baseline (what it compares eq. 6 against): EVERY
  neuron - ReLU, tanh, sigmoid; stable or not - gets the Bernstein fit p_sigma of order d
  and the paper's sampled error bound (eq. BernErr: the largest |p_sigma - sigma| at
  `sampling_steps` m = 32 cell centres plus a Lipschitz step), I_sigma = [-eps, eps]. As
  issue 2 requires, the step uses the TRUE Lipschitz constant of sigma - p_sigma (a rigorous
  upper bound, shield.reach.bernstein_error) instead of the paper's (b - a)/m. No shortcut of
  the optimized mode is used here: no exact chord error, no constant-interval fallback, and
  every fitted neuron's remainder becomes a symbol (no cap), as POLAR's symbolic remainder.
  (POLAR_Tool's code itself skips the sampling for stable ReLU intervals; the paper describes
  POLAR as sampling every neuron and attributes eq. 6's speed-up to removing exactly that,
  so the baseline follows the paper.)
- mode "optimized" (the paper's three-case ReLU law, eq. 6), per neuron and box, with
  [lo, hi] a sound bound of the pre-activation model:
    hi <= 0  (stably inactive): exactly 0 (coefficients, symbols and remainder zero);
    lo >= 0  (stably active):   the pre-activation model unchanged;
    otherwise (straddling):     p_sigma(TM) + Int(r_k) + I_sigma: a Bernstein fit of order d on
                                [lo, hi] (shield.reach.bernstein) composed with the model, and
                                the fit's error added to the remainder.
  So stable neurons skip the fit AND its sampling (the paper's speed argument). Only the
  straddling neurons are fitted (gathered, fitted and composed together, scattered back).
  A second improvement, bounds no wider: their error is the EXACT one of the ReLU fit
  (convexity, [-(B_d relu)(kink), 0]; order 1: the chord's [-(-a b / (b - a)), 0]) instead
  of the sampled symmetric [-eps, eps], without sampling. tanh / sigmoid neurons always get a
  Bernstein fit, with the tighter Taylor-bounded sampled error (or, where narrower, the
  constant interval [act(lo), act(hi)]). New symbols per box and layer are capped at
  OPTIMIZED_MAX_NEW_SYMBOLS (the largest errors; the others stay intervals, soundly).

Orders d >= 2 compose the Bernstein polynomial in the normalised variable t = (y - c) * s,
which keeps its coefficients well conditioned (the normalisation is Taylor-model arithmetic);
order 1 (a line) is composed in powers of y. With `symbolic` (default), each fitted neuron's
error interval becomes a new symbol (POLAR-Express's symbolic remainder). Order 1 with
inputs of degree <= 1 keeps every model linear and runs the fused fast path
`shield.reach.nn_linear` (same rules, fewer numpy calls); `network_output_bounds` in optimized
mode at order 1 runs the still more fused `shield.reach.nn_linear_fast` (same bounds up to
rounding terms; what one box pays for is numpy calls), falling back to `nn_linear` where that
path does not decide (invalid box, non-finite bound, symbol cap exceeded); `propagate_network`
there (the runtime shield's per-step call) runs `shield.reach.nn_linear_propagate`, the same
fused layer steps on the models (same output layout and symbols, equal up to rounding terms),
with the same fallback.
Non-finite pre-activation bounds (overflow) give non-finite remainders, so that every later
bound is non-finite and a caller's `is_finite` check turns the result into "unknown".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shield.reach import nn_linear, nn_linear_fast, nn_linear_paths, nn_linear_propagate, rounding
from shield.reach.arithmetic import add_constant, affine, relayout, scale
from shield.reach.bernstein import MAX_ORDER, fit_unchecked
from shield.reach.bounds import bound
from shield.reach.compose import compose_univariate
from shield.reach.interval_propagation import (
    check_box,
    interval_activation,
    interval_output_map,
)
from shield.reach.network import Network
from shield.reach.taylor_model import TaylorModel

__all__ = [
    "NetworkReachSettings",
    "propagate_network",
    "network_output_bounds",
    "MODES",
]

MODES = ("optimized", "polar")

#: Optimized mode: new symbols per box per layer (the fitted neurons with the largest errors;
#: the others keep an interval remainder). A guard for very wide layers only: layers of up to
#: 128 neurons are never capped, so the 2x64 and 2x256 actors' bounds are those without a cap.
#: (What makes 2x256 x 1,000 boxes fast is that fresh symbols stay sparse until the next
#: affine map, nn_linear; 2x256, 1,000 boxes, CPU time, best of 4 on the shared machine: no
#: cap 0.20 s, cap 64 0.20 s, cap 32 0.17 s but up to 1.8x wider bounds.)
OPTIMIZED_MAX_NEW_SYMBOLS = 128


@dataclass(frozen=True)
class NetworkReachSettings:
    """Settings of Taylor-model propagation through a network.

    taylor_order: order of the Taylor models built from boxes (`network_output_bounds`);
        `propagate_network` keeps the order of the model it is given.
    bernstein_order: order d of the activation fits (1..16). Order 1 (the chord) keeps every
        model of a box linear and takes the fast path (`nn_linear`); on the 2x64 ReLU actor it
        was also the tightest (benchmarks/results/nn_bounds.md), since higher orders lose
        their extra terms to truncation.
    mode: "optimized" (three-case ReLU law) or "polar" (plain POLAR: every neuron a fit with
        the paper's sampled error; see the module docstring).
    symbolic: carry each fitted neuron's remainder as a new symbol (POLAR-Express's
        symbolic remainder) instead of an interval, so later layers keep its sign.
    smooth_fit: "bernstein", or "taylor": in optimized mode on the generic path (order >= 2 or
        nonlinear inputs), tanh/sigmoid neurons get the Taylor expansion at the centre
        (shield.reach.elementary) instead of a Bernstein fit. Measured: Bernstein gives the
        narrower output bounds (benchmarks/results/nn_bounds.md), hence the default.
    max_new_symbols: new symbols per box and layer (the largest errors), an int, None (no
        cap) or "auto": OPTIMIZED_MAX_NEW_SYMBOLS in optimized mode, None in polar mode.
    sampling_steps: m of the sampled error bounds (polar mode's BernErr; tanh/sigmoid cells).
    """

    taylor_order: int = 2
    bernstein_order: int = 1
    mode: str = "optimized"
    symbolic: bool = True
    smooth_fit: str = "bernstein"
    max_new_symbols: int | None | str = "auto"
    sampling_steps: int = 32

    @property
    def symbol_cap(self) -> int | None:
        """New symbols per box and layer: `max_new_symbols`, or for "auto" the mode's own
        (optimized: OPTIMIZED_MAX_NEW_SYMBOLS; polar: None, one per neuron, as POLAR)."""
        if self.max_new_symbols == "auto":
            return OPTIMIZED_MAX_NEW_SYMBOLS if self.mode == "optimized" else None
        return self.max_new_symbols  # type: ignore[return-value]

    def __post_init__(self) -> None:
        if not 1 <= int(self.taylor_order) <= 10:
            raise ValueError(f"taylor_order {self.taylor_order} outside 1..10")
        if not 1 <= int(self.bernstein_order) <= MAX_ORDER:
            raise ValueError(f"bernstein_order {self.bernstein_order} outside 1..{MAX_ORDER}")
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {MODES}")
        if self.smooth_fit not in ("bernstein", "taylor"):
            raise ValueError(f"smooth_fit {self.smooth_fit!r} is not 'bernstein' or 'taylor'")
        cap = self.max_new_symbols
        if cap not in (None, "auto") and not (isinstance(cap, int) and 1 <= cap <= 4096):
            raise ValueError(f"max_new_symbols {cap!r} is not 1..4096, None or 'auto'")
        if not 1 <= int(self.sampling_steps) <= 4096:
            raise ValueError(f"sampling_steps {self.sampling_steps} outside 1..4096")


def propagate_network(
    network: Network, input_tm: TaylorModel, settings: NetworkReachSettings
) -> TaylorModel:
    """Models of the network's outputs `u = scale (NN(x) - offset)` for x in `input_tm`.

    input_tm: batch shape (*batch, n_inputs); returns batch shape (*batch, n_outputs).
    """
    if input_tm.ndim < 1 or input_tm.shape[-1] != network.n_inputs:
        raise ValueError(
            f"input models have batch shape {input_tm.shape}, the network takes "
            f"{network.n_inputs} inputs"
        )
    linear = settings.bernstein_order == 1 and input_tm.degree <= 1
    # the fused path (what the runtime shield calls per step); None: it does not decide
    tm = _fused_propagate(network, input_tm, settings) if linear else None
    if tm is None and linear:
        tm = nn_linear_paths.propagate_linear(network, input_tm, settings)
    elif tm is None:
        tm = input_tm
        for layer in network.layers:
            tm = affine(layer.weight, tm, layer.bias)
            tm = activation_model(layer.activation, tm, settings)
    if network.has_output_map:
        # u = scale * (NN(x) - offset)
        tm = scale(add_constant(tm, -network.output_offset), network.output_scale)
    return tm


def _fused_propagate(
    network: Network, input_tm: TaylorModel, settings: NetworkReachSettings
) -> TaylorModel | None:
    """`nn_linear_propagate.fast_propagate` (optimized mode, order 1, degree <= 1) as a
    model, or None where the general order-1 path must decide."""
    if settings.mode != "optimized":
        return None
    fast = nn_linear_propagate.fast_propagate(
        network,
        input_tm.data,
        input_tm.rem_lo,
        input_tm.rem_hi,
        settings.symbolic,
        settings.symbol_cap,
        settings.sampling_steps,
    )
    if fast is None:
        return None
    data, rad = fast
    return TaylorModel._unsafe(data, input_tm.n_coeffs, -rad, rad, input_tm.basis, input_tm.degree)


def network_output_bounds(
    network: Network, lo: np.ndarray, hi: np.ndarray, settings: NetworkReachSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Sound bounds of the network's outputs over boxes [lo, hi] (*batch, n_inputs).

    Taylor models through every layer but the last activation; the last (monotone) activation
    and the output map are applied to the bound of the last pre-activation, which is tighter
    than a polynomial fit. Returns (lower, upper), each (*batch, n_outputs); non-finite
    entries mean "no bound" (see `shield.reach.bounds.is_finite`).
    """
    if settings.bernstein_order == 1 and settings.mode == "optimized":
        # the fused path (one box and small batches pay for numpy calls); None: it does not
        # decide (invalid box, non-finite bound, symbol cap), the general path does
        fast = nn_linear_fast.fast_output_bounds(
            network, lo, hi, settings.symbolic, settings.symbol_cap, settings.sampling_steps
        )
        if fast is not None:
            return fast
    lo, hi = check_box(lo, hi, network.n_inputs)
    if settings.bernstein_order == 1:
        return nn_linear_paths.bounds_linear(network, lo, hi, settings)
    tm = TaylorModel.from_box(lo, hi, settings.taylor_order)
    layers = network.layers
    for layer in layers[:-1]:
        tm = affine(layer.weight, tm, layer.bias)
        tm = activation_model(layer.activation, tm, settings)
    last = layers[-1]
    out_lo, out_hi = bound(affine(last.weight, tm, last.bias))
    out_lo, out_hi = interval_activation(last.activation, out_lo, out_hi)
    return interval_output_map(network, out_lo, out_hi)


def activation_model(name: str, pre: TaylorModel, settings: NetworkReachSettings) -> TaylorModel:
    """Models of act(pre) for every model of `pre` (batch shape kept)."""
    if name == "affine":
        return pre
    lo, hi = bound(pre)
    finite = np.isfinite(lo) & np.isfinite(hi)
    if name == "relu" and settings.mode == "optimized":
        active = (lo >= 0.0) & finite
        inactive = (hi <= 0.0) & finite
        fitted = ~(active | inactive)
    else:
        active = np.zeros(lo.shape, dtype=bool)
        fitted = np.ones(lo.shape, dtype=bool)
    return _piecewise(name, pre, lo, hi, finite, active, fitted, settings)


def _piecewise(
    name: str,
    pre: TaylorModel,
    lo: np.ndarray,
    hi: np.ndarray,
    finite: np.ndarray,
    active: np.ndarray,
    fitted: np.ndarray,
    settings: NetworkReachSettings,
) -> TaylorModel:
    """Assemble act(pre): `active` models kept, `fitted` ones replaced by a fit, others 0."""
    batch = pre.shape
    width = pre.data.shape[-1]
    flat = pre.data.reshape(-1, width)
    rem_lo_flat = pre.rem_lo.reshape(-1)
    rem_hi_flat = pre.rem_hi.reshape(-1)
    index = np.flatnonzero(fitted & finite)
    degree, n_symbols = pre.degree, pre.n_symbols
    fit_tm = None
    if index.size:
        sub = TaylorModel._unsafe(
            flat[index], pre.n_coeffs, rem_lo_flat[index], rem_hi_flat[index], pre.basis, degree
        )
        fit_tm = _fit_and_compose(name, sub, lo.reshape(-1)[index], hi.reshape(-1)[index], settings)
        degree, n_symbols = max(degree, fit_tm.degree), max(n_symbols, fit_tm.n_symbols)
    new_symbols = None
    if fit_tm is not None and settings.symbolic and pre.ndim >= 1:
        fit_tm, new_symbols = _symbolize_rows(fit_tm, index, batch, settings.symbol_cap)
    n_coeffs = pre.basis.prefix_size(degree)
    keep = active.reshape(-1)
    if degree == pre.degree and n_symbols == pre.n_symbols:
        data = flat * keep[:, None]
    else:
        data = np.zeros((flat.shape[0], n_coeffs + n_symbols))
        data[:, : pre.n_coeffs] = flat[:, : pre.n_coeffs] * keep[:, None]
        data[:, n_coeffs : n_coeffs + pre.n_symbols] = flat[:, pre.n_coeffs :] * keep[:, None]
    rem_lo = np.where(keep, rem_lo_flat, 0.0)
    rem_hi = np.where(keep, rem_hi_flat, 0.0)
    if fit_tm is not None:
        data[index] = relayout(fit_tm, degree, n_symbols)
        rem_lo[index] = fit_tm.rem_lo
        rem_hi[index] = fit_tm.rem_hi
    broken = np.flatnonzero(fitted.reshape(-1) & ~finite.reshape(-1))
    if broken.size:
        _unbounded(name, data, rem_lo, rem_hi, broken)
    if new_symbols is not None:
        data = np.concatenate([data, new_symbols], axis=-1)
        n_symbols += new_symbols.shape[-1]
    return TaylorModel._unsafe(
        data.reshape(batch + (n_coeffs + n_symbols,)),
        n_coeffs,
        rem_lo.reshape(batch),
        rem_hi.reshape(batch),
        pre.basis,
        degree,
    )


def _symbolize_rows(
    fit_tm: TaylorModel, index: np.ndarray, batch: tuple[int, ...], cap: int | None
) -> tuple[TaylorModel, np.ndarray]:
    """Move the fitted models' remainders into new symbols, one per fitted model of a row.

    fit_tm: the (K,) fitted models at flat positions `index` of the batch (*rows, N).
    Returns the models (chosen ones with zero remainder) and the new symbol block
    (prod(batch), S_new): in each row the chosen models get consecutive new columns (S_new =
    the largest count in a row, at most `cap`; `nn_linear.symbol_slots` chooses the largest
    remainders), so the new eps are distinct within a row and the block stays small.
    """
    n_models = batch[-1]
    n_rows = int(np.prod(batch[:-1], dtype=np.int64))
    mid = 0.5 * (fit_tm.rem_lo + fit_tm.rem_hi)
    rad = np.maximum(rounding.up(fit_tm.rem_hi - mid), rounding.up(mid - fit_tm.rem_lo))
    chosen, rank, n_new = nn_linear.symbol_slots(index, rad, n_rows, n_models, cap)
    data = fit_tm.data.copy()
    # c0' = c0 + mid (one rounding), the radius covers [lo - mid, hi - mid] and that rounding
    data[chosen, 0] += mid[chosen]
    rad = rounding.add_up(rad, rounding.single_op_error(np.abs(data[:, 0]), 1))
    block = np.zeros((int(np.prod(batch, dtype=np.int64)), n_new))
    block[index[chosen], rank[chosen]] = rad[chosen]
    rem_lo = np.where(chosen, 0.0, fit_tm.rem_lo)
    rem_hi = np.where(chosen, 0.0, fit_tm.rem_hi)
    moved = TaylorModel._unsafe(data, fit_tm.n_coeffs, rem_lo, rem_hi, fit_tm.basis, fit_tm.degree)
    return moved, block


def _unbounded(
    name: str, data: np.ndarray, rem_lo: np.ndarray, rem_hi: np.ndarray, index: np.ndarray
) -> None:
    """Neurons whose input has no finite bound: the activation's whole range (in place)."""
    data[index] = 0.0
    if name == "tanh":
        rem_lo[index], rem_hi[index] = -1.0, 1.0
    elif name == "sigmoid":
        rem_lo[index], rem_hi[index] = 0.0, 1.0
    else:  # relu: [0, inf) - non-finite on purpose, so every later bound is "unknown"
        rem_lo[index], rem_hi[index] = 0.0, np.inf


def _fit_and_compose(
    name: str, sub: TaylorModel, lo: np.ndarray, hi: np.ndarray, settings: NetworkReachSettings
) -> TaylorModel:
    """p_sigma(TM) + Int(r_k) + I_sigma for the models `sub` (K,) with input bounds [lo, hi]."""
    if name != "relu" and settings.smooth_fit == "taylor" and settings.mode == "optimized":
        from shield.reach import elementary

        return getattr(elementary, name)(sub)
    polar = settings.mode == "polar"
    error = "sampled" if polar else "tight"
    cells = settings.sampling_steps
    if settings.bernstein_order == 1:
        # a line: composing in powers of y needs no normalisation and truncates nothing
        fit = fit_unchecked(name, lo, hi, 1, "y", cells, error)
        composed = compose_univariate(fit.coeffs, sub)
    else:
        fit = fit_unchecked(name, lo, hi, settings.bernstein_order, "t", cells, error)
        # t = (y - c) * s in [-1, 1]: the fit's variable
        normalised = scale(add_constant(sub, -fit.center), fit.inv_radius)
        composed = compose_univariate(fit.coeffs, normalised)
    rem_lo = rounding.add_down(composed.rem_lo, fit.err_lo)
    rem_hi = rounding.add_up(composed.rem_hi, fit.err_hi)
    data = composed.data
    if name != "relu" and not polar:
        # where [act(lo), act(hi)] (a constant model) is narrower than the fit's remainder
        # alone, use it: both enclose act(y)
        const_lo, const_hi = interval_activation(name, lo, hi)
        flat = (const_hi - const_lo) < (rem_hi - rem_lo)
        if flat.any():
            data = data.copy()
            data[flat] = 0.0
            middle = 0.5 * (const_lo[flat] + const_hi[flat])
            data[flat, 0] = middle
            rem_lo = rem_lo.copy()
            rem_hi = rem_hi.copy()
            rem_lo[flat] = np.minimum(rounding.down(const_lo[flat] - middle), 0.0)
            rem_hi[flat] = np.maximum(rounding.up(const_hi[flat] - middle), 0.0)
    return TaylorModel._unsafe(
        data, composed.n_coeffs, rem_lo, rem_hi, composed.basis, composed.degree
    )
