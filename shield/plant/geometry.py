"""The docking cage (configs/cage.toml) and the exact collision and docking tests.

Cage frame C: origin at the centre of the open face, x into the cage, y starboard, z down.
Inner space x in [0, L], |y| <= W/2, |z| <= H/2; five wall slabs of thickness t (back wall
at x in [L, L + t], two side walls, top and bottom); the face at x = 0 is open.

The vehicle body is a box with half extents (a, b, c) centred at (x, y, z), yawed by psi
(roll = pitch = 0). Contact of the body box with any wall (touching included) is a collision.
Exact test per wall (a closed axis-aligned box, centre q, half extents (Qx, Qy, Qz)):
separating-axis theorem in the horizontal plane over the 4 candidate axes (C's x, y and the
body's x, y) plus overlap of the z intervals.

The sound box test for reach boxes lives in shield.plant.box_check.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shield.plant.config_io import ConfigReader, repo_config_path
from shield.plant.params import load_vehicle

__all__ = [
    "CageGeometry",
    "load_cage",
    "body_collides",
    "is_docked",
    "footprint_half_extents",
    "DEFAULT_CAGE_CONFIG",
    "WALL_NAMES",
]

DEFAULT_CAGE_CONFIG = repo_config_path("cage.toml")
WALL_NAMES = ("back", "port", "starboard", "top", "bottom")


@dataclass(frozen=True)
class CageGeometry:
    """Cage and body sizes [m]; walls as centres (5, 3) and half extents (5, 3) in C.

    body_half_extents (a, b, c) come from the vehicle config so that the geometry functions
    need only the cage. dock_margin_m: the body must be past the opening by this much;
    dock_max_speed_m_s: the speed |(u, v, w)| must be below it.
    """

    inner_length_m: float
    inner_width_m: float
    inner_height_m: float
    wall_thickness_m: float
    dock_margin_m: float
    dock_max_speed_m_s: float
    body_half_extents: tuple[float, float, float]
    marker_kind: str
    marker_id: int
    marker_qr_payload: str
    marker_size_m: float
    marker_centre_m: tuple[float, float, float]

    @property
    def wall_centres(self) -> np.ndarray:
        return _walls(self)[0]

    @property
    def wall_half_extents(self) -> np.ndarray:
        return _walls(self)[1]

    @property
    def dock_goal(self) -> tuple[float, float, float]:
        """Centre of the positions where a straight (psi = 0) body is docked [m]."""
        a = self.body_half_extents[0]
        x_goal = 0.5 * ((self.dock_margin_m + a) + (self.inner_length_m - a))
        return (x_goal, 0.0, 0.0)


@functools.lru_cache(maxsize=32)
def _walls(cage: CageGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Wall centres and half extents (5, 3) each (cached per cage; do not modify them)."""
    L, W, H, t = cage.inner_length_m, cage.inner_width_m, cage.inner_height_m, cage.wall_thickness_m
    # (x_lo, x_hi, y_lo, y_hi, z_lo, z_hi) per wall, order as WALL_NAMES
    slabs = np.array(
        [
            (L, L + t, -W / 2 - t, W / 2 + t, -H / 2 - t, H / 2 + t),  # back
            (0.0, L, -W / 2 - t, -W / 2, -H / 2 - t, H / 2 + t),  # port (y < 0)
            (0.0, L, W / 2, W / 2 + t, -H / 2 - t, H / 2 + t),  # starboard (y > 0)
            (0.0, L, -W / 2, W / 2, -H / 2 - t, -H / 2),  # top (z < 0, up)
            (0.0, L, -W / 2, W / 2, H / 2, H / 2 + t),  # bottom
        ]
    )
    lo = slabs[:, 0::2]
    hi = slabs[:, 1::2]
    centres, halves = 0.5 * (lo + hi), 0.5 * (hi - lo)
    centres.flags.writeable = False  # shared through the cache
    halves.flags.writeable = False
    return centres, halves


def load_cage(
    path: str | Path | None = None, vehicle_path: str | Path | None = None
) -> CageGeometry:
    """Load and validate configs/cage.toml (and the body box from configs/bluerov2.toml)."""
    cfg = ConfigReader.open(DEFAULT_CAGE_CONFIG if path is None else path)
    length = cfg.number("cage.inner_length_m", lo=0.1, hi=20.0)
    width = cfg.number("cage.inner_width_m", lo=0.1, hi=20.0)
    height = cfg.number("cage.inner_height_m", lo=0.1, hi=20.0)
    thickness = cfg.number("cage.wall_thickness_m", lo=0.001, hi=1.0)
    cfg.choice("cage.open_face", ("-x",))
    margin = cfg.number("docking.min_depth_past_opening_m", lo=0.0, hi=length)
    max_speed = cfg.number("docking.max_speed_m_s", lo=0.0, hi=5.0, lo_open=True)
    kind = cfg.choice("marker.kind", ("apriltag", "qr"))
    marker_id = cfg.integer("marker.id", lo=0, hi=586)
    payload = cfg.raw("marker.qr_payload")
    if not isinstance(payload, str) or not payload:
        raise cfg.error("marker.qr_payload", f"must be a non-empty string, got {payload!r}")
    size = cfg.number("marker.size_m", lo=0.01, hi=min(width, height))
    centre = cfg.numbers("marker.centre_m", 3, lo=-20.0, hi=20.0)
    if abs(centre[0] - length) > 1e-9 or abs(centre[1]) > width / 2 or abs(centre[2]) > height / 2:
        raise cfg.error(
            "marker.centre_m",
            f"{centre} must lie on the inner back wall: x = inner_length_m = {length}, "
            f"|y| <= {width / 2}, |z| <= {height / 2}",
        )
    vehicle = load_vehicle(vehicle_path)
    a, b, c = vehicle.body_half_extents
    if 2 * b >= width or 2 * c >= height or 2 * a + margin >= length:
        raise cfg.error(
            "cage",
            f"the body box {2 * a} x {2 * b} x {2 * c} m cannot dock in a cage of inner size "
            f"{length} x {width} x {height} m with margin {margin} m",
        )
    return CageGeometry(
        inner_length_m=length,
        inner_width_m=width,
        inner_height_m=height,
        wall_thickness_m=thickness,
        dock_margin_m=margin,
        dock_max_speed_m_s=max_speed,
        body_half_extents=(a, b, c),
        marker_kind=kind,
        marker_id=marker_id,
        marker_qr_payload=payload,
        marker_size_m=size,
        marker_centre_m=centre,
    )


def _as_states(state: np.ndarray) -> np.ndarray:
    state = np.asarray(state, dtype=float)
    if state.shape[-1] != 8:
        raise ValueError(f"state must have 8 components (..., 8), got shape {state.shape}")
    if not np.all(np.isfinite(state[..., :4])):
        raise ValueError("state has non-finite position or yaw")
    return state


def footprint_half_extents(psi: np.ndarray, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Half extents along C's x and y of a yawed a x b half-extent rectangle.

    hx = a |cos psi| + b |sin psi|,  hy = a |sin psi| + b |cos psi|
    """
    abs_cos = np.abs(np.cos(psi))
    abs_sin = np.abs(np.sin(psi))
    return a * abs_cos + b * abs_sin, a * abs_sin + b * abs_cos


def wall_contacts(state: np.ndarray, cage: CageGeometry) -> np.ndarray:
    """Per-wall contact flags, bool (..., 5) in WALL_NAMES order, for states (..., 8)."""
    state = _as_states(state)
    a, b, c = cage.body_half_extents
    centres, halves = _walls(cage)
    px = state[..., 0, None]
    py = state[..., 1, None]
    pz = state[..., 2, None]
    psi = state[..., 3, None]
    cos_psi = np.cos(psi)
    sin_psi = np.sin(psi)
    abs_cos = np.abs(cos_psi)
    abs_sin = np.abs(sin_psi)
    dx = centres[:, 0] - px
    dy = centres[:, 1] - py
    Qx, Qy, Qz = halves[:, 0], halves[:, 1], halves[:, 2]
    # separated along C's x: |dx| > a|cos| + b|sin| + Qx ; along C's y likewise
    sep_x = np.abs(dx) > a * abs_cos + b * abs_sin + Qx
    sep_y = np.abs(dy) > a * abs_sin + b * abs_cos + Qy
    # along body x e1 = (cos, sin): |d.e1| > a + Qx|cos| + Qy|sin|
    sep_e1 = np.abs(dx * cos_psi + dy * sin_psi) > a + Qx * abs_cos + Qy * abs_sin
    # along body y e2 = (-sin, cos): |d.e2| > b + Qx|sin| + Qy|cos|
    sep_e2 = np.abs(-dx * sin_psi + dy * cos_psi) > b + Qx * abs_sin + Qy * abs_cos
    sep_z = np.abs(centres[:, 2] - pz) > c + Qz
    return ~(sep_x | sep_y | sep_e1 | sep_e2 | sep_z)


def body_collides(state: np.ndarray, cage: CageGeometry) -> np.ndarray:
    """True where the yawed body box touches any cage wall; states (..., 8) -> bool (...)."""
    return np.any(wall_contacts(state, cage), axis=-1)


def is_docked(state: np.ndarray, cage: CageGeometry) -> np.ndarray:
    """True where the whole body box is strictly inside the cage, at least dock_margin_m past
    the opening, and the speed |(u, v, w)| is below dock_max_speed_m_s; (..., 8) -> bool (...).
    """
    state = _as_states(state)
    a, b, c = cage.body_half_extents
    x, y, z, psi = (state[..., i] for i in range(4))
    hx, hy = footprint_half_extents(psi, a, b)
    speed = np.sqrt(np.sum(state[..., 4:7] ** 2, axis=-1))
    inside = (
        (x - hx >= cage.dock_margin_m)
        & (x + hx < cage.inner_length_m)
        & (np.abs(y) + hy < cage.inner_width_m / 2)
        & (np.abs(z) + c < cage.inner_height_m / 2)
    )
    return inside & (speed < cage.dock_max_speed_m_s)
