"""The plant's right-hand side traced once and evaluated level by level on affine forms.

`state_derivative` (shield.plant.dynamics, the ONE definition of the dynamics) is run once on
tracing values: sums and products by constants become affine combinations of graph nodes,
while sin, cos, signed_square, abs and products of two non-constant values become nodes.
Evaluating the graph then costs a few stacked operations per LEVEL instead of a few per
operation: the arguments of all nodes of a level are one matrix product over the forms
computed so far, and each kind of node is applied once to all of them (shield.reach.
affine_form's functions on a stacked batch). With `dual=True` the traced function is the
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
from shield.reach.affine_form import Affine, Dual, absolute, make_dual_ops, multiply
from shield.reach.affine_form import signed_square as affine_signed_square
from shield.reach.affine_form import sin_cos as affine_sin_cos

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


class _Combination:
    """Rows of affine combinations over the first `width` nodes, as dense matrices."""

    def __init__(self, lins: list[_Lin], width: int) -> None:
        self.coeff = np.zeros((len(lins), width))
        self.error = np.zeros((len(lins), width))
        self.const = np.array([lin.const for lin in lins])
        self.const_err = np.array([lin.const_err for lin in lins])
        for i, lin in enumerate(lins):
            for j, (c, e) in lin.terms.items():
                self.coeff[i, j], self.error[i, j] = c, e
        self.abs_coeff = np.abs(self.coeff)
        used = (self.coeff != 0) | (self.error != 0)
        self.terms = int(max(1, used.sum(axis=1).max(initial=0) + 1))

    def apply(self, c: np.ndarray, g: np.ndarray, r: np.ndarray, mag: np.ndarray):
        """Forms (K, B) of the rows from node forms c (N, B), g (N, B, W), r (N, B);
        mag (N, B) >= |c| + sum |g| + r of each node."""
        n, batch, width = g.shape
        new_c = self.coeff @ c + self.const[:, None]
        new_g = (self.coeff @ g.reshape(n, batch * width)).reshape(-1, batch, width)
        # rounding of the products and sums: |A| mag bounds every term's magnitude
        rounding_error = rounding.accumulated_error(
            self.abs_coeff @ mag + np.abs(self.const)[:, None], self.terms, width + 1
        )
        new_r = rounding.sum_up(
            rounding.inflate_nonneg(self.abs_coeff @ r, self.terms),
            rounding.inflate_nonneg(self.error @ mag, self.terms),
            self.const_err[:, None],
            rounding_error,
        )
        return new_c, new_g, new_r


def _flat(c: np.ndarray, g: np.ndarray, r: np.ndarray) -> Affine:
    return Affine(c.reshape(-1), g.reshape(-1, g.shape[-1]), r.reshape(-1))


class CompiledRhs:
    """rhs(state, control, ops) traced once; call(inputs) -> outputs as Affines.

    plain: inputs = n states + m controls, outputs the n derivatives.
    dual=True: inputs = n states + n tangents + m controls (held: zero tangent), outputs
    the n derivatives' time derivatives J(state) tangent (zero outputs as exact zeros).
    """

    def __init__(self, rhs: Callable, n_states: int, n_controls: int, dual: bool = False):
        tracer = _Tracer()
        ops = _Ops(tracer)
        x = [tracer.input() for _ in range(n_states)]
        if dual:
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
        self._levels = self._schedule(tracer.nodes, outputs)
        self._outputs = _Combination(outputs, len(tracer.nodes))
        self._n_nodes = len(tracer.nodes)

    def _schedule(self, nodes, outputs):
        """Per level: (node ids, kinds, argument combination over all nodes)."""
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
            if kind == "input":
                depth[j] = 0
            else:
                depth[j] = 1 + max((depth[k] for a in args for k in a.terms), default=0)
        levels = []
        for level in range(1, max(depth.values(), default=0) + 1):
            ids = [j for j in sorted(needed) if depth[j] == level]
            if not ids:
                continue
            args = [arg for j in ids for arg in nodes[j][1]]
            # argument rows of each node in `args`, grouped by kind
            position, groups = 0, {}
            for j in ids:
                kind = "trig" if nodes[j][0] in ("sin", "cos") else nodes[j][0]
                width = len(nodes[j][1])
                entry = groups.setdefault(kind, ([], [[] for _ in range(width)]))
                entry[0].append(j)
                for w in range(width):
                    entry[1][w].append(position + w)
                position += width
            grouped = []
            for kind, (node_ids, rows) in groups.items():
                arrays = tuple(np.array(rw) for rw in rows)
                if kind == "trig":  # sin and cos share one evaluation: rows say which is cos
                    arrays += (np.array([nodes[j][0] == "cos" for j in node_ids]),)
                grouped.append((kind, np.array(node_ids), arrays))
            levels.append((np.array(ids), grouped, _Combination(args, len(nodes))))
        return levels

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
        n_in, batch = c_in.shape
        width = g_in.shape[-1]
        c = np.zeros((self._n_nodes, batch))
        g = np.zeros((self._n_nodes, batch, width))
        r = np.zeros((self._n_nodes, batch))
        c[:n_in], g[:n_in], r[:n_in] = c_in, g_in, r_in
        mag = rounding.sum_up(np.abs(c), rounding.abs_sum_up(g), r)
        for ids, groups, combination in self._levels:
            a_c, a_g, a_r = combination.apply(c, g, r, mag)
            for kind, node_ids, rows in groups:
                form = self._apply(kind, rows, a_c, a_g, a_r)
                k = node_ids.size
                c[node_ids] = form.c.reshape(k, batch)
                g[node_ids] = form.g.reshape(k, batch, width)
                r[node_ids] = form.r.reshape(k, batch)
            mag[ids] = rounding.sum_up(np.abs(c[ids]), rounding.abs_sum_up(g[ids]), r[ids])
        return self._outputs.apply(c, g, r, mag)

    @staticmethod
    def _apply(kind: str, rows: tuple[np.ndarray, ...], a_c, a_g, a_r) -> Affine:
        """One kind of node on its argument rows (stacked: one call for all of them)."""
        if kind == "mul":
            left, right = rows
            return multiply(_flat(a_c[left], a_g[left], a_r[left]),
                            _flat(a_c[right], a_g[right], a_r[right]))  # fmt: skip
        arg = _flat(a_c[rows[0]], a_g[rows[0]], a_r[rows[0]])
        if kind == "trig":
            sine, cosine = affine_sin_cos(arg)
            is_cos = np.repeat(rows[1], a_c.shape[1])  # per flattened (node, row)
            return Affine(
                np.where(is_cos, cosine.c, sine.c),
                np.where(is_cos[:, None], cosine.g, sine.g),
                np.where(is_cos, cosine.r, sine.r),
            )
        if kind == "ss":
            return affine_signed_square(arg)
        return absolute(arg)
