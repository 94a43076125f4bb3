"""A small, safe parser for the arithmetic expressions of `rovshield-reach/1` specs.

Grammar (never `eval`; unknown names and functions are rejected when the expression is
compiled, naming the offending token):

    constraint := expr (">=" | "<=") expr
    expr       := term (("+" | "-") term)*
    term       := unary (("*" | "/") unary)*
    unary      := "-" unary | "+" unary | power
    power      := atom ("^" unary)?          (integer exponent: a constant expression)
    atom       := NUMBER | NAME | FUNC "(" expr ")" | "(" expr ")"

The compiled function takes a mapping `name -> value` and an `ops` namespace (TM_OPS or
NUMPY_OPS, contract section 2). Values may be floats, numpy arrays or Taylor models; only
+, -, *, / by constants and `ops.*` are applied to them, so the same compiled expression runs
in simulation and in verification. Division by a non-constant is `x * ops.reciprocal(y)`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "FUNCTIONS",
    "Constraint",
    "ExpressionError",
    "compile_constraint",
    "compile_expression",
    "parse",
]

# Functions a spec may call; "tan" is sin * reciprocal(cos) (TM_OPS has no tan).
FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt", "tanh")

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z_0-9]*)"
    r"|(?P<op>>=|<=|[-+*/^()]))"
)


class ExpressionError(ValueError):
    """An expression that cannot be parsed or compiled; the message names the problem."""


# --- syntax tree: tuples ("num", v) | ("var", name) | ("neg", a) | ("bin", op, a, b) |
# ("pow", a, k) | ("call", func, a)
Node = tuple


def _tokenize(text: str) -> list[tuple[str, str]]:
    tokens: list[tuple[str, str]] = []
    position = 0
    stripped = text.rstrip()
    while position < len(stripped):
        match = _TOKEN.match(stripped, position)
        if match is None or match.end() == position:
            raise ExpressionError(f"unexpected character {stripped[position:][:1]!r} in {text!r}")
        kind = match.lastgroup
        assert kind is not None
        tokens.append((kind, match.group(kind)))
        position = match.end()
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokenize(text)
        self.index = 0

    def peek(self) -> tuple[str, str] | None:
        return self.tokens[self.index] if self.index < len(self.tokens) else None

    def take(self, value: str | None = None) -> tuple[str, str]:
        token = self.peek()
        if token is None:
            raise ExpressionError(f"unexpected end of expression {self.text!r}")
        if value is not None and token[1] != value:
            raise ExpressionError(f"expected {value!r}, found {token[1]!r} in {self.text!r}")
        self.index += 1
        return token

    def at(self, *values: str) -> bool:
        token = self.peek()
        return token is not None and token[0] == "op" and token[1] in values

    def expr(self) -> Node:
        node = self.term()
        while self.at("+", "-"):
            op = self.take()[1]
            node = ("bin", op, node, self.term())
        return node

    def term(self) -> Node:
        node = self.unary()
        while self.at("*", "/"):
            op = self.take()[1]
            node = ("bin", op, node, self.unary())
        return node

    def unary(self) -> Node:
        if self.at("-"):
            self.take()
            return ("neg", self.unary())
        if self.at("+"):
            self.take()
            return self.unary()
        return self.power()

    def power(self) -> Node:
        base = self.atom()
        if self.at("^"):
            self.take()
            exponent = _constant_value(self.unary())
            if exponent is None or exponent != int(exponent) or exponent < 0:
                raise ExpressionError(
                    f"'^' needs a non-negative integer constant exponent in {self.text!r}"
                )
            return ("pow", base, int(exponent))
        return base

    def atom(self) -> Node:
        kind, value = self.take()
        if kind == "num":
            return ("num", float(value))
        if kind == "name":
            if self.at("("):
                if value not in FUNCTIONS:
                    raise ExpressionError(
                        f"unsupported function {value!r} in {self.text!r}; "
                        f"allowed: {', '.join(FUNCTIONS)}"
                    )
                self.take("(")
                argument = self.expr()
                self.take(")")
                return ("call", value, argument)
            return ("var", value)
        if value == "(":
            node = self.expr()
            self.take(")")
            return node
        raise ExpressionError(f"unexpected {value!r} in {self.text!r}")

    def finish(self) -> None:
        token = self.peek()
        if token is not None:
            raise ExpressionError(f"unexpected {token[1]!r} after the end of {self.text!r}")


def _constant_value(node: Node) -> float | None:
    """The value of a constant sub-expression (no names), else None."""
    kind = node[0]
    if kind == "num":
        return node[1]
    if kind == "neg":
        inner = _constant_value(node[1])
        return None if inner is None else -inner
    if kind == "bin":
        a, b = _constant_value(node[2]), _constant_value(node[3])
        if a is None or b is None:
            return None
        if node[1] == "/" and b == 0.0:
            raise ExpressionError("division by zero in a constant expression")
        return {"+": a + b, "-": a - b, "*": a * b, "/": a / b if b else math.nan}[node[1]]
    if kind == "pow":
        a = _constant_value(node[1])
        return None if a is None else a ** node[2]
    return None


def parse(text: str) -> Node:
    """Parse an arithmetic expression into a syntax tree (tuples)."""
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError(f"expression must be a non-empty string, got {text!r}")
    parser = _Parser(text)
    node = parser.expr()
    parser.finish()
    return node


def names_in(node: Node) -> set[str]:
    """The variable names an expression reads."""
    kind = node[0]
    if kind == "var":
        return {node[1]}
    if kind == "num":
        return set()
    if kind == "bin":
        return names_in(node[2]) | names_in(node[3])
    return names_in(node[-1] if kind == "call" else node[1])


Compiled = Callable[[Mapping[str, Any], Any], Any]


def _compile(node: Node) -> Compiled:
    constant = _constant_value(node)
    if constant is not None:
        if not math.isfinite(constant):
            raise ExpressionError("constant expression is not finite")
        return lambda env, ops, c=constant: c
    kind = node[0]
    if kind == "var":
        name = node[1]
        return lambda env, ops: env[name]
    if kind == "neg":
        inner = _compile(node[1])
        return lambda env, ops: -inner(env, ops)
    if kind == "pow":
        base, exponent = _compile(node[1]), node[2]
        if exponent == 0:
            return lambda env, ops: 1.0
        if exponent == 1:
            return base
        return lambda env, ops: ops.power(base(env, ops), exponent)
    if kind == "call":
        return _compile_call(node[1], _compile(node[2]))
    op, left_node, right_node = node[1], node[2], node[3]
    left, right = _compile(left_node), _compile(right_node)
    if op == "+":
        return lambda env, ops: left(env, ops) + right(env, ops)
    if op == "-":
        return lambda env, ops: left(env, ops) - right(env, ops)
    if op == "*":
        left_c, right_c = _constant_value(left_node), _constant_value(right_node)
        # Constant on the left: keep the model on the left so TaylorModel.__mul__ is used.
        if left_c is not None:
            return lambda env, ops: right(env, ops) * left_c
        if right_c is not None:
            return lambda env, ops: left(env, ops) * right_c
        return lambda env, ops: left(env, ops) * right(env, ops)
    divisor = _constant_value(right_node)
    if divisor is not None:
        if divisor == 0.0:
            raise ExpressionError("division by the constant zero")
        # The model is defined in doubles: "a / c" means a * fl(1 / c), like every constant.
        inverse = 1.0 / divisor
        return lambda env, ops: left(env, ops) * inverse
    return lambda env, ops: left(env, ops) * ops.reciprocal(right(env, ops))


def _compile_call(function: str, argument: Compiled) -> Compiled:
    if function == "tan":
        return lambda env, ops: (
            ops.sin(argument(env, ops)) * ops.reciprocal(ops.cos(argument(env, ops)))
        )
    return lambda env, ops: getattr(ops, function)(argument(env, ops))


def compile_expression(text: str, allowed_names: Sequence[str]) -> Compiled:
    """Compile `text` to `fn(env, ops)`; names outside `allowed_names` are an error."""
    node = parse(text)
    unknown = sorted(names_in(node) - set(allowed_names))
    if unknown:
        raise ExpressionError(
            f"unknown name(s) {', '.join(unknown)} in {text!r}; known: {', '.join(allowed_names)}"
        )
    return _compile(node)


@dataclass(frozen=True)
class Constraint:
    """`g(x) >= 0`, normalised from `lhs >= rhs` or `lhs <= rhs`."""

    text: str
    g: Compiled


def _difference(lhs: Compiled, rhs: Compiled) -> Compiled:
    return lambda env, ops: lhs(env, ops) - rhs(env, ops)


def compile_constraint(text: str, allowed_names: Sequence[str]) -> Constraint:
    """Compile `"lhs >= rhs"` or `"lhs <= rhs"` into a Constraint with g = lhs - rhs >= 0."""
    if not isinstance(text, str):
        raise ExpressionError(f"constraint must be a string, got {text!r}")
    for relation in (">=", "<="):
        if text.count(relation) == 1:
            lhs_text, rhs_text = text.split(relation)
            lhs = compile_expression(lhs_text, allowed_names)
            rhs = compile_expression(rhs_text, allowed_names)
            if relation == "<=":
                lhs, rhs = rhs, lhs
            return Constraint(text, _difference(lhs, rhs))
    raise ExpressionError(f"constraint {text!r} needs exactly one '>=' or '<='")
