"""The safe expression parser: values, precedence, errors (never eval)."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shield.reach.expressions import (
    ExpressionError,
    compile_constraint,
    compile_expression,
)

NUMPY = types.SimpleNamespace(
    sin=np.sin,
    cos=np.cos,
    exp=np.exp,
    log=np.log,
    sqrt=np.sqrt,
    tanh=np.tanh,
    power=np.power,
    reciprocal=lambda x: 1.0 / x,
)


def value(text: str, **env: float) -> float:
    return float(compile_expression(text, list(env))(env, NUMPY))


def test_precedence_and_associativity() -> None:
    assert value("1 + 2 * 3") == 7.0
    assert value("(1 + 2) * 3") == 9.0
    assert value("8 / 2 / 2") == 2.0
    assert value("2 - 3 - 4") == -5.0
    assert value("-x^2", x=3.0) == -9.0
    assert value("2^3^1") == 8.0
    assert value("1e-4 * x", x=2.0) == pytest.approx(2e-4)


def test_spec_dynamics_expressions() -> None:
    env = {"x0": 0.3, "x1": -0.7, "x2": 0.5, "u": 1.5, "a_ego": 0.2, "v_ego": 30.0}
    assert value("u*x1^2 - x0", **env) == pytest.approx(1.5 * 0.49 - 0.3)
    assert value("-x0 + 0.1*sin(x2)", **env) == pytest.approx(-0.3 + 0.1 * math.sin(0.5))
    assert value("2*u - 2*a_ego - 0.0001*v_ego^2", **env) == pytest.approx(3 - 0.4 - 0.09)
    assert value("tan(x2) + exp(x0) - log(u) + sqrt(u) + tanh(x1)", **env) == pytest.approx(
        math.tan(0.5) + math.exp(0.3) - math.log(1.5) + math.sqrt(1.5) + math.tanh(-0.7)
    )
    assert value("x0 / x1", **env) == pytest.approx(0.3 / -0.7)


def test_works_on_arrays() -> None:
    x = np.linspace(-1, 1, 5)
    fn = compile_expression("x^2 - 3*x", ["x"])
    np.testing.assert_allclose(fn({"x": x}, NUMPY), x**2 - 3 * x)


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("x +", "end of expression"),
        ("x ** 2", "unexpected '*'"),
        ("y + 1", "unknown name(s) y"),
        ("foo(x)", "unsupported function 'foo'"),
        ("__import__('os')", "unexpected character"),
        ("__import__(x)", "unsupported function '__import__'"),
        ("x ^ 0.5", "non-negative integer"),
        ("x ^ y", "non-negative integer"),
        ("x; 1", "unexpected character"),
        ("(x", "unexpected end"),
        ("(x))", "unexpected ')' after"),
        ("x / 0", "division by the constant zero"),
        ("", "non-empty"),
    ],
)
def test_bad_expressions_name_the_problem(text: str, fragment: str) -> None:
    with pytest.raises(ExpressionError, match=None) as info:
        compile_expression(text, ["x"])
    assert fragment in str(info.value)


def test_constraints_normalise_to_g_nonnegative() -> None:
    ge = compile_constraint("x - 10 - 1.4*v >= 0", ["x", "v"])
    le = compile_constraint("x <= 2*v", ["x", "v"])
    env = {"x": 60.0, "v": 30.0}
    assert ge.g(env, NUMPY) == pytest.approx(60 - 10 - 42)
    assert le.g(env, NUMPY) == pytest.approx(60 - 60)
    with pytest.raises(ExpressionError, match="exactly one"):
        compile_constraint("x > 0", ["x"])


@settings(max_examples=60, deadline=None)
@given(
    a=st.floats(-10, 10),
    b=st.floats(-10, 10),
    c=st.floats(0.5, 10),
    k=st.integers(0, 4),
)
def test_matches_python_arithmetic(a: float, b: float, c: float, k: int) -> None:
    text = f"(a - b) * c ^ {k} + a / c - -b"
    assert value(text, a=a, b=b, c=c) == pytest.approx((a - b) * c**k + a / c + b, abs=1e-9)
