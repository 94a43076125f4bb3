"""The compiled level kernels (shield/runtime/level_kernels.py) against the numpy path they
replace, and the decision's settle rule (candidates.approval_settled).

- every traced function of the plant (plain, dual, jet2, jet3: jet3's first level holds every
  node kind, products, sin/cos, signed squares, |.| and sign, mixed, then products-only
  levels) gives, on random forms, the numpy path's centres, generators and remainders within
  1e-13 relative (the sums' order only; the elementwise work is the same), and the same rows
  non-finite when an input is NaN or infinite;
- the kernels' jet of order 3 contains the plant's derivatives at sampled points (x' and, by
  a central difference along f, x'');
- with the settle rule the decisions are the same as without it, and an approval stops the
  fallbacks' own rows once a held backup plan is proven.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.plant import load_vehicle
from shield.plant.dynamics import BlueROVDynamics
from shield.runtime import candidates, compiled_levels
from shield.runtime.candidates import Row
from shield.runtime.fast_step import Evaluator

pytest.importorskip("numba")

DYNAMICS = BlueROVDynamics(load_vehicle())
KINDS = ("plain", "dual", "jet2", "jet3")


def _both(kind: str, forms):
    """(numpy path, kernel path) outputs of the traced function `kind` on `forms`."""
    compiled = Evaluator(DYNAMICS).get(kind)
    saved = compiled_levels._KERNELS
    try:
        compiled_levels._KERNELS = None
        reference = compiled.evaluate(forms)
        compiled_levels._KERNELS = False  # looked up again: the kernels
        assert compiled_levels.kernels() is not None
        kernel = compiled.evaluate(forms)
    finally:
        compiled_levels._KERNELS = saved
    return reference, kernel


def _random_forms(kind: str, seed: int, batch: int, width: int, spread: float):
    n_in = Evaluator(DYNAMICS).get(kind).n_inputs
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(n_in, batch)) * rng.choice([0.0, 0.1, 1.0, 3.0], size=(n_in, 1))
    g = rng.normal(size=(n_in, batch, width)) * spread
    g[rng.uniform(size=g.shape) < 0.3] = 0.0
    r = np.abs(rng.normal(size=(n_in, batch))) * spread * 0.1
    return c, g, r


@settings(max_examples=40, deadline=None)
@given(
    kind=st.sampled_from(KINDS),
    seed=st.integers(0, 2**31 - 1),
    batch=st.integers(1, 6),
    width=st.integers(1, 14),  # the numpy path needs a generator (so do the forms here)
    spread=st.sampled_from([0.0, 1e-6, 0.01, 0.3, 2.0]),
)
def test_kernels_give_the_numpy_paths_forms(kind, seed, batch, width, spread) -> None:
    forms = _random_forms(kind, seed, batch, width, spread)
    reference, kernel = _both(kind, forms)
    scale = np.abs(reference[0]) + np.abs(reference[1]).sum(axis=-1) + reference[2]
    for ref, ker in zip(reference, kernel, strict=True):
        assert ref.shape == ker.shape
        assert np.all(np.isfinite(ker))
        tolerance = 1e-13 * (scale[..., None] if ref.ndim == 3 else scale) + 1e-300
        assert np.all(np.abs(ker - ref) <= tolerance)
    # the remainders are at least the rounding the kernels' own sums may add on the centres
    assert np.all(kernel[2] >= 0.0)


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(KINDS),
    seed=st.integers(0, 2**31 - 1),
    bad=st.sampled_from([np.nan, np.inf, -np.inf, 1e308]),
)
def test_kernels_keep_non_finite_rows_non_finite(kind, seed, bad) -> None:
    c, g, r = _random_forms(kind, seed, 4, 5, 0.1)
    rng = np.random.default_rng(seed)
    row = int(rng.integers(4))
    if rng.uniform() < 0.5:
        c[int(rng.integers(c.shape[0])), row] = bad
    else:
        g[int(rng.integers(c.shape[0])), row, int(rng.integers(5))] = bad
    with np.errstate(all="ignore"):
        reference, kernel = _both(kind, (c, g, r))

    def finite_rows(out):
        return (
            np.isfinite(out[0]).all(axis=0)
            & np.isfinite(out[1]).all(axis=(0, 2))
            & (np.isfinite(out[2]).all(axis=0))
        )

    assert np.array_equal(finite_rows(reference), finite_rows(kernel))
    assert np.all(finite_rows(kernel)[np.arange(4) != row])  # the other rows are untouched


def test_kernel_jet3_contains_the_plant() -> None:
    """x' and x'' of the held-control solution at points of the forms lie in the jet's
    bounds (kernels on; x'' by a central difference along f, its error far below the
    remainders at these widths)."""
    compiled = Evaluator(DYNAMICS).get("jet3")
    assert compiled_levels.kernels() is not None
    rng = np.random.default_rng(3)
    n, m, batch, width = 8, 4, 3, 6
    c = np.vstack([rng.uniform(-1, 1, (3, batch)), rng.uniform(-0.5, 0.5, (5, batch)),
                   rng.uniform(-0.8, 0.8, (m, batch))])  # fmt: skip
    g = np.zeros((n + m, batch, width))
    for i in range(min(n, width)):
        g[i, :, i] = 0.02
    r = np.zeros((n + m, batch))
    out_c, out_g, out_r = compiled.evaluate((c, g, r))
    rho = np.abs(out_g).sum(axis=-1) + out_r
    lo, hi = out_c - rho, out_c + rho
    params = DYNAMICS

    def f(x, u):
        from shield.reach import NUMPY_OPS

        return np.array(params.rhs(list(x), list(u), NUMPY_OPS), dtype=float)

    for _ in range(100):
        eps = rng.uniform(-1, 1, size=width)
        point = c + g @ eps
        for b in range(batch):
            x, u = point[:n, b], point[n:, b]
            d1 = f(x, u)
            step = 1e-6
            d2 = (f(x + step * d1, u) - f(x - step * d1, u)) / (2 * step)
            assert np.all(d1 >= lo[:n, b] - 1e-12) and np.all(d1 <= hi[:n, b] + 1e-12)
            assert np.all(d2 >= lo[n : 2 * n, b] - 1e-6) and np.all(d2 <= hi[n : 2 * n, b] + 1e-6)


@pytest.mark.skipif(os.environ.get("ROVSHIELD_NUMPY_LEVELS") == "1", reason="numpy path chosen")
def test_the_kernels_are_the_default_path() -> None:
    """Without ROVSHIELD_NUMPY_LEVELS the jets run through the compiled kernels (numba's
    nopython mode: a typing failure raises, it never falls back to Python objects)."""
    from shield.runtime import level_kernels

    assert compiled_levels.kernels() is level_kernels
    forms = _random_forms("jet3", 1, 2, 4, 0.01)
    Evaluator(DYNAMICS).get("jet3").evaluate(forms)
    assert level_kernels.level_kernel.signatures
    assert level_kernels.combination_kernel.signatures


def _rows() -> list[Row]:
    first = np.zeros(4)
    return [
        Row("policy", "policy", None, first, None, 10),
        Row("back_off", "backup", None, first, first, 10),
        Row("back_off", "own", None, first, first, 10),
        Row("realign", "own", None, first, None, 10),
    ]


@pytest.mark.parametrize(
    ("held", "engaged", "verified", "stops"),
    [
        (True, False, [False, True, False, False], [False, False, True, True]),
        (True, False, [True, False, False, False], [False, False, False, False]),
        (False, False, [True, False, False, False], [False, False, True, True]),
        (True, True, [False, True, False, False], [False, False, False, False]),
        (True, True, [True, True, False, False], [False, False, True, True]),
        (True, False, [False, False, True, True], [False, False, False, False]),
    ],
)
def test_approval_settled_stops_only_own_rows_of_a_certain_approval(held, engaged, verified,
                                                                      stops) -> None:  # fmt: skip
    settle = candidates.approval_settled(held, engaged)
    verified = np.array(verified)
    out = settle(_rows(), verified, ~verified)
    assert out.tolist() == stops


def test_decisions_are_the_same_with_the_settle_rule(monkeypatch) -> None:
    """The bench's kind of inputs (scheduled actuation, shipped config): every decision's
    verdict, reason, command and published boxes are the same without the settle rule."""
    from benchmarks import bench_shield
    from bus.messages import Command, StateEstimate
    from shield.runtime.decision import DecisionInput, Shield
    from shield.runtime.settings import load_shield_settings

    states, proposals, before = bench_shield._inputs(24, seed=7)
    settings_ = replace(load_shield_settings(), deadline_ms=1e6)

    def run(rule):
        monkeypatch.setattr(candidates, "approval_settled", rule)
        shield = Shield(settings_)
        out = []
        for state, proposal, sent in zip(states, proposals, before, strict=True):
            shield.reset()
            now = 100.0
            bench_shield._assume_sent(shield, sent, now)
            estimate = StateEstimate.around(state, bench_shield.HALF_WIDTHS, stamp=now, seq=0)
            command = Command.from_values(proposal, stamp=now, seq=0, source="policy")
            out.append(shield.decide(DecisionInput(estimate, command, now)))
        return out

    original = candidates.approval_settled
    with_rule = run(original)
    without = run(lambda held, engaged: lambda rows, v, f: np.zeros(len(rows), dtype=bool))
    assert any(d.verdict == "approve" for d in with_rule)
    for a, b in zip(with_rule, without, strict=True):
        assert (a.verdict, a.reason, a.fallback) == (b.verdict, b.reason, b.fallback)
        assert a.verified == b.verified
        assert a.sent.as_tuple() == b.sent.as_tuple()
        assert np.array_equal(np.asarray(a.reach_lower), np.asarray(b.reach_lower))
        assert np.array_equal(np.asarray(a.reach_upper), np.asarray(b.reach_upper))


def test_piece_settle_maps_pieces_to_rows() -> None:
    """verify_group's hook: a row is verified when all its pieces are, failed when one piece
    stopped unverified or it is not in the batch; its stop decision covers all its pieces."""
    seen = {}

    def settle(rows, verified, failed):
        seen["verified"], seen["failed"] = verified.tolist(), failed.tolist()
        return np.array([False, True, True])

    hook = candidates._piece_settle(settle, _rows()[:3], [0, 2], 2)
    # batch: row 0 (pieces 0, 1), row 2 (pieces 2, 3); row 1 has no start box
    verified = np.array([True, True, False, False])
    running = np.array([False, False, True, False])
    stop = hook(verified, running)
    assert seen == {"verified": [True, False, False], "failed": [False, True, True]}
    assert stop.tolist() == [False, False, True, True]
