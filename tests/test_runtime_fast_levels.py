"""The fused level evaluation of the traced plant (shield.runtime.compiled_levels): sound.

Property tests: for random affine state forms (velocities and yaw wide enough that the signed
squares, |.| and sign nodes straddle zero), the compiled f(x, u) and J(x) t contain the plant's
values at sample points of the forms, and agree with the per-operation reference evaluation
(shield.reach.affine_form's AFFINE_OPS on the same forms) in the centre and generators.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import load_vehicle
from shield.plant.dynamics import BlueROVDynamics
from shield.reach import affine_form as af
from shield.runtime.compiled_rhs import CompiledRhs

BATCH, WIDTH, SAMPLES = 4, 5, 300


@pytest.fixture(scope="module")
def compiled():
    dynamics = BlueROVDynamics(load_vehicle())
    return dynamics, CompiledRhs(dynamics.rhs, 8, 4), CompiledRhs(dynamics.rhs, 8, 4, dual=True)


def _forms(seed: int, spread: float) -> tuple[list[af.Affine], list[af.Affine], list[af.Affine]]:
    """State, tangent and held-control forms around a docking state; spread scales the
    generators (large: u, v, w, r and psi straddle zero)."""
    rng = np.random.default_rng(seed)
    centre = np.array([-0.8, 0.1, 0.05, 0.1, 0.05, -0.03, 0.02, 0.04])

    def form(mid: float, scale: float) -> af.Affine:
        return af.Affine(mid + rng.normal(0, 0.02, BATCH),
                         rng.normal(0, scale, (BATCH, WIDTH)),
                         np.abs(rng.normal(0, scale / 10, BATCH)))  # fmt: skip

    state = [form(centre[i], spread) for i in range(8)]
    tangent = [form(0.0, spread) for _ in range(8)]
    control = [af.Affine.constant(rng.uniform(-1, 1, BATCH), WIDTH) for _ in range(4)]
    return state, tangent, control


def _points(forms: list[af.Affine], eps: np.ndarray, rng) -> np.ndarray:
    """(B, S, len(forms)) sample values: c + g . eps + a point in [-r, r]."""
    values = [
        f.c[:, None] + np.einsum("bw,sw->bs", f.g, eps)
        + rng.uniform(-1, 1, (BATCH, len(eps))) * f.r[:, None]
        for f in forms
    ]  # fmt: skip
    return np.stack(values, axis=-1)


def _contains(outputs: list[af.Affine], exact: np.ndarray, eps: np.ndarray, slack) -> None:
    for i, form in enumerate(outputs):
        centre = form.c[:, None] + np.einsum("bw,sw->bs", form.g, eps)
        gap = np.abs(exact[..., i] - centre) - form.r[:, None]
        assert np.all(gap <= slack(exact[..., i])), (i, float(gap.max()))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), spread=st.sampled_from([0.002, 0.03, 0.2]))
def test_compiled_rhs_and_dual_contain_the_plant(compiled, seed: int, spread: float) -> None:
    dynamics, plain, dual = compiled
    state, tangent, control = _forms(seed, spread)
    rng = np.random.default_rng(seed + 1)
    # the error generators eps are shared by the state, the tangent and the control; the
    # remainder points are independent per form (any point of [-r, r] is possible)
    eps = rng.uniform(-1, 1, (SAMPLES, WIDTH))
    eps[:8] = np.sign(eps[:8])  # corners
    x, u = _points(state, eps, rng), _points(control, eps, rng)
    f_exact = np.stack(dynamics.rhs(list(np.moveaxis(x, -1, 0)), list(np.moveaxis(u, -1, 0))), -1)
    _contains(plain(state + control), f_exact, eps, lambda v: 1e-12 * (1 + np.abs(v)))
    # J(x) t by a central difference along t (exact up to O(step^2) for the smooth parts;
    # x|x| has a Lipschitz derivative, so the difference stays within the slack)
    t = _points(tangent, eps, rng)
    step = 1e-6

    def f(points: np.ndarray) -> np.ndarray:
        return np.stack(dynamics.rhs(list(np.moveaxis(points, -1, 0)),
                                     list(np.moveaxis(u, -1, 0))), -1)  # fmt: skip

    jt = (f(x + step * t) - f(x - step * t)) / (2 * step)
    _contains(dual(state + tangent + control), jt, eps, lambda v: 1e-5 * (1 + np.abs(v)))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), spread=st.sampled_from([0.002, 0.03, 0.2]))
def test_fused_levels_match_the_per_operation_forms(compiled, seed: int, spread: float) -> None:
    """Centre and generators equal the per-operation evaluation (AFFINE_OPS) up to the
    rounding of differently ordered sums; the fused remainder is not wider than the
    per-operation one by more than rounding (it folds the constants at trace time)."""
    dynamics, plain, _ = compiled
    state, _, control = _forms(seed, spread)
    fused = plain(state + control)
    reference = dynamics.rhs(state, control, af.AFFINE_OPS)
    for i, (a, b) in enumerate(zip(fused, reference, strict=True)):
        if not isinstance(b, af.Affine):  # a constant component
            continue
        scale = 1e-12 * (1 + np.abs(b.c) + np.abs(b.g).sum(axis=-1))
        assert np.all(np.abs(a.c - b.c) <= scale), i
        assert np.all(np.abs(a.g - b.g).sum(axis=-1) <= scale), i
        assert np.all(a.r <= b.r * (1 + 1e-9) + scale), i
