"""The shield's fast affine reach: sound arithmetic, and boxes that contain the real loop."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.messages import Command, StateEstimate
from policy.actor import actor_network
from shield.plant import BlueROVDynamics, load_cage, load_vehicle
from shield.plant.box_check import CageCollisionCheck
from shield.plant.simulate import simulate
from shield.reach import affine_form as af
from shield.reach.network import network_forward
from shield.runtime.decision import DecisionInput, Shield
from shield.runtime.fast_reach import FastReachSettings, fast_reach
from shield.runtime.settings import load_shield_settings

G = 3


@st.composite
def forms(draw, scale: float = 2.0):
    """A batch of 4 affine forms with G generators, drawn with finite values."""
    value = st.floats(-scale, scale, allow_nan=False, allow_infinity=False)
    c = np.array(draw(st.lists(value, min_size=4, max_size=4)))
    g = np.array(draw(st.lists(value, min_size=4 * G, max_size=4 * G))).reshape(4, G) * 0.3
    r = np.abs(np.array(draw(st.lists(value, min_size=4, max_size=4)))) * 0.1
    return af.Affine(c, g, r)


def _samples(form: af.Affine, eps: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Points of the form: (K, 4) for eps (K, G) and remainder fractions delta (K, 4)."""
    return form.c + eps @ form.g.T + delta * form.r


def _inside(result: af.Affine, eps: np.ndarray, exact: np.ndarray) -> bool:
    # the test's own float evaluation errs by ~1e-16 relative: allow 1e-13 of it
    centre = result.c + eps @ result.g.T
    slack = 1e-13 * (1.0 + np.abs(exact) + np.abs(eps) @ np.abs(result.g).T)
    return bool(np.all(np.abs(exact - centre) <= result.r + slack))


def _points(seed: int):
    rng = np.random.default_rng(seed)
    eps = rng.uniform(-1, 1, size=(400, G))
    eps[:8] = np.sign(eps[:8])  # corners too
    return eps, rng.uniform(-1, 1, size=(400, 4)), rng.uniform(-1, 1, size=(400, 4))


@settings(max_examples=60, deadline=None)
@given(forms(), forms(), st.floats(-3.0, 3.0), st.integers(0, 10_000))
def test_affine_operations_enclose_every_point(a, b, k, seed) -> None:
    eps, da, db = _points(seed)
    xa, xb = _samples(a, eps, da), _samples(b, eps, db)
    cases = {
        "add": (a + b, xa + xb),
        "sub": (a - b, xa - xb),
        "scale": (a * k, xa * k),
        "constant": (a + k, xa + k),
        "mul": (a * b, xa * xb),
        "sin": (af.sin(a), np.sin(xa)),
        "cos": (af.cos(a), np.cos(xa)),
        "signed_square": (af.signed_square(a), xa * np.abs(xa)),
        "abs": (af.absolute(a), np.abs(xa)),
    }
    for name, (result, exact) in cases.items():
        assert _inside(result, eps, exact), name


@settings(max_examples=40, deadline=None)
@given(forms(0.5), forms(0.5), st.integers(0, 10_000))
def test_dual_derivative_encloses_the_chain_rule(a, b, seed) -> None:
    # d/dt of sin(x) * x|x| with x' = v: (cos x * x|x| + sin x * 2|x|) v
    eps, da, db = _points(seed)
    x, v = _samples(a, eps, da), _samples(b, eps, db)
    dual = af.Dual(a, b)
    out = af.DUAL_OPS.sin(dual) * af.DUAL_OPS.signed_square(dual)
    exact = (np.cos(x) * x * np.abs(x) + np.sin(x) * 2 * np.abs(x)) * v
    assert _inside(out.d, eps, exact)
    assert _inside(out.v, eps, np.sin(x) * x * np.abs(x))


HALF = np.array([0.03, 0.03, 0.02, 0.03, 0.05, 0.05, 0.03, 0.05])
HOLD = 4  # simulation sub-periods per control period (states between sampling instants)


def _simulated(x0, first, network, noise, steps, params, rng) -> np.ndarray:
    """(B, HOLD * steps + 1, 8): first command at step 1, then the network on the state plus
    a uniform error inside the noise bound, each command held for one control period."""
    calls = {"k": 0, "u": None}

    def controller(states: np.ndarray) -> np.ndarray:
        k = calls["k"]
        calls["k"] += 1
        if k % HOLD == 0:
            if k == 0 or network is None:
                calls["u"] = np.tile(first, (len(states), 1))
            else:
                seen = states + rng.uniform(-noise, noise, size=states.shape)
                calls["u"] = network_forward(network, seen)
        return calls["u"]

    result = simulate(
        x0, controller, steps * HOLD, params, dt_control=0.1 / HOLD, substeps=4, record=True
    )
    return result.states


@pytest.mark.parametrize(
    ("centre", "halvings", "order"),
    [
        ([-1.6, 0.25, 0.05, 0.15, 0.25, 0.0, 0.0, 0.05], 0, 3),
        ([-1.6, 0.25, 0.05, 0.15, 0.25, 0.0, 0.0, 0.05], 0, 2),
        ([-0.9, -0.2, 0.0, -0.1, 0.3, 0.05, 0.0, -0.05], 0, 3),
        ([-0.9, -0.2, 0.0, -0.1, 0.3, 0.05, 0.0, -0.05], 1, 3),  # unvalidated steps halved
        ([-0.9, -0.2, 0.0, -0.1, 0.3, 0.05, 0.0, -0.05], 1, 2),
    ],
)
def test_reach_boxes_contain_simulated_trajectories_of_the_shipped_actor(
    centre, halvings, order
) -> None:
    """10^3+ trajectories of the real BlueROV2 loop (shipped actor, noisy observations, and a
    held fallback) stay inside every whole-period box, between sampling instants too."""
    params, cage = load_vehicle(), load_cage()
    network = actor_network()
    centre = np.asarray(centre)
    noise = np.full(8, 0.03)
    proposal = np.clip(network_forward(network, centre[None])[0], -1, 1)
    back_off = np.array([-0.4, 0.0, 0.034, 0.0])
    lo, hi = np.tile(centre - HALF, (2, 1)), np.tile(centre + HALF, (2, 1))
    result = fast_reach(
        BlueROVDynamics(params),
        network,
        lo,
        hi,
        np.vstack([proposal, back_off]),
        np.array([True, False]),
        10,
        0.1,
        noise,
        CageCollisionCheck(cage).check_batch,
        FastReachSettings(max_halvings=halvings, order=order),
    )
    assert result.steps_done[1] == 10 and result.verified[1]  # back-off from 1-2 m is safe
    assert np.all(np.isfinite(result.period_lower[0, 0]))  # the proposal's step 1 is bounded
    rng = np.random.default_rng(5)
    x0 = rng.uniform(centre - HALF, centre + HALF, size=(1200, 8))
    x0[:16] = centre + HALF * np.sign(rng.uniform(-1, 1, size=(16, 8)))  # corners
    for row, (first, net) in enumerate([(proposal, network), (back_off, None)]):
        states = _simulated(x0, first, net, noise, 10, params, rng)
        for k in range(int(result.steps_done[row])):
            during = states[:, HOLD * k : HOLD * (k + 1) + 1].reshape(-1, 8)
            assert np.all(during >= result.period_lower[row, k]), (row, k)
            assert np.all(during <= result.period_upper[row, k]), (row, k)


def test_unvalidated_rows_stop_and_say_why() -> None:
    params, cage = load_vehicle(), load_cage()
    centre = np.array([0.45, 0.0, 0.0, 0.0, 0.6, 0.0, 0.0, 0.0])  # inside, at the back wall
    result = fast_reach(
        BlueROVDynamics(params),
        actor_network(),
        (centre - HALF)[None],
        (centre + HALF)[None],
        np.array([[1.0, 0.0, 0.0, 0.0]]),
        np.array([False]),
        10,
        0.1,
        None,
        CageCollisionCheck(cage).check_batch,
    )
    assert not result.verified[0] and result.steps_done[0] < 10
    assert "not proven" in result.reasons[0] or "not validated" in result.reasons[0]


def test_both_engines_approve_a_gentle_proposal_far_from_the_cage() -> None:
    from shield.reach.network import random_network

    policy = random_network(3, (8, 16, 4), ("relu", "tanh"), gain=0.3)
    now = time.monotonic()
    mean = np.array([-2.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    half = np.array([0.02, 0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.01])
    estimate = StateEstimate.around(mean, half, stamp=now, seq=1)
    proposal = Command.from_values(np.array([0.3, 0, 0, 0]), stamp=now, seq=2, source="policy")
    base = dataclasses.replace(
        load_shield_settings(), horizon_steps=3, deadline_ms=1e6, observation_noise=(0.005,) * 8
    )
    for engine in ("affine", "taylor"):
        shield = Shield(dataclasses.replace(base, engine=engine), network=policy)
        decision = shield.decide(DecisionInput(estimate, proposal, now))
        assert decision.verdict == "approve", (engine, decision.reason)
        assert np.asarray(decision.reach_lower).shape == (3, 8)


def random_state_forms(rng: np.random.Generator, batch: int, width: int) -> list:
    """8 affine state forms (batch rows, width generators) around an approach state."""
    centre = np.array([-1.0, 0.2, 0.1, 0.4, 0.3, -0.1, 0.05, 0.2])
    return [
        af.Affine(centre[i] + rng.normal(0, 0.1, batch), rng.normal(0, 0.05, (batch, width)),
                  np.full(batch, 0.01))
        for i in range(8)
    ]  # fmt: skip


def test_compiled_dynamics_enclose_the_plant_and_its_time_derivative() -> None:
    """CompiledRhs (the traced state_derivative) contains f(x, u) and J(x) t at sample points."""
    from shield.runtime.compiled_rhs import CompiledRhs

    params = load_vehicle()
    dynamics = BlueROVDynamics(params)
    rng = np.random.default_rng(3)
    batch, width = 3, 5
    state = random_state_forms(rng, batch, width)
    tangent = [
        af.Affine(rng.normal(0, 0.5, batch), rng.normal(0, 0.1, (batch, width)),
                  np.full(batch, 0.02))
        for _ in range(8)
    ]  # fmt: skip
    control = [af.Affine.constant(rng.uniform(-1, 1, batch), width) for _ in range(4)]
    plain = CompiledRhs(dynamics.rhs, 8, 4)(state + control)
    dual = CompiledRhs(dynamics.rhs, 8, 4, dual=True)(state + tangent + control)
    eps = rng.uniform(-1, 1, size=(500, width))
    for b in range(batch):
        x = np.stack([s.c[b] + eps @ s.g[b] + rng.uniform(-1, 1, 500) * s.r[b] for s in state], 1)
        t = np.stack([v.c[b] + eps @ v.g[b] + rng.uniform(-1, 1, 500) * v.r[b] for v in tangent], 1)
        u = np.tile([k.c[b] for k in control], (500, 1))
        f = np.stack(dynamics.rhs(list(x.T), list(u.T)), axis=1)
        step = 1e-6
        ahead = np.stack(dynamics.rhs(list((x + step * t).T), list(u.T)), axis=1)
        behind = np.stack(dynamics.rhs(list((x - step * t).T), list(u.T)), axis=1)
        jt = (ahead - behind) / (2 * step)  # central difference: error ~1e-10 here
        for i in range(8):
            centre_f = plain[i].c[b] + eps @ plain[i].g[b]
            assert np.all(np.abs(f[:, i] - centre_f) <= plain[i].r[b] + 1e-12), i
            centre_d = dual[i].c[b] + eps @ dual[i].g[b]
            assert np.all(np.abs(jt[:, i] - centre_d) <= dual[i].r[b] + 1e-6), i


def test_safe_set_property_batched_check_agrees_with_the_per_piece_check() -> None:
    from shield.reach.properties import SafeSetProperty, StepEnclosure

    cage = load_cage()
    batched = CageCollisionCheck(cage)

    class OneByOne:  # the same hook without check_batch
        def check(self, lo, hi):
            return batched.check(lo, hi)

    rng = np.random.default_rng(8)
    centre = rng.uniform([-1.0, -0.5, -0.3, -0.5, 0, 0, 0, 0], [0.6, 0.5, 0.3, 0.5, 0, 0, 0, 0],
                         size=(40, 3, 8))  # fmt: skip
    half = rng.uniform(0.0, 0.15, size=(40, 3, 8))
    enclosure = StepEnclosure(1, centre[:, -1], centre[:, -1], centre - half, centre + half)
    fast = SafeSetProperty(batched).proven(enclosure)
    slow = SafeSetProperty(OneByOne()).proven(enclosure)
    np.testing.assert_array_equal(fast, slow)
    assert fast.any() and not fast.all()  # both kinds of boxes are in the sample
    times, states = np.zeros(3), centre
    np.testing.assert_array_equal(
        SafeSetProperty(batched).margin_violated(times, states, np.zeros(3, int)),
        SafeSetProperty(OneByOne()).margin_violated(times, states, np.zeros(3, int)),
    )


def test_split_box_pieces_cover_the_box_and_candidates_need_every_piece() -> None:
    from shield.runtime.decision import split_box

    lo, hi = np.zeros(8), np.arange(1.0, 9.0)
    piece_lo, piece_hi = split_box(lo, hi, (3, 7))
    assert piece_lo.shape == (4, 8)
    points = np.random.default_rng(4).uniform(lo, hi, size=(2000, 8))
    inside = np.all((points[:, None] >= piece_lo) & (points[:, None] <= piece_hi), axis=2)
    assert np.all(inside.any(axis=1))  # every point of the box lies in some piece
    np.testing.assert_allclose(np.prod(piece_hi - piece_lo, axis=1).sum(), np.prod(hi - lo))
    # with pieces, the shield still verifies a far-away back-off and reports one hull per step
    shield = Shield(dataclasses.replace(load_shield_settings(), split_dims=(3,)))
    centre = np.array([-1.6, 0.25, 0.05, 0.15, 0.25, 0.0, 0.0, 0.05])
    first, fallbacks, _backups = shield.check_candidates(centre - HALF, centre + HALF, None)
    assert first is None and fallbacks[0][2].verified
    assert fallbacks[0][2].lower.shape == (10, 8)
