"""The plant's right-hand side traced once and evaluated level by level on affine forms.

`state_derivative` (shield.plant.dynamics, the ONE definition of the dynamics) is run once on
tracing values: sums and products by constants become affine combinations of graph nodes,
while sin, cos, signed_square, abs and products of two non-constant values become nodes.
Evaluating the graph then costs a few stacked operations per LEVEL instead of a few per
operation: the arguments of all nodes of a level are one matrix product over the forms
computed so far, and the level's nodes, renumbered so that each level is one contiguous
block ordered by kind, are evaluated together (shield.runtime.compiled_levels: one wide pass
for the generators of every node, the per-kind scalars on small arrays; the same bounds as
shield.reach.affine_form's functions). Node forms live in ONE array (nodes, rows, 1 +
generators), centre in column 0, so a level reads its arguments with one matrix product and
writes its results in place. With `dual=True` the traced function is the
forward derivative (value, tangent) -> J(value) tangent (affine_form.Dual over the tracer).

Rounding: a combination's coefficients are computed at trace time in floating point; each
carries an absolute error bound (shield.reach.rounding), and an evaluation adds
sum |error_j| |form_j| plus the rounding of its own matrix products to the remainder.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from shield.reach import rounding
from shield.reach.affine_form import Affine, Dual, make_dual_ops
from shield.runtime.compiled_levels import KINDS, Combination, Level, abs_tail_total

__all__ = ["CompiledRhs"]

_SCALARS = (int, float, np.floating)


def _err(value: float) -> float:
    """Bound of the error of ONE rounded operation that gave `value`."""
    return float(rounding.single_op_error(abs(value), 1))


class _Lin:
    """sum_j coeff_j node_j + const, with error bounds: terms {node: (coeff, err)}."""

    __slots__ = ("terms", "const", "const_err", "tracer")

    def __init__(self, tracer, terms, const=0.0, const_err=0.0) -> None:
        self.tracer, self.terms, self.const, self.const_err = tracer, terms, const, const_err

    def _scaled(self, k: float, k_err: float = 0.0) -> _Lin:
        def scale(c: float, e: float) -> tuple[float, float]:
            v = k * c
            bound = rounding.sum_up(abs(k) * e, k_err * abs(c), k_err * e, _err(v))
            return v, float(rounding.up(bound))

        terms = {j: scale(c, e) for j, (c, e) in self.terms.items()}
        const, const_err = scale(self.const, self.const_err)
        return _Lin(self.tracer, terms, const, const_err)

    def __add__(self, other: Any) -> _Lin:
        if isinstance(other, _SCALARS):
            v = self.const + float(other)
            return _Lin(self.tracer, self.terms, v, float(rounding.add_up(self.const_err, _err(v))))
        terms = dict(self.terms)
        for j, (c, e) in other.terms.items():
            if j in terms:
                c0, e0 = terms[j]
                v = c0 + c
                terms[j] = (v, float(rounding.sum_up(e0, e, _err(v))))
            else:
                terms[j] = (c, e)
        v = self.const + other.const
        const_err = float(rounding.sum_up(self.const_err, other.const_err, _err(v)))
        return _Lin(self.tracer, terms, v, const_err)

    __radd__ = __add__

    def __neg__(self) -> _Lin:
        terms = {j: (-c, e) for j, (c, e) in self.terms.items()}
        return _Lin(self.tracer, terms, -self.const, self.const_err)

    def __sub__(self, other: Any) -> _Lin:
        return self + (-other)

    def __rsub__(self, other: Any) -> _Lin:
        return (-self) + other

    def __mul__(self, other: Any) -> _Lin:
        if isinstance(other, _SCALARS):
            return self._scaled(float(other))
        if not other.terms:
            return self._scaled(other.const, other.const_err)
        if not self.terms:
            return other._scaled(self.const, self.const_err)
        return self.tracer.node("mul", self, other)

    __rmul__ = __mul__


class _Tracer:
    def __init__(self) -> None:
        self.nodes: list[tuple[str, tuple[_Lin, ...]]] = []
        self._seen: dict[tuple, _Lin] = {}  # the same function of the same value: one node

    def node(self, kind: str, *args: _Lin) -> _Lin:
        key = (kind, *(id(a) for a in args))
        if kind != "input" and key in self._seen:
            return self._seen[key]
        self.nodes.append((kind, args))
        out = _Lin(self, {len(self.nodes) - 1: (1.0, 0.0)})
        if kind != "input":
            self._seen[key] = out
        return out

    def input(self) -> _Lin:
        return self.node("input")


class _Ops:
    def __init__(self, tracer: _Tracer) -> None:
        self.sin = lambda a: tracer.node("sin", a)
        self.cos = lambda a: tracer.node("cos", a)
        self.signed_square = lambda a: tracer.node("ss", a)
        self.abs = lambda a: tracer.node("abs", a)
        self.sign = lambda a: tracer.node("sign", a)


def _lin(tracer: _Tracer, value: Any) -> _Lin:
    """A traced output (a constant becomes a constant combination; None an exact zero)."""
    if isinstance(value, _Lin):
        return value
    return _Lin(tracer, {}, 0.0 if value is None else float(value))


def _jet_outputs(rhs: Callable, x: list, u: list, ops: _Ops, order: int, tracer: _Tracer):
    """The time derivatives x', x'' (order 2) and x''' (order 3) of x' = rhs(x, u), u held:
    x'  = f(x),  x'' = J(x) f(x)  (forward mode: f on Dual(x, f)),
    x''' = d/dt x'' = J(x) x'' + f''(x)[f, f]  (f on the hyper-dual
           Dual(Dual(x, f), Dual(f, x'')): its derivative of the derivative)."""
    first = [_lin(tracer, v) for v in rhs(x, u, ops)]
    dual_ops = make_dual_ops(ops)
    held = [Dual(a, None) for a in u]
    duals = rhs([Dual(a, b) for a, b in zip(x, first, strict=True)], held, dual_ops)
    second = [_lin(tracer, d.d if isinstance(d, Dual) else None) for d in duals]
    if order == 2:
        return first + second
    hyper_ops = make_dual_ops(dual_ops)
    state = [Dual(Dual(a, b), Dual(b, c)) for a, b, c in zip(x, first, second, strict=True)]
    hyper = rhs(state, [Dual(k, None) for k in held], hyper_ops)
    third = []
    for d in hyper:
        inner = d.d if isinstance(d, Dual) else None
        third.append(_lin(tracer, inner.d if isinstance(inner, Dual) else None))
    return first + second + third


class CompiledRhs:
    """rhs(state, control, ops) traced once; call(inputs) -> outputs as Affines.

    plain: inputs = n states + m controls, outputs the n derivatives.
    dual=True: inputs = n states + n tangents + m controls (held: zero tangent), outputs
    the n derivatives' time derivatives J(state) tangent (zero outputs as exact zeros).
    jet=2 / 3: inputs = n states + m controls (held), outputs x', x'' (and x''') of the
    solution through the state, n each (see _jet_outputs).
    """

    def __init__(
        self, rhs: Callable, n_states: int, n_controls: int, dual: bool = False, jet: int = 0
    ):
        tracer = _Tracer()
        ops = _Ops(tracer)
        x = [tracer.input() for _ in range(n_states)]
        if jet:
            u = [tracer.input() for _ in range(n_controls)]
            outputs = _jet_outputs(rhs, x, u, ops, jet, tracer)
        elif dual:
            t = [tracer.input() for _ in range(n_states)]
            u = [tracer.input() for _ in range(n_controls)]
            duals = rhs([Dual(a, b) for a, b in zip(x, t, strict=True)],
                        [Dual(a, None) for a in u], make_dual_ops(ops))  # fmt: skip
            zero = _Lin(tracer, {})
            outputs = [d.d if isinstance(d, Dual) and d.d is not None else zero for d in duals]
        else:
            u = [tracer.input() for _ in range(n_controls)]
            outputs = [v if isinstance(v, _Lin) else _Lin(tracer, {}, float(v)) for v in
                       rhs(x, u, ops)]  # fmt: skip
        self.n_inputs = sum(1 for kind, _ in tracer.nodes if kind == "input")
        self._levels, self._outputs, self._n_nodes = _schedule(tracer.nodes, outputs, self.n_inputs)

    def __call__(self, inputs: list[Affine]) -> list[Affine]:
        """inputs: forms (B,) sharing W generators -> output forms."""
        o_c, o_g, o_r = self.stacked(
            np.stack([f.c for f in inputs]),
            np.stack([f.g for f in inputs]),
            np.stack([f.r for f in inputs]),
        )
        return [Affine(o_c[i], o_g[i], o_r[i]) for i in range(o_c.shape[0])]

    def stacked(self, c_in: np.ndarray, g_in: np.ndarray, r_in: np.ndarray):
        """Inputs stacked: c (n_in, B), g (n_in, B, W), r (n_in, B) -> outputs, same layout."""
        return self.evaluate((c_in, g_in, r_in))

    def evaluate(self, *parts: tuple[np.ndarray, np.ndarray, np.ndarray]):
        """stacked() of the parts' forms (c (k, B), g (k, B, W), r (k, B) each) concatenated
        along their first axis (written straight into the node array: no concatenation)."""
        batch, width = parts[0][1].shape[1:]
        G = np.empty((self._n_nodes, batch, width + 1))  # every node is written before use
        RM = np.empty((self._n_nodes, 2, batch))
        n_in = 0
        for c_part, g_part, r_part in parts:
            k = c_part.shape[0]
            G[n_in : n_in + k, :, 0], G[n_in : n_in + k, :, 1:] = c_part, g_part
            RM[n_in : n_in + k, 0] = r_part
            n_in += k
        inputs = G[:n_in]
        # magnitude |c| + sum |g| + r (W + 2 roundings)
        RM[:n_in, 1] = rounding.inflate_nonneg(
            np.abs(inputs[:, :, 0]) + abs_tail_total(inputs) + RM[:n_in, 0],
            width + 2,
        )
        for level in self._levels:
            level.evaluate(G, RM)
        forms, r = self._outputs.apply(G, RM)
        return forms[..., 0], forms[..., 1:], r


def _combination(lins: list[_Lin], new_id: dict[int, int], width: int) -> Combination:
    """The rows `lins` over the renumbered nodes (new_id: old node -> new node)."""
    coeff = np.zeros((len(lins), width))
    error = np.zeros((len(lins), width))
    for i, lin in enumerate(lins):
        for j, (c, e) in lin.terms.items():
            coeff[i, new_id[j]], error[i, new_id[j]] = c, e
    return Combination(coeff, error, [lin.const for lin in lins],
                       [lin.const_err for lin in lins])  # fmt: skip


def _schedule(nodes, outputs, n_inputs: int):
    """(levels, output combination, node count): the nodes the outputs need, renumbered
    inputs first, then level by level (a node's level: 1 + the deepest of its arguments),
    within a level by kind (compiled_levels.KINDS: products first)."""
    needed: set[int] = set()
    stack = [j for lin in outputs for j in lin.terms]
    while stack:
        j = stack.pop()
        if j in needed:
            continue
        needed.add(j)
        stack.extend(k for arg in nodes[j][1] for k in arg.terms)
    depth: dict[int, int] = {}
    for j, (kind, args) in enumerate(nodes):
        depth[j] = 0 if kind == "input" else 1 + max(
            (depth[k] for a in args for k in a.terms), default=0)  # fmt: skip
    new_id = {j: j for j in range(n_inputs)}  # inputs come first, in order
    levels = []
    for level in range(1, max(depth.values(), default=0) + 1):
        ids = [j for j in sorted(needed) if depth[j] == level]
        if not ids:
            continue
        kind_of = {j: "trig" if nodes[j][0] in ("sin", "cos") else nodes[j][0] for j in ids}
        ids.sort(key=lambda j: KINDS.index(kind_of[j]))
        start = len(new_id)
        for j in ids:
            new_id[j] = len(new_id)
        # argument rows: every node's (first) argument, then the products' second ones
        args = [nodes[j][1][0] for j in ids] + [nodes[j][1][1] for j in ids if kind_of[j] == "mul"]
        counts = {kind: sum(1 for j in ids if kind_of[j] == kind) for kind in KINDS}
        is_cos = np.array([nodes[j][0] == "cos" for j in ids if kind_of[j] == "trig"], dtype=bool)
        levels.append(Level(start, counts, is_cos, _combination(args, new_id, start)))
    return levels, _combination(list(outputs), new_id, len(new_id)), len(new_id)
