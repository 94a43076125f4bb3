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
from shield.runtime.compiled_levels import abs_sum_up, abs_total

__all__ = ["checked_feedback", "feedback_controls", "network_controls", "stacked_controls",
           "state_bounds"]  # fmt: skip


def state_bounds(c, g, r) -> tuple[np.ndarray, np.ndarray]:
    rho = rounding.add_up(abs_sum_up(g), r)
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
    centre = (gain @ c[..., None])[..., 0] + offset
    linear = gain @ gens
    abs_gain = np.abs(gain)
    magnitude = (abs_gain @ (np.abs(c) + abs_total(gens))[..., None])[..., 0]
    error = rounding.accumulated_error(magnitude + np.abs(offset), n + 1, gens.shape[-1] + 1)
    remainder = rounding.add_up(
        rounding.inflate_nonneg((abs_gain @ r[..., None])[..., 0], n + 1), error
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
        rad = rounding.add_up(rad, abs_sum_up(own[..., settings.control_symbols :]))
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


def stacked_controls(step, rows, state, held, later, network, use_network, feedback, noise,
                     settings):  # fmt: skip
    """fast_reach's controls: the m control forms of its live rows at `step`, stacked as
    c (m, R), g (m, R, W), r (m, R) with W >= the state's generator count (its columns
    first, then the controls' new ones). held, later: the saturated fixed commands (B, m);
    feedback: checked_feedback's (gain, offset, active) or None."""
    c, g, r = state
    values = (held if step == 1 else later)[rows].T
    if step == 1:
        width = g.shape[-1]
        return values.copy(), np.zeros(values.shape + (width,)), np.zeros(values.shape)
    parts: list[tuple[np.ndarray, list[Affine]]] = []
    networked = use_network[rows]
    if networked.any():
        parts.append((networked, network_controls(
            network, c[networked], g[networked], r[networked], noise, settings)))  # fmt: skip
    if feedback is not None:
        fed = feedback[2][rows] & ~networked
        if fed.any():
            k_rows = rows[fed]
            law = feedback_controls(
                feedback[0][k_rows], feedback[1][k_rows], c[fed], g[fed], r[fed], noise
            )
            parts.append((fed, law))
    width = max([g.shape[-1]] + [forms[0].g.shape[-1] for _, forms in parts])
    u_c = values.copy()
    u_g = np.zeros(values.shape + (width,))
    u_r = np.zeros(values.shape)
    for mask, forms in parts:
        u_c[:, mask] = np.stack([f.c for f in forms])
        u_g[:, mask, : forms[0].g.shape[-1]] = np.stack([f.g for f in forms])
        u_r[:, mask] = np.stack([f.r for f in forms])
    return u_c, u_g, u_r


def checked_feedback(feedback, batch: int, m: int, n: int, use_network: np.ndarray):
    """fast_reach's feedback argument checked: (gain, offset, active (B,)) from the caller's
    (gain (B, m, n), offset (B, m)); None stays None."""
    if feedback is None:
        return None
    gain = np.asarray(feedback[0], dtype=float)
    offset = np.asarray(feedback[1], dtype=float)
    if gain.shape != (batch, m, n) or offset.shape != (batch, m):
        raise ValueError(
            f"feedback: gain must be ({batch}, {m}, {n}) and offset ({batch}, {m}); got "
            f"{gain.shape} and {offset.shape}"
        )
    if not (np.all(np.isfinite(gain)) and np.all(np.isfinite(offset))):
        raise ValueError("feedback: gain and offset must be finite")
    active = np.any(gain != 0.0, axis=(1, 2)) & ~use_network
    return gain, offset, active
