"""Lean affine forms (first-order models) for the shield's fast reach (runtime/fast_reach.py).

An `Affine` holds, for a batch of B rows, ONE scalar quantity

    value = c + g . eps + [-r, r],     eps in [-1, 1]^G shared by every Affine of a row,

with c (B,), g (B, G), r (B,) >= 0. It is a degree-1 Taylor model whose variables are all
"symbols", kept in plain arrays so that one operation costs a handful of numpy calls: the
BlueROV2 right-hand side (shield.plant.dynamics.state_derivative, the ONE definition of the
dynamics) runs on it through `AFFINE_OPS`, about 10x faster than on general Taylor models.

Nonlinear operations linearise at the centre and bound the rest into r:
- product: a b = ca cb + ca Lb + cb La + (La + ra)(Lb + rb) - La Lb ... , the non-affine
  part bounded by (|La| + ra)(|Lb| + rb) + ra |cb| + rb |ca| (|La| = sum |g_a|);
- sin, cos: f(m + d) = f(m) + f'(m) d + R, |R| <= rho^2 / 2 (|f''| <= 1), rho the radius;
- signed_square x|x|: f' = 2|x| is 2-Lipschitz, so |R| <= rho^2; without a sign change
  R = +-d^2 in [0, rho^2] exactly (half of it moves into the centre);
- abs: the min-range linearisation |x| in alpha x + [0, M] over [m - rho, m + rho].
`Dual` carries (value, time derivative) pairs of Affines: evaluating the right-hand side on
Dual(x, f(x)) gives f(x) and its time derivative J(x) f(x) = x'' (forward-mode differentiation
through the same ops), which the integrator needs for its second-order term.

Rounding: every computed coefficient's error goes into r through shield.reach.rounding
(single_op_error / accumulated_error for coefficients, up / mul_up / sum_up for radii,
libm_enclosure for sin and cos values).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shield.reach import rounding

__all__ = [
    "AFFINE_OPS",
    "DUAL_OPS",
    "Affine",
    "Dual",
    "clip_unit",
    "make_dual_ops",
    "sign",
    "sin_cos",
]


def _clip(x, lo, hi) -> np.ndarray:
    """np.clip(x, lo, hi) for lo <= hi (the same values, NaN included) in two cheap ufunc
    calls (np.clip's dispatch costs several times more on the small arrays here)."""
    return np.minimum(np.maximum(x, lo), hi)


def _libm_error(values: np.ndarray) -> np.ndarray:
    """Upper bound of |true - computed| for a libm value (see rounding.libm_enclosure)."""
    lo, hi = rounding.libm_enclosure(values)
    return np.maximum(rounding.up(hi - values), rounding.up(values - lo))


class Affine:
    """c (B,) + g (B, G) . eps + [-r, r] (see the module docstring). Treat as immutable."""

    __slots__ = ("c", "g", "r", "_rho", "_trig")

    def __init__(self, c: np.ndarray, g: np.ndarray, r: np.ndarray) -> None:
        self.c, self.g, self.r = c, g, r
        self._rho = None  # caches (forms are immutable): radius, (sin, cos) of this form
        self._trig = None

    # -- construction and bounds -----------------------------------------------------------
    @classmethod
    def constant(cls, values: np.ndarray, n_generators: int) -> Affine:
        """Exact constants (B,) with no generators in use."""
        values = np.asarray(values, dtype=np.float64)
        return cls(values.copy(), np.zeros(values.shape + (n_generators,)), np.zeros(values.shape))

    def radius(self) -> np.ndarray:
        """Upper bound of |value - c| (B,)."""
        if self._rho is None:
            self._rho = rounding.add_up(rounding.abs_sum_up(self.g), self.r)
        return self._rho

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Sound (lo, hi), each (B,)."""
        rho = self.radius()
        return rounding.add_down(self.c, -rho), rounding.add_up(self.c, rho)

    def _with_error(self, c: np.ndarray, g: np.ndarray, r: np.ndarray) -> Affine:
        """New form whose coefficients each came from ONE rounded operation."""
        error = rounding.single_op_error(np.abs(c) + np.abs(g).sum(axis=-1), g.shape[-1] + 1)
        return Affine(c, g, rounding.add_up(r, error))

    # -- arithmetic ------------------------------------------------------------------------
    def __add__(self, other: Any) -> Affine:
        if isinstance(other, Affine):
            return self._with_error(
                self.c + other.c, self.g + other.g, rounding.add_up(self.r, other.r)
            )
        if isinstance(other, Dual):
            return NotImplemented
        return self._with_error(self.c + other, self.g, self.r)

    __radd__ = __add__

    def __neg__(self) -> Affine:
        return Affine(-self.c, -self.g, self.r)

    def __sub__(self, other: Any) -> Affine:
        if isinstance(other, Affine):
            return self._with_error(
                self.c - other.c, self.g - other.g, rounding.add_up(self.r, other.r)
            )
        if isinstance(other, Dual):
            return NotImplemented
        return self._with_error(self.c - other, self.g, self.r)

    def __rsub__(self, other: Any) -> Affine:
        return (-self) + other

    def __mul__(self, other: Any) -> Affine:
        if isinstance(other, Affine):
            return multiply(self, other)
        if isinstance(other, Dual):
            return NotImplemented
        k = np.asarray(other, dtype=np.float64)
        kg = self.g * (k[..., None] if k.ndim else k)
        return self._with_error(self.c * k, kg, rounding.mul_up(np.abs(k), self.r))

    __rmul__ = __mul__


def multiply(a: Affine, b: Affine) -> Affine:
    """a * b (see the module docstring for the bound of the non-affine part)."""
    # radii (cached per form): rho >= sum |g| + r bounds both the linear parts and the rest
    rho_a, rho_b = a.radius(), b.radius()
    abs_ca, abs_cb = np.abs(a.c), np.abs(b.c)
    c = a.c * b.c
    g = a.c[:, None] * b.g + b.c[:, None] * a.g
    # coefficient errors: g_i = ca gb_i + cb ga_i (two products, one sum); c one product
    error = rounding.accumulated_error(
        abs_ca * rho_b + abs_cb * rho_a + np.abs(c), 2, g.shape[-1] + 1
    )
    nonlinear = rounding.sum_up(
        rounding.mul_up(rho_a, rho_b),
        rounding.mul_up(a.r, abs_cb),
        rounding.mul_up(b.r, abs_ca),
    )
    return Affine(c, g, rounding.add_up(nonlinear, error))


def _linearised(
    a: Affine, value: np.ndarray, slope: np.ndarray, value_err: np.ndarray, slope_err, rest
) -> Affine:
    """value + slope (x - m) + [-rest, rest] for x = a, with the errors of value and slope."""
    rho = a.radius()
    g = slope[:, None] * a.g
    error = rounding.single_op_error(np.abs(value) + np.abs(g).sum(axis=-1), g.shape[-1] + 1)
    r = rounding.sum_up(
        rounding.mul_up(np.abs(slope), a.r),
        rest,
        value_err,
        rounding.mul_up(slope_err, rho),
        error,
    )
    return Affine(np.asarray(value, dtype=np.float64), g, r)


def sin_cos(a: Affine) -> tuple[Affine, Affine]:
    """(sin a, cos a): f(m) + f'(m) (x - m) + R, |R| <= rho^2 / 2 (|f''| <= 1); computed
    once per form (the dynamics take both of the same yaw)."""
    if a._trig is None:
        rho = a.radius()
        s, c = np.sin(a.c), np.cos(a.c)
        s_err, c_err = _libm_error(s), _libm_error(c)
        rest = np.minimum(rounding.mul_up(0.5, rounding.mul_up(rho, rho)), 2.0)
        a._trig = (
            _linearised(a, s, c, s_err, c_err, rest),
            _linearised(a, c, -s, c_err, s_err, rest),
        )
    return a._trig


def sin(a: Affine) -> Affine:
    """sin(a) (see sin_cos)."""
    return sin_cos(a)[0]


def cos(a: Affine) -> Affine:
    """cos(a) (see sin_cos)."""
    return sin_cos(a)[1]


def signed_square(a: Affine) -> Affine:
    """a |a|: m|m| + 2|m| (x - m) + R; R in [0, rho^2] (sign kept: x^2) or |R| <= rho^2."""
    m = a.c
    rho = a.radius()
    rho2 = rounding.mul_up(rho, rho)
    same_sign = np.abs(m) >= rho
    sign = np.sign(m)
    # same sign: R = sign d^2, d^2 in [0, rho^2] -> centre + sign rho^2/2, radius rho^2/2
    half = rounding.mul_up(0.5, rho2)
    value = m * np.abs(m) + np.where(same_sign, sign * half, 0.0)
    # value: one product and (same sign) one sum, each rounded once
    value_err = rounding.single_op_error(np.abs(m * m) + half, 2)
    rest = np.where(same_sign, half, rho2)
    slope = 2.0 * np.abs(m)  # exact (times two)
    return _linearised(a, value, slope, value_err, 0.0, rest)


def absolute(a: Affine) -> Affine:
    """|a|: +-a without a sign change, else alpha a + [0, M] (min-range linearisation)."""
    m = a.c
    rho = a.radius()
    lo, hi = rounding.add_down(m, -rho), rounding.add_up(m, rho)
    positive, negative = lo >= 0.0, hi <= 0.0
    straddles = ~(positive | negative)
    safe_rho = np.where(straddles, rho, 1.0)
    alpha = np.where(straddles, _clip(m / safe_rho, -1.0, 1.0), np.where(positive, 1.0, -1.0))
    # |x| - alpha x is convex on [lo, hi], 0 at x = 0, largest at an end point
    top = np.maximum(
        rounding.mul_up(-lo, rounding.add_up(1.0, alpha)),
        rounding.mul_up(hi, rounding.sub_up(1.0, alpha)),
    )
    top = np.where(straddles, top, 0.0)
    half = rounding.mul_up(0.5, top)
    value = alpha * m + half
    value_err = rounding.single_op_error(np.abs(alpha * m) + half, 2)
    return _linearised(a, value, alpha, value_err, 0.0, np.where(straddles, half, 0.0))


def clip_unit(a: Affine) -> Affine:
    """sat(a) = clip(a, -1, 1), exact (a itself) where a's bound lies inside [-1, 1].

    Elsewhere the secant of sat over a's range [lo, hi] (slope alpha in [0, 1]) plus the
    range of the error e(x) = sat(x) - alpha x, which is piecewise linear, so its extremes
    over [lo, hi] lie at lo, hi and the break points -1, 1 that fall inside.
    """
    lo, hi = a.bounds()
    inside = (lo >= -1.0) & (hi <= 1.0)
    if np.all(inside):
        return a
    sat_lo, sat_hi = _clip(lo, -1.0, 1.0), _clip(hi, -1.0, 1.0)
    span = np.where(hi > lo, hi - lo, 1.0)
    # any alpha gives a sound result (e is bounded for the alpha computed): keep it in [0, 1]
    alpha = np.where(inside, 1.0, _clip((sat_hi - sat_lo) / span, 0.0, 1.0))
    points = np.empty((4,) + lo.shape)
    points[0], points[1] = lo, hi
    points[2], points[3] = _clip(-1.0, lo, hi), _clip(1.0, lo, hi)
    sat_points = _clip(points, -1.0, 1.0)
    # e(p) = sat(p) - alpha p, rounded outward at every point
    e_hi = rounding.sub_up(sat_points, rounding.mul_down(alpha, points)).max(axis=0)
    e_lo = -rounding.sub_up(rounding.mul_up(alpha, points), sat_points).max(axis=0)
    mid = 0.5 * (e_lo + e_hi)
    rad = np.maximum(rounding.sub_up(e_hi, mid), rounding.sub_up(mid, e_lo))
    # alpha a + mid in one pass: every generator one rounded product, the centre a product
    # and a sum (two roundings: |alpha c| and |alpha c + mid| bound them)
    scaled_c = a.c * alpha
    c = scaled_c + mid
    g = a.g * alpha[:, None]
    error = rounding.single_op_error(
        np.abs(scaled_c) + np.abs(c) + np.abs(g).sum(axis=-1), g.shape[-1] + 2
    )
    r = rounding.sum_up(rounding.mul_up(alpha, a.r), error, rad)
    return Affine(
        np.where(inside, a.c, c),
        np.where(inside[:, None], a.g, g),
        np.where(inside, a.r, r),
    )


def sign(a: Affine) -> Affine:
    """sign(a): exactly 1 where a >= 0, -1 where a <= 0, else [-1, 1] (used only as the
    derivative of |a|, where the value at a = 0 does not matter)."""
    lo, hi = a.bounds()
    c = np.where(lo >= 0.0, 1.0, np.where(hi <= 0.0, -1.0, 0.0))
    r = np.where((lo >= 0.0) | (hi <= 0.0), 0.0, 1.0)
    return Affine(c, np.zeros_like(a.g), r)


class _Ops:
    """ops namespace (TM_OPS-like) for the plant's state_derivative."""

    def __init__(self, **functions: Any) -> None:
        self.__dict__.update(functions)


AFFINE_OPS = _Ops(sin=sin, cos=cos, signed_square=signed_square, abs=absolute, sign=sign)


_SCALARS = (int, float, np.floating, np.ndarray)


class Dual:
    """(value, derivative) with derivative None meaning exactly zero (a held control).

    Works over any value type with +, -, * (Affine, or a tracer); plain numbers and arrays
    are constants.
    """

    __slots__ = ("v", "d")

    def __init__(self, v: Any, d: Any) -> None:
        self.v, self.d = v, d

    def __add__(self, other: Any) -> Dual:
        if isinstance(other, _SCALARS):
            return Dual(self.v + other, self.d)
        o = other if isinstance(other, Dual) else Dual(other, None)
        d = self.d if o.d is None else (o.d if self.d is None else self.d + o.d)
        return Dual(self.v + o.v, d)

    __radd__ = __add__

    def __neg__(self) -> Dual:
        return Dual(-self.v, None if self.d is None else -self.d)

    def __sub__(self, other: Any) -> Dual:
        return self + (-other)

    def __rsub__(self, other: Any) -> Dual:
        return (-self) + other

    def __mul__(self, other: Any) -> Dual:
        if isinstance(other, _SCALARS):
            return Dual(self.v * other, None if self.d is None else self.d * other)
        o = other if isinstance(other, Dual) else Dual(other, None)
        terms = []
        if self.d is not None:
            terms.append(self.d * o.v)
        if o.d is not None:
            terms.append(self.v * o.d)
        d = None if not terms else (terms[0] if len(terms) == 1 else terms[0] + terms[1])
        return Dual(self.v * o.v, d)

    __rmul__ = __mul__


def make_dual_ops(base: Any) -> _Ops:
    """ops for Duals over a value type whose ops are `base` (sin, cos, signed_square, abs):
    d sin a = cos a da, d cos a = -sin a da, d (a|a|) = 2 |a| da; with `base.sign` also
    d |a| = sign(a) da (the derivative almost everywhere: |v(t)| of a C^1 path v is
    absolutely continuous with that derivative, sign(0) anything in [-1, 1])."""

    def dual_sin(a: Dual) -> Dual:
        return Dual(base.sin(a.v), None if a.d is None else base.cos(a.v) * a.d)

    def dual_cos(a: Dual) -> Dual:
        return Dual(base.cos(a.v), None if a.d is None else -(base.sin(a.v) * a.d))

    def dual_signed_square(a: Dual) -> Dual:
        derivative = None if a.d is None else (base.abs(a.v) * a.d) * 2.0
        return Dual(base.signed_square(a.v), derivative)

    functions = dict(sin=dual_sin, cos=dual_cos, signed_square=dual_signed_square)
    if hasattr(base, "sign"):  # Duals of Duals need |a| of a Dual: d|a| = sign(a) da

        def dual_abs(a: Dual) -> Dual:
            return Dual(base.abs(a.v), None if a.d is None else base.sign(a.v) * a.d)

        functions["abs"] = dual_abs
    return _Ops(**functions)


DUAL_OPS = make_dual_ops(AFFINE_OPS)
