"""The float/numpy `ops` namespace the plant needs (sin, cos, signed_square, clip).

The shared namespaces are `shield.reach.NUMPY_OPS` / `shield.reach.TM_OPS` (TM engineer); this
module is the plant's own numpy-only subset with the same names, so the simulator and the
gymnasium env do not pull in the verifier. The three-way agreement test checks that this, the
shared NUMPY_OPS and TM_OPS give the same derivative.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PLANT_NUMPY_OPS", "PlantNumpyOps"]


class PlantNumpyOps:
    """Elementary functions on floats and numpy arrays (elementwise)."""

    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)

    @staticmethod
    def signed_square(x):
        """x * |x| (quadratic damping)."""
        return x * np.abs(x)

    @staticmethod
    def clip(x, lo, hi):
        return np.clip(x, lo, hi)


PLANT_NUMPY_OPS = PlantNumpyOps()
