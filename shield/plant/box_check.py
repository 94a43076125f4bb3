"""Sound collision test for boxes of states (reach boxes): "safe", "unsafe" or "unknown".

For a box lo <= state <= hi (8 components; only x, y, z, psi matter):
  "safe"    no state in the box puts the body box in contact with any wall;
  "unsafe"  every state in the box does;
  "unknown" neither could be shown.

Safe, per wall: one of the separating-axis conditions of the exact test holds for EVERY state
of the box, shown with interval arithmetic over the box (C's x, y and z axes: the body's
bounding intervals; the body's own x and y axes: interval projections over the yaw range).
The yaw interval is split into `psi_splits` pieces (each piece must be safe), which tightens
the |cos|, |sin| bounds.
Unsafe, per yaw piece: some wall for which no separating axis exists for ANY state (the
largest |projection of the centre offset| is at most the smallest sum of half projections on
all five axes); or: a disk of radius min(a, b) - delta about the box centre (delta = the half
diagonal of the box's (x, y) extent) lies inside the body's footprint for every state of the
box; if it, with the z interval common to all states, overlaps a wall, every state collides.

Before all that, a bounding-disk test (`_far_from_walls`): the body's (x, y) footprint lies in
the disk of radius sqrt(a^2 + b^2) about its centre whatever the yaw, so a box whose (x, y)
extent grown by that radius, or whose z extent grown by c, misses a wall is separated from
it; a box separated so from every wall is safe without the yaw pieces (a sufficient
condition: it only ever turns "unknown" into "safe", and it is much cheaper, so it runs first
and the full test runs only on the rows it leaves open).

Rounding: every bound is widened by ROUNDING_PAD (1e-9 m, or 1e-12 for sin/cos): the handful
of float64 operations here on values of order 1 err by < 1e-15, so the padded bounds are
outward. Verdicts are conservative, never optimistic.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from shield.plant.geometry import CageGeometry, _walls

__all__ = ["box_may_collide", "box_collision_verdicts", "CageCollisionCheck", "VERDICTS"]

ROUNDING_PAD = 1e-9
_TRIG_PAD = 1e-12
SAFE, UNKNOWN, UNSAFE = 0, 1, 2
VERDICTS = ("safe", "unknown", "unsafe")


def _cos_range(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward range of cos over [a, b] (elementwise)."""
    ca, cb = np.cos(a), np.cos(b)
    lo = np.minimum(ca, cb)
    hi = np.maximum(ca, cb)
    two_pi = 2.0 * math.pi
    # an extremum inside: cos = 1 at 2 pi k, cos = -1 at pi + 2 pi k (tested with slack)
    has_max = np.floor(b / two_pi + 1e-12) >= np.ceil(a / two_pi - 1e-12)
    has_min = np.floor((b - math.pi) / two_pi + 1e-12) >= np.ceil((a - math.pi) / two_pi - 1e-12)
    hi = np.where(has_max, 1.0, hi + _TRIG_PAD)
    lo = np.where(has_min, -1.0, lo - _TRIG_PAD)
    return np.maximum(lo, -1.0), np.minimum(hi, 1.0)


def _abs_range(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Range of |t| for t in [lo, hi]."""
    straddles = (lo <= 0.0) & (hi >= 0.0)
    low = np.where(straddles, 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    return low, np.maximum(np.abs(lo), np.abs(hi))


def _mul(alo, ahi, blo, bhi):
    """Interval product [alo, ahi] * [blo, bhi]."""
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    return (np.minimum(np.minimum(p1, p2), np.minimum(p3, p4)),
            np.maximum(np.maximum(p1, p2), np.maximum(p3, p4)))  # fmt: skip


def _min_abs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Lower bound of |t| over [lo, hi]."""
    return _abs_range(lo, hi)[0]


def _max_abs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Upper bound of |t| over [lo, hi]."""
    return np.maximum(np.abs(lo), np.abs(hi))


_HALF_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _half_coefficients(cage: CageGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k_cos, k_sin, k_0), each (5, 1, walls): the half projection (body + wall) on C's x,
    y, z axes and the body's x, y axes is k_cos |cos psi| + k_sin |sin psi| + k_0."""
    a, b, c = cage.body_half_extents
    centres, halves = _walls(cage)
    key = (a, b, c, halves.tobytes())
    if key not in _HALF_CACHE:
        q_x, q_y, q_z = halves[:, 0], halves[:, 1], halves[:, 2]
        zero, one = np.zeros_like(q_x), np.ones_like(q_x)
        k_cos = np.stack([a * one, b * one, zero, q_x, q_y])
        k_sin = np.stack([b * one, a * one, zero, q_y, q_x])
        k_0 = np.stack([q_x, q_y, c + q_z, a * one, b * one])
        _HALF_CACHE[key] = tuple(k[:, None, :] for k in (k_cos, k_sin, k_0))  # type: ignore
    return _HALF_CACHE[key]


def _psi_piece(lo: np.ndarray, hi: np.ndarray, plo, phi, cage: CageGeometry):
    """For boxes with psi in [plo, phi]: (separated, touching()), bool (B, n_walls) and a
    function computing the other bool (B, n_walls) from the same projections.

    separated: some axis separates the wall from the body for EVERY state (safe w.r.t. it);
    touching: NO axis separates for ANY state, so every state touches that wall.
    Per axis: separated <=> |d . n| > h (body + wall half projections); so
    min |d . n| > max h proves separation along n, and max |d . n| <= min h proves none.
    """
    centres, _ = _walls(cage)
    # cos and sin (sin t = cos(t - pi/2)) ranges in one call: (2, B)
    trig_lo, trig_hi = _cos_range(np.stack([plo, plo - math.pi / 2]),
                                  np.stack([phi, phi - math.pi / 2]))  # fmt: skip
    abs_lo, abs_hi = _abs_range(trig_lo, trig_hi)
    pad = ROUNDING_PAD
    # d = wall centre - body centre, as intervals (3, B, walls) for x, y, z
    d_lo = centres.T[:, None, :] - hi[:, :3].T[:, :, None]
    d_hi = centres.T[:, None, :] - lo[:, :3].T[:, :, None]
    # projections of d on the body x axis (d.e1 = dx cos + dy sin) and y axis (-dx sin +
    # dy cos): the interval products dx cos, dy sin, dx sin, dy cos in one pass (4, B, walls)
    pick, trig_pick = [0, 1, 0, 1], [0, 1, 1, 0]
    p_lo, p_hi = _mul(d_lo[pick], d_hi[pick], trig_lo[trig_pick][:, :, None],
                      trig_hi[trig_pick][:, :, None])  # fmt: skip
    proj_lo = np.concatenate([d_lo, (p_lo[0] + p_lo[1])[None], (p_lo[3] - p_hi[2])[None]])
    proj_hi = np.concatenate([d_hi, (p_hi[0] + p_hi[1])[None], (p_hi[3] - p_lo[2])[None]])
    # half projections h = body + wall on C's x, y, z and the body's x, y axes (5, B, walls):
    # h = k_cos |cos| + k_sin |sin| + k_0, as (upper bound, lower bound)
    k_cos, k_sin, k_0 = _half_coefficients(cage)
    half_hi = k_cos * abs_hi[0][None, :, None] + k_sin * abs_hi[1][None, :, None] + k_0
    separated = (_min_abs(proj_lo, proj_hi) > half_hi + pad).any(axis=0)

    def touching() -> np.ndarray:  # only needed where some box is not safe
        half_lo = k_cos * abs_lo[0][None, :, None] + k_sin * abs_lo[1][None, :, None] + k_0
        return (_max_abs(proj_lo, proj_hi) + pad < half_lo).all(axis=0)

    return separated, touching


def _all_collide(lo: np.ndarray, hi: np.ndarray, cage: CageGeometry) -> np.ndarray:
    """bool (B,): every state of each box touches some wall (inner-disk argument)."""
    a, b, c = cage.body_half_extents
    centres, halves = _walls(cage)
    mid = 0.5 * (lo + hi)
    delta = np.hypot(0.5 * (hi[:, 0] - lo[:, 0]), 0.5 * (hi[:, 1] - lo[:, 1]))
    radius = min(a, b) - delta - ROUNDING_PAD  # disk inside every footprint
    # z interval common to all states: [z_hi - c, z_lo + c]
    z_top = hi[:, 2] - c + ROUNDING_PAD
    z_bottom = lo[:, 2] + c - ROUNDING_PAD
    wall_lo = centres - halves
    wall_hi = centres + halves
    # distance from the disk centre to each wall rectangle in (x, y)
    gap_x = np.maximum(
        0.0, np.maximum(wall_lo[:, 0] - mid[:, 0, None], mid[:, 0, None] - wall_hi[:, 0])
    )
    gap_y = np.maximum(
        0.0, np.maximum(wall_lo[:, 1] - mid[:, 1, None], mid[:, 1, None] - wall_hi[:, 1])
    )
    xy_hit = np.hypot(gap_x, gap_y) + ROUNDING_PAD < radius[:, None]
    z_hit = (
        (z_top[:, None] < wall_hi[:, 2])
        & (z_bottom[:, None] > wall_lo[:, 2])
        & (z_top < z_bottom)[:, None]
    )
    return np.any(xy_hit & z_hit & (radius > 0)[:, None], axis=-1)


@functools.cache
def _grown_walls(cage: CageGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Wall boxes (5, 3) lo, hi grown by the body's bounding disk radius (x, y) and half
    height c (z), plus ROUNDING_PAD: a body centre outside one cannot touch that wall."""
    a, b, c = cage.body_half_extents
    centres, halves = _walls(cage)
    grow = np.array([math.hypot(a, b), math.hypot(a, b), c]) + ROUNDING_PAD
    lo, hi = centres - halves - grow, centres + halves + grow
    lo.flags.writeable = hi.flags.writeable = False
    return lo, hi


def _far_from_walls(lo: np.ndarray, hi: np.ndarray, cage: CageGeometry) -> np.ndarray:
    """bool (B,): no state of the box can touch any wall (the bounding-disk test)."""
    wall_lo, wall_hi = _grown_walls(cage)
    # per wall, some axis on which the centre box misses the grown wall box
    apart = (lo[:, None, :3] > wall_hi[None]) | (hi[:, None, :3] < wall_lo[None])
    return apart.any(axis=2).all(axis=1)


@functools.cache
def _split_edges(psi_splits: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, psi_splits + 1)


def box_collision_verdicts(
    lo: np.ndarray, hi: np.ndarray, cage: CageGeometry, psi_splits: int = 4
) -> np.ndarray:
    """Batched verdict codes (B,) for boxes lo, hi (B, 8): 0 safe, 1 unknown, 2 unsafe."""
    lo = np.array(lo, dtype=float, ndmin=2)
    hi = np.array(hi, dtype=float, ndmin=2)
    if lo.shape != hi.shape or lo.shape[-1] != 8 or lo.ndim != 2:
        raise ValueError(f"lo and hi must both have shape (B, 8), got {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo[:, :4])) and np.all(np.isfinite(hi[:, :4]))):
        raise ValueError("box bounds have non-finite position or yaw")
    if np.any(lo > hi):
        raise ValueError("box has lo > hi in some component")
    if psi_splits < 1:
        raise ValueError(f"psi_splits must be >= 1, got {psi_splits}")
    far = _far_from_walls(lo, hi, cage)
    if np.all(far):
        return np.full(lo.shape[0], SAFE)
    if np.any(far):  # the yaw-piece test only for the rows the disk test leaves open
        verdict = np.full(lo.shape[0], SAFE)
        near = np.nonzero(~far)[0]
        verdict[near] = _piecewise_verdicts(lo[near], hi[near], cage, psi_splits)
        return verdict
    return _piecewise_verdicts(lo, hi, cage, psi_splits)


def _piecewise_verdicts(lo: np.ndarray, hi: np.ndarray, cage: CageGeometry, psi_splits: int):
    """The yaw-piece and inner-disk tests (module docstring) on checked boxes (B, 8)."""
    B = lo.shape[0]
    edges = _split_edges(psi_splits)
    width = (hi[:, 3] - lo[:, 3])[:, None]
    # yaw pieces (B, P); the last ends exactly at hi; adjacent pieces share their computed
    # split point and are widened by the pad, so their union covers [lo, hi]
    plo = lo[:, 3, None] + edges[None, :-1] * width
    phi = np.concatenate([plo[:, 1:], hi[:, 3, None]], axis=1)
    # all pieces of all boxes in one batch (B * P)
    separated, touching = _psi_piece(
        np.repeat(lo, psi_splits, axis=0),
        np.repeat(hi, psi_splits, axis=0),
        plo.reshape(-1) - _TRIG_PAD,
        phi.reshape(-1) + _TRIG_PAD,
        cage,
    )
    n_walls = separated.shape[-1]
    # safe: every wall separated in every piece; unsafe: in every piece some wall touches
    # (never both: a separating axis of a piece rules out touching on it)
    safe = np.all(separated.reshape(B, psi_splits * n_walls), axis=-1)
    if safe.all():
        return np.full(B, SAFE)
    every_piece_touches = np.all(
        np.any(touching().reshape(B, psi_splits, n_walls), axis=-1), axis=-1
    )
    verdict = np.where(safe, SAFE, UNKNOWN)
    verdict[every_piece_touches] = UNSAFE
    # the inner-disk test only where nothing is decided yet (a safe box, in which no state
    # touches a wall, cannot have every state touching one)
    open_rows = np.nonzero(verdict == UNKNOWN)[0]
    if open_rows.size:
        verdict[open_rows[_all_collide(lo[open_rows], hi[open_rows], cage)]] = UNSAFE
    return verdict


def box_may_collide(lo: np.ndarray, hi: np.ndarray, cage: CageGeometry) -> str:
    """Verdict for one box lo, hi (8,): "safe", "unsafe" or "unknown" (see module doc)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if lo.shape != (8,) or hi.shape != (8,):
        raise ValueError(f"lo and hi must have shape (8,), got {lo.shape} and {hi.shape}")
    return VERDICTS[int(box_collision_verdicts(lo[None], hi[None], cage)[0])]


class CageCollisionCheck:
    """The closed loop's SafeSetCheck hook: check(box_lo, box_hi) -> "safe"|"unsafe"|"unknown"."""

    def __init__(self, cage: CageGeometry, psi_splits: int = 4) -> None:
        self.cage = cage
        self.psi_splits = psi_splits

    def check(self, box_lo: np.ndarray, box_hi: np.ndarray) -> str:
        code = box_collision_verdicts(
            np.asarray(box_lo)[None], np.asarray(box_hi)[None], self.cage, self.psi_splits
        )
        return VERDICTS[int(code[0])]

    def check_batch(self, box_lo: np.ndarray, box_hi: np.ndarray) -> np.ndarray:
        """Verdict codes (B,) (0 safe, 1 unknown, 2 unsafe) for boxes (B, 8)."""
        return box_collision_verdicts(box_lo, box_hi, self.cage, self.psi_splits)
