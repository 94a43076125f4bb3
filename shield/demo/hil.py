"""Hardware in the loop: the vehicle's reported pose seen from a virtual cage.

The autopilot reports the position p = (N, E, D) [m] of its reference point in its local NED
frame (LOCAL_POSITION_NED, origin where its EKF started), its velocity (v_N, v_E, v_D) [m/s],
its yaw [rad] (ATTITUDE: heading of the body x axis from north, + clockwise seen from above)
and its yaw rate (ATTITUDE.yawspeed). The driver puts them on driver/telemetry (pose, velocity_ned,
yaw_rate_rad_s, with their ages). The virtual cage is a pose in the same frame: origin
o = (o_N, o_E, o_D) and heading h of its x axis. With roll and pitch held at zero (contract 1),
the docking state of a body-box centre at p with yaw psi_v is

    [x, y] = R(h)^T [p_N - o_N, p_E - o_E],   z = p_D - o_D,   psi = wrap(psi_v - h)
    [u, v] = R(psi_v)^T [v_N, v_E],           w = v_D,         r = yawspeed

with R(a) = [[cos a, -sin a], [sin a, cos a]]; the body velocities do not depend on the cage.
A mission places the cage so that the vehicle's current pose is the drawn (x0, y0, z0, psi0):

    h = wrap(psi_v - psi0),   [o_N, o_E] = [p_N, p_E] - R(h) [x0, y0],   o_D = p_D - z0

`HilWorld` holds the cage and judges docked / collided with shield.plant.geometry; the camera
node (drivers/camera_node.py, [synthetic] pose_source = "telemetry") renders from its states
and publishes them on sim/truth, which in a HIL run is the virtual world's truth: the
reported pose in the virtual cage (there is no other truth on a bench).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "FeedStep",
    "HilSample",
    "HilSettings",
    "HilWorld",
    "ReportedPose",
    "TelemetryFeed",
    "VirtualCage",
    "body_velocities",
    "load_hil_settings",
    "reported_pose",
    "wrap_angle",
]


def wrap_angle(angle: float) -> float:
    """`angle` [rad] wrapped into [-pi, pi]."""
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass(frozen=True)
class HilSettings:
    """configs/hil.toml: the vehicle's pose in the cage before the first mission (x, y, z [m],
    psi [rad]); the body-box centre relative to the reported point (body FRD, m); the oldest
    pose that is still rendered [s]; the largest roll or pitch that is rendered [rad]; the rate
    of the pose telemetry in a HIL run [Hz]."""

    default_pose: tuple[float, float, float, float] = (-1.5, 0.0, 0.0, 0.0)
    body_centre_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_age_s: float = 0.5
    max_tilt_rad: float = 0.35
    telemetry_rate_hz: float = 25.0


def load_hil_settings(path: str | Path | None = None) -> HilSettings:
    """Load and validate configs/hil.toml (errors name the file, key and allowed range)."""
    from shield.plant.config_io import ConfigReader, repo_config_path

    cfg = ConfigReader.open(path if path is not None else repo_config_path("hil.toml"))
    pose = cfg.numbers("virtual_cage.default_pose", 4, lo=-5.0, hi=5.0)
    if abs(pose[3]) > math.pi:
        raise cfg.error("virtual_cage.default_pose[3]", f"{pose[3]} is outside [-pi, pi]")
    return HilSettings(
        default_pose=pose,  # type: ignore[arg-type]
        body_centre_offset_m=cfg.numbers("pose.body_centre_offset_m", 3, lo=-2.0, hi=2.0),  # type: ignore[arg-type]
        max_age_s=cfg.number("pose.max_age_s", lo=0.01, hi=5.0),
        max_tilt_rad=cfg.number("pose.max_tilt_rad", lo=0.0, hi=1.5),
        telemetry_rate_hz=cfg.number("link.telemetry_rate_hz", lo=1.0, hi=50.0),
    )


@dataclass(frozen=True)
class ReportedPose:
    """The vehicle as its autopilot reports it, at the body-box centre: position_ned (3,) [m],
    yaw [rad], velocity_ned (3,) [m/s], yaw_rate [rad/s], sample_stamp [s, monotonic] (the
    older of the position and attitude samples)."""

    position_ned: tuple[float, float, float]
    yaw: float
    velocity_ned: tuple[float, float, float]
    yaw_rate: float
    sample_stamp: float


def reported_pose(telemetry: object, settings: HilSettings) -> ReportedPose | str:
    """The ReportedPose in a bus.messages.Telemetry, or the reason there is none (a string)."""
    pose = getattr(telemetry, "pose", None)
    if pose is None:
        return "telemetry has no pose (the autopilot sends no LOCAL_POSITION_NED or ATTITUDE)"
    velocity = getattr(telemetry, "velocity_ned", None)
    if velocity is None:
        return "telemetry has no velocity (LOCAL_POSITION_NED vx, vy, vz)"
    yaw_rate = getattr(telemetry, "yaw_rate_rad_s", None)
    if yaw_rate is None:
        return "telemetry has no yaw rate (ATTITUDE.yawspeed)"
    roll, pitch = getattr(telemetry, "roll", None) or 0.0, getattr(telemetry, "pitch", None) or 0.0
    values = (*pose, *velocity, yaw_rate, roll, pitch)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        return f"telemetry pose has non-finite values: {values}"
    if max(abs(roll), abs(pitch)) > settings.max_tilt_rad:
        return (
            f"vehicle tilted (roll {roll:.2f}, pitch {pitch:.2f} rad) beyond "
            f"max_tilt_rad {settings.max_tilt_rad}: the docking state holds them at zero"
        )
    north, east, down, yaw = (float(v) for v in pose)
    ox, oy, oz = settings.body_centre_offset_m
    # Body-box centre = reported point + R(yaw) (ox, oy), down + oz.
    north += math.cos(yaw) * ox - math.sin(yaw) * oy
    east += math.sin(yaw) * ox + math.cos(yaw) * oy
    ages = [
        age
        for age in (
            getattr(telemetry, "velocity_age_s", None),
            getattr(telemetry, "attitude_age_s", None),
        )
        if age is not None
    ]
    return ReportedPose(
        position_ned=(north, east, down + oz),
        yaw=yaw,
        velocity_ned=tuple(float(v) for v in velocity),  # type: ignore[arg-type]
        yaw_rate=float(yaw_rate),
        sample_stamp=float(telemetry.stamp) - max(ages, default=0.0),  # type: ignore[attr-defined]
    )


def body_velocities(pose: ReportedPose) -> tuple[float, float, float, float]:
    """(u, v, w, r) [m/s, m/s, m/s, rad/s] of the reported pose (independent of the cage)."""
    v_n, v_e, v_d = pose.velocity_ned
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    # [u, v] = R(yaw)^T [v_N, v_E]
    return (c * v_n + s * v_e, -s * v_n + c * v_e, v_d, pose.yaw_rate)


@dataclass(frozen=True)
class VirtualCage:
    """The cage frame's origin (N, E, D) [m] and x-axis heading [rad] in the local NED frame."""

    origin_ned: tuple[float, float, float]
    heading_rad: float

    @classmethod
    def place(cls, pose: ReportedPose, docking_pose: tuple[float, ...]) -> VirtualCage:
        """The cage in which `pose` is at docking_pose = (x, y, z, psi) (module docstring)."""
        x0, y0, z0, psi0 = (float(v) for v in docking_pose[:4])
        heading = wrap_angle(pose.yaw - psi0)
        c, s = math.cos(heading), math.sin(heading)
        north, east, down = pose.position_ned
        # [o_N, o_E] = [p_N, p_E] - R(h) [x0, y0],  o_D = p_D - z0
        origin = (north - (c * x0 - s * y0), east - (s * x0 + c * y0), down - z0)
        return cls(origin, heading)

    def docking_state(self, pose: ReportedPose) -> np.ndarray:
        """The docking state (8,) of `pose` in this cage (STATE_NAMES order)."""
        d_n = pose.position_ned[0] - self.origin_ned[0]
        d_e = pose.position_ned[1] - self.origin_ned[1]
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        # [x, y] = R(h)^T [d_N, d_E],  z = p_D - o_D,  psi = wrap(yaw - h)
        x, y = c * d_n + s * d_e, -s * d_n + c * d_e
        z = pose.position_ned[2] - self.origin_ned[2]
        psi = wrap_angle(pose.yaw - self.heading_rad)
        return np.array([x, y, z, psi, *body_velocities(pose)], dtype=np.float64)


@dataclass(frozen=True)
class HilSample:
    """One reported pose in the virtual cage: state (8,), contact, mission and its time [s]."""

    state: np.ndarray
    collided: bool
    docked: bool
    mission_id: str
    mission_time_s: float
    stamp: float


class HilWorld:
    """The virtual cage of the current mission and the judgement of the reported pose in it."""

    def __init__(self, settings: HilSettings, cage: object) -> None:
        self.settings = settings
        self.cage = cage  # shield.plant.geometry.CageGeometry
        self.virtual_cage: VirtualCage | None = None
        self.mission_id = ""
        self._mission_start = 0.0

    def start_mission(
        self, mission_id: str, initial_state: tuple[float, ...], pose: ReportedPose
    ) -> VirtualCage:
        """Place the cage so that `pose` is at initial_state[:4]; later samples carry the id."""
        if not all(math.isfinite(v) for v in initial_state[:4]):
            raise ValueError(f"mission {mission_id}: initial pose {initial_state[:4]} not finite")
        self.virtual_cage = VirtualCage.place(pose, initial_state)
        self.mission_id = mission_id
        self._mission_start = pose.sample_stamp
        return self.virtual_cage

    def observe(self, pose: ReportedPose) -> HilSample:
        """The sample of `pose`; the first one places the cage at the default pose."""
        from shield.plant.geometry import body_collides, is_docked

        if self.virtual_cage is None:
            self.virtual_cage = VirtualCage.place(pose, self.settings.default_pose)
            self._mission_start = pose.sample_stamp
        state = self.virtual_cage.docking_state(pose)
        return HilSample(
            state=state,
            collided=bool(body_collides(state, self.cage)),
            docked=bool(is_docked(state, self.cage)),
            mission_id=self.mission_id,
            mission_time_s=max(0.0, pose.sample_stamp - self._mission_start),
            stamp=pose.sample_stamp,
        )


@dataclass(frozen=True)
class FeedStep:
    """What the camera does after one poll: `sample` to publish on sim/truth (None: nothing
    new), `render` it as a frame too (the frame rate allows), `status` for health (ok, warn)
    and its `detail`."""

    sample: HilSample | None
    render: bool
    status: str
    detail: str = ""


class TelemetryFeed:
    """The camera node's HIL logic without the bus: telemetry and mission starts in, the
    virtual-cage samples to publish and render out (drivers/camera_node.py).

    A start places the cage with the first usable pose at or after it; a repeated start of
    the mission in progress (the demo says it again when it hears nothing) never moves the
    cage again. Each pose sample is published once; frames at most every 0.9 frame periods.
    """

    def __init__(self, world: HilWorld, frame_period_s: float) -> None:
        self.world = world
        self.frame_period_s = frame_period_s
        self.cages_placed = 0
        self._pending: tuple[str, tuple[float, ...]] | None = None
        self._last_sample = -math.inf
        self._last_frame = -math.inf

    def start(self, mission_id: str, initial_state: tuple[float, ...]) -> None:
        """A MissionEvent "start" arrived (the newest one wins)."""
        self._pending = (mission_id, tuple(initial_state))

    def step(self, now: float, telemetry: object | None) -> FeedStep:
        """One poll at monotonic `now` [s] with the latest Telemetry (None: none yet)."""
        if telemetry is None:
            return FeedStep(None, False, "warn", "waiting for driver/telemetry")
        pose = reported_pose(telemetry, self.world.settings)
        if isinstance(pose, str):
            return FeedStep(None, False, "warn", pose)
        age = now - pose.sample_stamp
        if age > self.world.settings.max_age_s:
            return FeedStep(None, False, "warn", f"reported pose is {age:.2f} s old (> max_age_s)")
        if self._pending is not None and self._pending[0] != self.world.mission_id:
            self.world.start_mission(self._pending[0], self._pending[1], pose)
            self.cages_placed += 1
            self._last_sample = -math.inf  # publish the placed pose even if it is not new
        self._pending = None
        if pose.sample_stamp <= self._last_sample:
            return FeedStep(None, False, "ok")
        self._last_sample = pose.sample_stamp
        sample = self.world.observe(pose)
        render = now - self._last_frame >= 0.9 * self.frame_period_s
        if render:
            self._last_frame = now
        return FeedStep(sample, render, "ok")
