"""Partitions of the initial-state space: cells, and the disjoint pieces of their union.

Two kinds of cells (boxes lo <= x <= hi over the d state components):

- "radius": a box of half-width `radius` (scalar or per component) around each sampled
  initial state, as in the paper (norm balls in the max norm around samples).
- "grid": a regular grid over a bounding box (by default the samples' range widened by a
  margin), n cells along each active component.

Radius cells overlap, so their OP masses cannot simply be added. `disjoint_union` splits the
union of boxes, in the given order, into disjoint pieces: piece set i is box_i minus every
earlier box (box subtraction along one component at a time). The mass of the union is then
an exact sum of piece masses (profile.box_mass on each piece). Piece counts are bounded by a
budget; past it a box's remaining pieces are dropped and the union is marked incomplete, so
its mass is a lower bound (sound for a "verified" union, which is what the estimate credits).

On a fixed component (a point mass at v, see profile.py) boxes are first cut to [v, v]:
boundaries of measure zero elsewhere do not matter, but a point mass on a shared boundary
would be counted twice.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from shield.reliability.profile import OperationalProfile

__all__ = [
    "Cells",
    "DisjointPieces",
    "clip_to_support",
    "disjoint_union",
    "grid_cells",
    "radius_cells",
]


@dataclass(frozen=True)
class Cells:
    """N boxes: lo, hi, centres (N, d); sample_index (N,) (-1 for grid cells)."""

    lo: np.ndarray
    hi: np.ndarray
    centres: np.ndarray
    kind: Literal["radius", "grid"]
    sample_index: np.ndarray

    def __len__(self) -> int:
        return self.lo.shape[0]

    @property
    def disjoint(self) -> bool:
        """Grid cells only share boundaries (measure zero), so their masses add."""
        return self.kind == "grid"


def _radius_vector(radius: float | np.ndarray, d: int) -> np.ndarray:
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (d,)).copy()
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"radius must be finite and >= 0 in every component, got {r}")
    return r


def radius_cells(samples: np.ndarray, radius: float | np.ndarray) -> Cells:
    """One box [x_i - r, x_i + r] per sample x_i (samples (n, d); r scalar or (d,))."""
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 2 or not np.all(np.isfinite(x)):
        raise ValueError("radius_cells: samples must be a finite (n, d) array")
    r = _radius_vector(radius, x.shape[1])
    return Cells(x - r, x + r, x.copy(), "radius", np.arange(x.shape[0]))


def grid_cells(
    bounds_lo: np.ndarray,
    bounds_hi: np.ndarray,
    n_per_dim: int | Sequence[int],
    max_cells: int = 200_000,
) -> Cells:
    """A regular grid over [bounds_lo, bounds_hi] (d,), n_per_dim cells on every component
    with a positive width (one number for all, or (d,) per component); a component with
    lo == hi gets one degenerate cell. Cells are in C order (the last component fastest)."""
    blo = np.asarray(bounds_lo, dtype=np.float64)
    bhi = np.asarray(bounds_hi, dtype=np.float64)
    if blo.shape != bhi.shape or blo.ndim != 1 or np.any(~np.isfinite(blo)) or np.any(blo > bhi):
        raise ValueError("grid_cells: bounds must be finite (d,) arrays with lo <= hi")
    per_dim = np.broadcast_to(np.asarray(n_per_dim), blo.shape)
    if per_dim.dtype.kind not in "iu" or np.any(per_dim < 1):
        raise ValueError(f"grid_cells: n_per_dim must be integers >= 1, got {n_per_dim}")
    counts = np.where(bhi > blo, per_dim, 1)
    total = int(np.prod(counts, dtype=np.float64))
    if total > max_cells:
        raise ValueError(
            f"grid_cells: {counts.tolist()} cells per component is {total} cells, more than"
            f" the limit {max_cells}; use fewer or the radius cells"
        )
    edges = [np.linspace(lo, hi, c + 1) for lo, hi, c in zip(blo, bhi, counts, strict=True)]
    index = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), -1)
    index = index.reshape(-1, blo.size)
    lo = np.stack([edges[j][index[:, j]] for j in range(blo.size)], axis=1)
    hi = np.stack([edges[j][index[:, j] + 1] for j in range(blo.size)], axis=1)
    return Cells(lo, hi, 0.5 * (lo + hi), "grid", np.full(lo.shape[0], -1))


def clip_to_support(
    lo: np.ndarray, hi: np.ndarray, profile: OperationalProfile
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut boxes to [v, v] on the OP's fixed components; (lo, hi, keeps) where keeps is
    False for a box that misses a fixed value (zero mass)."""
    lo, hi = np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)
    fd, fv = profile.fixed_dims, profile.fixed_values
    keeps = np.all((lo[:, fd] <= fv) & (fv <= hi[:, fd]), axis=1)
    lo[:, fd] = fv
    hi[:, fd] = fv
    return lo, hi, keeps


@dataclass(frozen=True)
class DisjointPieces:
    """Disjoint boxes lo, hi (P, d) whose union is the union of the input boxes; owner (P,)
    is the index of the first input box that covers each piece. complete=False: a budget
    was hit and some pieces were dropped (the union's mass is then a lower bound)."""

    lo: np.ndarray
    hi: np.ndarray
    owner: np.ndarray
    complete: bool


def _overlaps(lo: np.ndarray, hi: np.ndarray, blo: np.ndarray, bhi: np.ndarray) -> np.ndarray:
    """Which boxes (m, d) meet box b in a set of positive measure on components where b has
    width, and at all on its degenerate (fixed) components."""
    strict = blo < bhi
    inner = np.where(strict, (lo < bhi) & (hi > blo), (lo <= bhi) & (hi >= blo))
    return np.all(inner, axis=1)


def _subtract(lo: np.ndarray, hi: np.ndarray, blo: np.ndarray, bhi: np.ndarray, dims):
    """Pieces (lo, hi) minus box b: disjoint slabs, one component at a time (over dims, the
    components where some box has a width; on the others every box is the same point).

    For component j: the part of each piece below blo_j and the part above bhi_j become
    slabs, and the piece is narrowed to [max(lo_j, blo_j), min(hi_j, bhi_j)] before going on
    to j+1; what is left at the end lies inside b and is dropped.
    """
    hit = _overlaps(lo, hi, blo, bhi)
    keep_lo, keep_hi = [lo[~hit]], [hi[~hit]]
    cur_lo, cur_hi = lo[hit].copy(), hi[hit].copy()
    for j in dims:
        below = cur_lo[:, j] < blo[j]
        if np.any(below):
            s_lo, s_hi = cur_lo[below].copy(), cur_hi[below].copy()
            s_hi[:, j] = blo[j]
            keep_lo.append(s_lo)
            keep_hi.append(s_hi)
        above = cur_hi[:, j] > bhi[j]
        if np.any(above):
            s_lo, s_hi = cur_lo[above].copy(), cur_hi[above].copy()
            s_lo[:, j] = bhi[j]
            keep_lo.append(s_lo)
            keep_hi.append(s_hi)
        cur_lo[:, j] = np.maximum(cur_lo[:, j], blo[j])
        cur_hi[:, j] = np.minimum(cur_hi[:, j], bhi[j])
    return np.concatenate(keep_lo), np.concatenate(keep_hi)


def disjoint_union(
    lo: np.ndarray,
    hi: np.ndarray,
    max_pieces_per_box: int = 2048,
    max_pieces: int = 2_000_000,
) -> DisjointPieces:
    """Split the union of boxes lo, hi (N, d) into disjoint pieces, earlier boxes first."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    n, d = lo.shape
    out_lo: list[np.ndarray] = []
    out_hi: list[np.ndarray] = []
    owners: list[np.ndarray] = []
    total, complete = 0, True
    dims = np.flatnonzero(np.any(hi > lo, axis=0)).tolist()
    for i in range(n):
        earlier = np.flatnonzero(_overlaps(lo[:i], hi[:i], lo[i], hi[i]))
        p_lo, p_hi = lo[i : i + 1], hi[i : i + 1]
        for j in earlier:
            p_lo, p_hi = _subtract(p_lo, p_hi, lo[j], hi[j], dims)
            if p_lo.shape[0] == 0 or p_lo.shape[0] > max_pieces_per_box:
                break
        if p_lo.shape[0] > max_pieces_per_box or total + p_lo.shape[0] > max_pieces:
            complete = False
            continue
        if p_lo.shape[0]:
            out_lo.append(p_lo)
            out_hi.append(p_hi)
            owners.append(np.full(p_lo.shape[0], i))
            total += p_lo.shape[0]
    if not out_lo:
        return DisjointPieces(np.zeros((0, d)), np.zeros((0, d)), np.zeros(0, int), complete)
    return DisjointPieces(
        np.concatenate(out_lo), np.concatenate(out_hi), np.concatenate(owners), complete
    )
