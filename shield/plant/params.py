"""BlueROV2 parameters: the frozen `VehicleParams` and `load_vehicle` (configs/bluerov2.toml).

The thruster allocation is computed here once: the six thrusters' body wrenches (K, 4 x 6)
times the ArduSub-style allocation (A, 6 x 4) must be diagonal (a surge command produces no
sway force and no yaw moment); its diagonal is the per-axis maximum force `axis_max`, so the
dynamics use `force = axis_max * command`, linear and exact on Taylor models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shield.plant.config_io import ConfigError, ConfigReader, repo_config_path

__all__ = [
    "ConfigError",
    "VehicleParams",
    "load_vehicle",
    "allocation_matrices",
    "DEFAULT_VEHICLE_CONFIG",
]

DEFAULT_VEHICLE_CONFIG = repo_config_path("bluerov2.toml")


@dataclass(frozen=True)
class VehicleParams:
    """4-DOF BlueROV2 model parameters (SI units; damping derivatives negative, Fossen).

    mass_kg, inertia_zz [kg m^2]; added_mass (surge, sway, heave, yaw) magnitudes;
    linear_damping / quadratic_damping (X_u, Y_v, Z_w, N_r) / (X_u|u|, ...) all <= 0;
    net_buoyancy_n = B - W (> 0 floats up); body_half_extents (a, b, c) [m] of the body box;
    axis_max (surge [N], sway [N], heave [N], yaw [N m]): body force/moment at command +-1;
    thruster_max_force_n, allocation (6 x 4), wrench (4 x 6) for inspection and tests.
    """

    mass_kg: float
    inertia_zz: float
    added_mass: tuple[float, float, float, float]
    linear_damping: tuple[float, float, float, float]
    quadratic_damping: tuple[float, float, float, float]
    net_buoyancy_n: float
    body_half_extents: tuple[float, float, float]
    axis_max: tuple[float, float, float, float]
    thruster_max_force_n: float
    allocation: tuple[tuple[float, ...], ...]
    wrench: tuple[tuple[float, ...], ...]

    @property
    def rigid_plus_added(self) -> tuple[float, float, float, float]:
        """Diagonal of M = M_RB + M_A in (surge, sway, heave, yaw) [kg, kg, kg, kg m^2]."""
        m = self.mass_kg
        a = self.added_mass
        return (m + a[0], m + a[1], m + a[2], self.inertia_zz + a[3])

    @property
    def bounding_radius_xy(self) -> float:
        """Radius of the body box's footprint about its centre, horizontal plane [m]."""
        return math.hypot(self.body_half_extents[0], self.body_half_extents[1])


def allocation_matrices(
    positions: np.ndarray,
    angles_rad: np.ndarray,
    vertical_count: int,
    shares: tuple[float, float, float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """(wrench K (4, n_thr) per unit normalised thrust / max force, allocation A (n_thr, 4)).

    Horizontal thruster i at p_i with unit direction d_i = (cos a_i, sin a_i):
        wrench column = (d_x, d_y, 0, p_x d_y - p_y d_x)
    Vertical thrusters: (0, 0, 1, 0) (their moments cancel in roll; roll is held anyway).
    Allocation (ArduSub-like signs): t_i = s_surge sgn(d_x) c_surge + s_sway sgn(d_y) c_sway
        + s_yaw sgn(moment_i) c_yaw for horizontal thrusters, t = s_heave c_heave vertical.
    """
    n_h = positions.shape[0]
    n = n_h + vertical_count
    K = np.zeros((4, n))
    A = np.zeros((n, 4))
    s_surge, s_sway, s_heave, s_yaw = shares
    for i in range(n_h):
        d = np.array([math.cos(angles_rad[i]), math.sin(angles_rad[i])])
        # moment about body z: N = p_x F_y - p_y F_x
        moment = positions[i, 0] * d[1] - positions[i, 1] * d[0]
        K[:, i] = (d[0], d[1], 0.0, moment)
        A[i] = (s_surge * np.sign(d[0]), s_sway * np.sign(d[1]), 0.0, s_yaw * np.sign(moment))
    for j in range(n_h, n):
        K[:, j] = (0.0, 0.0, 1.0, 0.0)
        A[j] = (0.0, 0.0, s_heave, 0.0)
    return K, A


def load_vehicle(path: str | Path | None = None) -> VehicleParams:
    """Load and validate the vehicle config (default configs/bluerov2.toml).

    Raises ConfigError naming the file, key and allowed range on any bad value.
    """
    cfg = ConfigReader.open(DEFAULT_VEHICLE_CONFIG if path is None else path)
    mass = cfg.number("vehicle.mass_kg", lo=0.0, hi=1000.0, lo_open=True)
    inertia = cfg.numbers("vehicle.inertia_kg_m2", 3, lo=1e-6, hi=1000.0)
    box = cfg.numbers("vehicle.body_box_m", 3, lo=0.01, hi=10.0)
    cfg.number("vehicle.displaced_volume_m3", lo=0.0, hi=10.0, lo_open=True)
    added6 = cfg.numbers("vehicle.added_mass", 6, lo=0.0, hi=1000.0)
    lin6 = cfg.numbers("vehicle.linear_damping", 6, lo=-1e4, hi=0.0)
    quad6 = cfg.numbers("vehicle.quadratic_damping", 6, lo=-1e4, hi=0.0)
    net_buoyancy = cfg.number("vehicle.net_buoyancy_n", lo=-100.0, hi=100.0)
    max_force = cfg.number("thrusters.max_force_n", lo=0.0, hi=500.0, lo_open=True)
    positions_raw = cfg.raw("thrusters.horizontal_positions_m")
    if not isinstance(positions_raw, list) or len(positions_raw) != 4:
        raise cfg.error("thrusters.horizontal_positions_m", "must be a list of 4 [x, y] pairs")
    positions = np.array([_pair(cfg, positions_raw, i) for i in range(4)])
    angles = np.radians(cfg.numbers("thrusters.horizontal_angles_deg", 4, lo=-180.0, hi=180.0))
    vertical = cfg.integer("thrusters.vertical_count", lo=1, hi=8)
    shares = (
        cfg.number("allocation.surge_share", lo=0.0, hi=1.0, lo_open=True),
        cfg.number("allocation.sway_share", lo=0.0, hi=1.0, lo_open=True),
        cfg.number("allocation.heave_share", lo=0.0, hi=1.0, lo_open=True),
        cfg.number("allocation.yaw_share", lo=0.0, hi=1.0, lo_open=True),
    )
    horizontal_sum = shares[0] + shares[1] + shares[3]
    if horizontal_sum > 1.0 + 1e-12:
        raise cfg.error(
            "allocation",
            f"surge_share + sway_share + yaw_share = {horizontal_sum} must be <= 1 "
            "(otherwise a thruster saturates for some command in [-1, 1]^4)",
        )
    cfg.number("environment.gravity_m_s2", lo=9.7, hi=9.9)
    cfg.number("environment.water_density_kg_m3", lo=990.0, hi=1040.0)

    K, A = allocation_matrices(positions, angles, vertical, shares)
    # body wrench per unit command on each axis: tau = F_max K A c
    KA = max_force * (K @ A)
    diag = np.diag(KA).copy()
    off = KA - np.diag(diag)
    if np.max(np.abs(off)) > 1e-9 * max(1.0, float(np.max(np.abs(diag)))):
        raise cfg.error(
            "thrusters",
            f"thruster geometry is not symmetric: the allocation couples axes (F_max K A =\n{KA})",
        )
    if np.any(diag <= 0.0):
        raise cfg.error("thrusters", f"an axis gets no positive force from its command: {diag}")
    return VehicleParams(
        mass_kg=mass,
        inertia_zz=inertia[2],
        added_mass=(added6[0], added6[1], added6[2], added6[5]),
        linear_damping=(lin6[0], lin6[1], lin6[2], lin6[5]),
        quadratic_damping=(quad6[0], quad6[1], quad6[2], quad6[5]),
        net_buoyancy_n=net_buoyancy,
        body_half_extents=(box[0] / 2.0, box[1] / 2.0, box[2] / 2.0),
        axis_max=tuple(float(v) for v in diag),
        thruster_max_force_n=max_force,
        allocation=tuple(tuple(float(v) for v in row) for row in A),
        wrench=tuple(tuple(float(v) for v in row) for row in K),
    )


def _pair(cfg: ConfigReader, raw: list, i: int) -> tuple[float, float]:
    key = f"thrusters.horizontal_positions_m[{i}]"
    item = raw[i]
    if not isinstance(item, list) or len(item) != 2:
        raise cfg.error(key, f"must be an [x, y] pair, got {item!r}")
    out = []
    for value in item:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise cfg.error(key, f"must hold numbers, got {value!r}")
        if not math.isfinite(value) or abs(value) > 2.0:
            raise cfg.error(key, f"{value} is out of range; allowed [-2, 2] m")
        out.append(float(value))
    return out[0], out[1]
