"""State-feedback fallbacks: u = clip(K x_hat + b, -1, 1), as a law, a network and a design.

A "feedback" fallback (configs/shield.toml, kind = "feedback") is the Simplex idea's
verified baseline controller: a slow, aligned approach into the cage. The shield sends its
command for the estimate mean and verifies it over the horizon with the law itself acting on
the reach set plus the observation error (steps 2..N).

    u = clip(K x_hat + b, -1, 1),   b = u_ff - K x_ref
K (4, 8) [command per state unit], b (4,) [command]; x_hat (8,) the observed docking state.
The clip is an exact two-layer ReLU network (clip(z) = relu(z + 1) - relu(z - 1) - 1), so the
network verifier (shield.reach.propagate_network) encloses it without approximation error
beyond its ReLU relaxation where a box straddles a saturation corner.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["feedback_command", "feedback_network", "design_lqr_feedback"]


def feedback_command(gain: np.ndarray, offset: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """clip(K x_hat + b, -1, 1): gain (4, 8), offset (4,), observed (..., 8) -> (..., 4)."""
    gain, offset = np.asarray(gain, dtype=float), np.asarray(offset, dtype=float)
    return np.clip(np.asarray(observed, dtype=float) @ gain.T + offset, -1.0, 1.0)


def feedback_network(gain: np.ndarray, offset: np.ndarray):
    """The law as a shield.reach Network (8 inputs, 4 outputs), exactly equal to it.

    clip(z, -1, 1) = relu(z + 1) - relu(z - 1) - 1, z = K x + b
    """
    from shield.reach.network import Layer, Network

    gain, offset = np.asarray(gain, dtype=float), np.asarray(offset, dtype=float)
    m = gain.shape[0]
    identity = np.eye(m)
    hidden = Layer(np.vstack([gain, gain]), np.concatenate([offset + 1.0, offset - 1.0]), "relu")
    out = Layer(np.hstack([identity, -identity]), -np.ones(m), "affine")
    return Network(layers=(hidden, out))


def design_lqr_feedback(
    params,
    reference: Sequence[float],
    state_weights: Sequence[float],
    command_weights: Sequence[float],
    period_s: float = 0.1,
) -> tuple[np.ndarray, np.ndarray]:
    """(K (4, 8), b (4,)) of a discrete LQR about the hovering reference state.

    Linearise x' = f(x, u) at (x_ref, u_ff), u_ff the heave trim that cancels the net
    buoyancy (F_heave u_heave = B - W); discretise with the command held over a period
    (zero-order hold: exp([[A, B], [0, 0]] T)); K = -(R + Bd' P Bd)^-1 Bd' P Ad with P the
    discrete Riccati solution for Q = diag(state_weights), R = diag(command_weights);
    b = u_ff - K x_ref. The jacobians are central differences of the plant's one
    state_derivative (the design need not be exact: the shield verifies the law it runs).
    """
    import scipy.linalg

    from shield.plant.dynamics import state_derivative
    from shield.plant.numpy_ops import PLANT_NUMPY_OPS

    x_ref = np.asarray(reference, dtype=float)
    u_ff = np.array([0.0, 0.0, params.net_buoyancy_n / params.axis_max[2], 0.0])

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.array(state_derivative(list(x), list(u), params, PLANT_NUMPY_OPS), float)

    step = 1e-6
    A = np.stack([(f(x_ref + step * e, u_ff) - f(x_ref - step * e, u_ff)) / (2 * step)
                  for e in np.eye(8)], axis=1)  # fmt: skip
    B = np.stack([(f(x_ref, u_ff + step * e) - f(x_ref, u_ff - step * e)) / (2 * step)
                  for e in np.eye(4)], axis=1)  # fmt: skip
    block = np.zeros((12, 12))
    block[:8, :8], block[:8, 8:] = A, B
    hold = scipy.linalg.expm(block * period_s)
    Ad, Bd = hold[:8, :8], hold[:8, 8:]
    Q, R = np.diag(state_weights), np.diag(command_weights)
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    K = -np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    return K, u_ff - K @ x_ref
