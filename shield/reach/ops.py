"""Operation namespaces so model code runs on floats, numpy arrays and Taylor models.

Model code (the plant, spec expressions) takes an ``ops`` argument and uses only +, -, *,
/ by constants and ``ops.<name>``; pass ``NUMPY_OPS`` to simulate and ``TM_OPS`` to verify.
Both have the same names: sin, cos, exp, log, sqrt, tanh, sigmoid, reciprocal, power,
signed_square, clip, square.

``TM_OPS`` functions also accept floats / arrays (e.g. a function of a fixed parameter) and
then return the numpy value, exactly as the simulation computes it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.reach import elementary
from shield.reach.products import square as _tm_square
from shield.reach.taylor_model import TaylorModel


@dataclass(frozen=True)
class Ops:
    """A namespace of elementwise functions (see module docstring)."""

    name: str
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    log: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    tanh: Callable[[Any], Any]
    sigmoid: Callable[[Any], Any]
    reciprocal: Callable[[Any], Any]
    power: Callable[[Any, int], Any]
    signed_square: Callable[[Any], Any]
    clip: Callable[[Any, Any, Any], Any]
    square: Callable[[Any], Any]


def _np_sigmoid(x: Any) -> Any:
    # 1 / (1 + exp(-x)) without overflow for large |x|.
    x = np.asarray(x, dtype=np.float64)
    e = np.exp(-np.abs(x))
    out = np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))
    return out if out.ndim else float(out)


def _np_power(x: Any, k: int) -> Any:
    if int(k) != k or k < 0:
        raise ValueError(f"power: exponent must be an integer >= 0, got {k!r}")
    return np.power(x, int(k))


def _np_reciprocal(x: Any) -> Any:
    return 1.0 / x


def _np_signed_square(x: Any) -> Any:
    return x * np.abs(x)


def _np_square(x: Any) -> Any:
    return x * x


NUMPY_OPS = Ops(
    name="numpy",
    sin=np.sin,
    cos=np.cos,
    exp=np.exp,
    log=np.log,
    sqrt=np.sqrt,
    tanh=np.tanh,
    sigmoid=_np_sigmoid,
    reciprocal=_np_reciprocal,
    power=_np_power,
    signed_square=_np_signed_square,
    clip=np.clip,
    square=_np_square,
)


def _dispatch(tm_fn: Callable[..., TaylorModel], np_fn: Callable[..., Any]) -> Callable[..., Any]:
    def fn(x: Any, *args: Any) -> Any:
        if isinstance(x, TaylorModel):
            return tm_fn(x, *args)
        return np_fn(x, *args)

    fn.__name__ = getattr(tm_fn, "__name__", "op")
    fn.__doc__ = tm_fn.__doc__
    return fn


TM_OPS = Ops(
    name="taylor",
    sin=_dispatch(elementary.sin, NUMPY_OPS.sin),
    cos=_dispatch(elementary.cos, NUMPY_OPS.cos),
    exp=_dispatch(elementary.exp, NUMPY_OPS.exp),
    log=_dispatch(elementary.log, NUMPY_OPS.log),
    sqrt=_dispatch(elementary.sqrt, NUMPY_OPS.sqrt),
    tanh=_dispatch(elementary.tanh, NUMPY_OPS.tanh),
    sigmoid=_dispatch(elementary.sigmoid, NUMPY_OPS.sigmoid),
    reciprocal=_dispatch(elementary.reciprocal, NUMPY_OPS.reciprocal),
    power=_dispatch(elementary.power, NUMPY_OPS.power),
    signed_square=_dispatch(elementary.signed_square, NUMPY_OPS.signed_square),
    clip=_dispatch(elementary.clip, NUMPY_OPS.clip),
    square=_dispatch(_tm_square, NUMPY_OPS.square),
)
