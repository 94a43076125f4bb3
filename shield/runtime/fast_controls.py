"""Controls of the fast reach at steps 2..N, as affine forms over the state's generators.

- the network (the policy) on the state's affine form plus one fresh noise generator per
  input (shield.reach.propagate_network, order-1 fused path), then saturated;
- an affine state feedback u = sat(K (x + e) + o), e in [-noise, noise] (fresh generators);
sat = clip to [-1, 1] (affine_form.clip_unit: exact where the bound lies inside [-1, 1]).
The network's tanh output already lies in [-1, 1], so saturating it only tightens the bound.
State layout: c (B, n), g (B, n, W), r (B, n); controls: m Affines (B,) sharing the
generators (the state's W, then the new ones).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import Affine, clip_unit

__all__ = ["network_controls", "feedback_controls", "state_bounds"]


def state_bounds(c, g, r) -> tuple[np.ndarray, np.ndarray]:
    rho = rounding.add_up(rounding.abs_sum_up(g), r)
    return rounding.add_down(c, -rho), rounding.add_up(c, rho)


def _interval_form(lo: np.ndarray, hi: np.ndarray, n_generators: int) -> Affine:
    """[lo, hi] as a form with no generators in use."""
    mid = 0.5 * (lo + hi)
    rad = np.maximum(rounding.sub_up(hi, mid), rounding.sub_up(mid, lo))
    return Affine(mid, np.zeros(mid.shape + (n_generators,)), rad)


def _noise_block(batch: int, noise: np.ndarray | None, n: int) -> np.ndarray:
    """(B, n, n) one fresh generator per state with the noise half-width (or (B, n, 0))."""
    if noise is None:
        return np.zeros((batch, n, 0))
    block = np.zeros((batch, n, n))
    block[:, np.arange(n), np.arange(n)] = noise
    return block


def feedback_controls(gain, offset, c, g, r, noise) -> list[Affine]:
    """sat(K (x + e) + o) for gain (B, m, n), offset (B, m), noise (n,) or None.

    u_i = sum_j K_ij x_j + o_i is a dot product of n + 1 terms per coefficient: its rounding
    is bounded by accumulated_error over the magnitudes |K| |x| (every coefficient)."""
    batch, n, _ = g.shape
    gens = np.concatenate([g, _noise_block(batch, noise, n)], axis=2)
    centre = np.einsum("bmn,bn->bm", gain, c) + offset
    linear = np.einsum("bmn,bnw->bmw", gain, gens)
    abs_gain = np.abs(gain)
    magnitude = np.einsum("bmn,bn->bm", abs_gain, np.abs(c) + np.abs(gens).sum(axis=-1))
    error = rounding.accumulated_error(magnitude + np.abs(offset), n + 1, gens.shape[-1] + 1)
    remainder = rounding.add_up(
        rounding.inflate_nonneg(np.einsum("bmn,bn->bm", abs_gain, r), n + 1), error
    )
    m, batch_m = gain.shape[1], centre.size
    stacked = linear.transpose(1, 0, 2).reshape(batch_m, -1)
    form = clip_unit(Affine(centre.T.reshape(batch_m), stacked, remainder.T.reshape(batch_m)))
    width = form.g.shape[-1]
    c_out, g_out, r_out = form.c.reshape(m, -1), form.g.reshape(m, -1, width), form.r.reshape(m, -1)
    return [Affine(c_out[j], g_out[j], r_out[j]) for j in range(m)]


def network_controls(network: Any, c, g, r, noise, settings) -> list[Affine]:
    """Controls (m Affines) from the network on the state forms plus noise generators."""
    from shield.reach.basis import MonomialBasis
    from shield.reach.interval_propagation import interval_bounds
    from shield.reach.nn_reach import NetworkReachSettings, propagate_network
    from shield.reach.taylor_model import TaylorModel

    batch, n, _ = g.shape
    blocks = [c[..., None], np.zeros((batch, n, 1)), g, _noise_block(batch, noise, n)]
    data = np.concatenate(blocks, axis=2)
    blocks_width = data.shape[-1] - 2  # the state's generators and the noise generators
    basis = MonomialBasis.get(1, 1)  # a dummy variable: every generator is a symbol
    tm = TaylorModel._unsafe(data, 2, -r, r.copy(), basis, 1)
    out = propagate_network(
        network,
        tm,
        NetworkReachSettings(taylor_order=1, bernstein_order=1, mode=settings.mode,
                             symbolic=settings.symbolic),
    )  # fmt: skip
    data = out.data
    mid = 0.5 * (out.rem_lo + out.rem_hi)
    rad = np.maximum(rounding.sub_up(out.rem_hi, mid), rounding.sub_up(mid, out.rem_lo))
    centre = data[..., 0] + mid
    rad = rounding.sum_up(
        rad, np.abs(data[..., 1]), rounding.single_op_error(np.abs(centre), 1)
    )  # the dummy variable's coefficient (zero in practice) joins the remainder
    # the neuron symbols (columns past the inputs') appear in the controls only: keep the
    # `control_symbols` most important per row (Girard's score over the outputs), fold the
    # rest into the remainders
    own = data[..., 2 + blocks_width :]
    if own.shape[-1] > settings.control_symbols:
        magnitude = np.abs(own)
        score = magnitude.sum(axis=1) - magnitude.max(axis=1)
        order = np.argsort(-score, axis=1, kind="stable")
        rows, outputs = np.arange(own.shape[0]), np.arange(own.shape[1])
        own = own[rows[:, None, None], outputs[None, :, None], order[:, None, :]]
        rad = rounding.add_up(rad, rounding.abs_sum_up(own[..., settings.control_symbols :]))
        own = own[..., : settings.control_symbols]
    linear = np.concatenate([data[..., 2 : 2 + blocks_width], own], axis=-1)
    # all outputs as ONE stacked form (m B,): the comparison and the clip in one pass each
    batch_m = centre.size
    form = Affine(centre.T.reshape(batch_m), linear.transpose(1, 0, 2).reshape(batch_m, -1),
                  rad.T.reshape(batch_m))  # fmt: skip
    # the plain interval bound of the network can be tighter (a saturated tanh output):
    # per component keep whichever enclosure is narrower (both contain the true command)
    x_lo, x_hi = state_bounds(c, g, r)
    if noise is not None:
        x_lo, x_hi = rounding.add_down(x_lo, -noise), rounding.add_up(x_hi, noise)
    i_lo, i_hi = (b.T.reshape(batch_m) for b in interval_bounds(network, x_lo, x_hi))
    f_lo, f_hi = form.bounds()
    use_interval = (i_hi - i_lo) < (f_hi - f_lo)
    if np.any(use_interval):
        interval = _interval_form(i_lo, i_hi, form.g.shape[-1])
        form = Affine(
            np.where(use_interval, interval.c, form.c),
            np.where(use_interval[:, None], 0.0, form.g),
            np.where(use_interval, interval.r, form.r),
        )
    form = clip_unit(form)
    m, width = centre.shape[1], form.g.shape[-1]
    c_out, g_out, r_out = form.c.reshape(m, -1), form.g.reshape(m, -1, width), form.r.reshape(m, -1)
    return [Affine(c_out[j], g_out[j], r_out[j]) for j in range(m)]
