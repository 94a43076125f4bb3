"""The jets' wide passes over whole rows (compiled_levels.abs_tail_total, the products'
generators written centre column included): sound and the same numbers.

- abs_tail_total(full) equals abs_total(full[..., 1:]) and, inflated as its callers do,
  bounds the exact sum of the magnitudes (math.fsum);
- the compiled jet of order 2 (x' = f(x, u), x'' = J(x) f(x, u), u held) contains the plant's
  values at sample points of random state forms (x'' by a central difference along f).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import load_vehicle
from shield.plant.dynamics import BlueROVDynamics
from shield.reach import rounding
from shield.runtime.compiled_levels import abs_tail_total, abs_total
from shield.runtime.compiled_rhs import CompiledRhs

BATCH, WIDTH, SAMPLES = 3, 6, 200


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    shape=st.tuples(st.integers(1, 9), st.integers(1, 7), st.integers(2, 45)),
    exponent=st.integers(-300, 300),
)
def test_abs_tail_total_is_the_generators_sum(seed: int, shape, exponent: int) -> None:
    rng = np.random.default_rng(seed)
    full = rng.normal(size=shape) * 10.0 ** rng.uniform(-8, 8, size=shape) * 2.0**exponent
    full[rng.uniform(size=shape) < 0.2] = 0.0
    total = abs_tail_total(full)
    assert total.shape == shape[:-1]
    assert np.array_equal(total, abs_total(full[..., 1:]))
    bound = rounding.inflate_nonneg(total, shape[-1] - 1)
    flat, tail = bound.reshape(-1), np.abs(full[..., 1:]).reshape(-1, shape[-1] - 1)
    for value, row in zip(flat, tail, strict=True):
        exact = math.fsum(row)
        assert not math.isfinite(exact) or value >= exact


@pytest.fixture(scope="module")
def jet2():
    dynamics = BlueROVDynamics(load_vehicle())
    return dynamics, CompiledRhs(dynamics.rhs, 8, 4, jet=2)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), spread=st.sampled_from([0.002, 0.03, 0.2]))
def test_compiled_jet2_contains_the_plant(jet2, seed: int, spread: float) -> None:
    dynamics, compiled = jet2
    rng = np.random.default_rng(seed)
    centre = np.array([-0.8, 0.1, 0.05, 0.1, 0.05, -0.03, 0.02, 0.04])
    c = centre[:, None] + rng.normal(0, 0.02, (8, BATCH))
    g = rng.normal(0, spread, (8, BATCH, WIDTH))
    r = np.abs(rng.normal(0, spread / 10, (8, BATCH)))
    u = rng.uniform(-1, 1, (4, BATCH))
    out_c, out_g, out_r = compiled.evaluate(
        (c, g, r), (u, np.zeros((4, BATCH, WIDTH)), np.zeros((4, BATCH)))
    )
    eps = rng.uniform(-1, 1, (SAMPLES, WIDTH))
    eps[:8] = np.sign(eps[:8])  # corners
    # x (8, B, S): c + g . eps + a point of [-r, r]
    x = c[..., None] + np.einsum("nbw,sw->nbs", g, eps)
    x += rng.uniform(-1, 1, x.shape) * r[..., None]
    controls = [np.broadcast_to(u[j][:, None], x.shape[1:]) for j in range(4)]

    def f(points: np.ndarray) -> np.ndarray:
        return np.stack(dynamics.rhs(list(points), controls))

    first = f(x)
    step = 1e-6
    second = (f(x + step * first) - f(x - step * first)) / (2 * step)
    for exact, rows, slack in ((first, slice(0, 8), 1e-12), (second, slice(8, 16), 1e-5)):
        form_c = out_c[rows][..., None] + np.einsum("nbw,sw->nbs", out_g[rows], eps)
        gap = np.abs(exact - form_c) - out_r[rows][..., None]
        assert np.all(gap <= slack * (1 + np.abs(exact))), float(gap.max())
