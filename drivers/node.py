"""The driver node: approved commands in (rov/<v>/shield/command), MAVLink out, telemetry back.

`rovshield node driver --config configs/driver.toml`. It subscribes to the approved-command
key only (the bus ACL lets only the shield put there), feeds each Command with its own stamp
and scheduled instant (apply_at: the driver sends it at that instant; late -> rejected) to
the driver's dead-man gate, and publishes Telemetry on driver/telemetry at
`node.telemetry_rate_hz` (default 25 Hz) and its Health at 1 Hz (bus.node). Stale, missing or
bad commands become neutral MANUAL_CONTROL (drivers/command_gate.py); health says "warn"
while the vehicle link is down.

Optional [node] table of the config file:
    telemetry_rate_hz = 25.0
    mode = "MANUAL"          # set once the vehicle is first heard ("" = leave it)
    arm_on_start = false     # arm once the vehicle is first heard (retried every 2 s until
                             # acknowledged; never re-armed automatically after a disarm)
    deadman_mode = "POSHOLD"   # asked for when approved commands stop (the dead-man fires),
                             # the mode left asked back when they resume ("" = never;
                             # drivers/deadman_hold.py)
    deadman_fallback_mode = "ALT_HOLD"  # instead, once the vehicle refuses deadman_mode
    unverified_hold_s = 0.1  # the same hold after this long of nothing but the shield's
                             # unverified neutral (perception dead, nothing proven)
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

from bus import keys
from bus.messages import Command, Telemetry
from bus.node import NodeConfig, run_node
from drivers.command_gate import load_schedule_settings
from drivers.deadman_hold import DeadmanHold, UnverifiedNeutralWatch
from drivers.mavlink_driver import DriverError, load_driver_settings, make_driver
from drivers.telemetry import TelemetrySnapshot, mode_number

__all__ = ["main", "telemetry_message"]

_LOG = logging.getLogger("rovshield.driver.node")
# 25 Hz: the gyro and DVL samples perception fuses at most 40 ms old at a camera frame
# (at 10 Hz the yaw-rate interval near the cage was 2-3x wider)
_DEFAULT_TELEMETRY_HZ = 25.0
# Health says "warn" this long after a scheduled send woke up later than the proof covers.
_LATE_WARN_S = 5.0


def telemetry_message(
    snapshot: TelemetrySnapshot,
    stats: dict[str, Any],
    now: float,
    seq: int,
    holding: bool = False,
    acknowledged: dict[str, Any] | None = None,
) -> Telemetry:
    """The bus Telemetry for the driver's current view (pure: tests call it directly).

    holding: Telemetry.holding (see _request_mode). acknowledged: the last mode set, {"mode",
    "at"}: ArduSub acknowledges once it is in the mode, its HEARTBEAT says so up to 1 s later,
    so until a newer heartbeat that mode is the one reported."""
    heartbeat, attitude, position = snapshot.heartbeat, snapshot.attitude, snapshot.local_position
    mode = heartbeat.mode if heartbeat is not None else "UNKNOWN"
    if heartbeat is not None and acknowledged and heartbeat.stamp < acknowledged["at"]:
        mode = acknowledged["mode"]
    pose = None
    if position is not None and attitude is not None:
        pose = (position.x, position.y, position.z, attitude.yaw)
    sent_values = stats.get("last_sent_command")
    sent = None
    if sent_values is not None:
        sent = Command.from_values(sent_values, stamp=now, seq=seq, source="driver")
    age = stats.get("last_command_age_s")
    # Rate sensors for perception (gyro yaw rate, DVL velocity); non-finite values are left out.
    yaw_rate = attitude.yawspeed if attitude is not None else None
    yaw_rate = yaw_rate if yaw_rate is not None and math.isfinite(yaw_rate) else None
    velocity = None
    if position is not None:
        ned = (position.vx, position.vy, position.vz)
        velocity = ned if all(math.isfinite(value) for value in ned) else None
    return Telemetry(
        stamp=now,
        seq=seq,
        connected=bool(stats.get("link_up", False)),
        armed=bool(heartbeat.armed) if heartbeat is not None else False,
        mode=mode,
        holding=holding,
        roll=attitude.roll if attitude is not None else None,
        pitch=attitude.pitch if attitude is not None else None,
        yaw=attitude.yaw if attitude is not None else None,
        depth_m=snapshot.depth.depth_m if snapshot.depth is not None else None,
        pose=pose,
        battery_v=snapshot.system_status.voltage_v if snapshot.system_status else None,
        sent=sent,
        command_age_s=float(age) if age is not None and age >= 0 else None,
        heartbeat_age_s=now - heartbeat.stamp if heartbeat is not None else None,
        deadman=bool(stats.get("deadman_neutral", True)),
        yaw_rate_rad_s=yaw_rate,
        attitude_age_s=max(0.0, now - attitude.stamp) if yaw_rate is not None else None,
        velocity_ned=velocity,
        velocity_age_s=max(0.0, now - position.stamp) if velocity is not None else None,
    )


def _start_vehicle(driver: Any, mode: str, arm: bool) -> bool:
    """Set the mode and arm as configured; True when done (False: try again later)."""
    try:
        if mode:
            driver.set_mode(mode)
        if arm:
            driver.arm()
    except DriverError as err:
        _LOG.warning("vehicle start failed, retrying: %s", err)
        return False
    _LOG.info("vehicle started (mode %s, armed %s)", mode or "unchanged", arm)
    return True


def _request_mode(
    driver: Any,
    hold: DeadmanHold,
    name: str,
    holding: threading.Event,
    announce_s: float,
    acknowledged: dict[str, Any],
) -> None:
    """Ask for a mode (a dead-man hold or its release), off the node's loop: set_mode waits
    for the COMMAND_ACK.

    `holding` (reported in Telemetry.holding) is set `announce_s` before a hold is asked for,
    so that perception and the shield know of it before it acts, and cleared only once the way
    back is acknowledged; from then on only commands decided after it are forwarded (the
    shield verified nothing meanwhile: it waits for the hold's end, shield/runtime/
    vehicle_mode.py)."""
    entering = name == hold.hold_mode
    try:
        if entering:
            holding.set()
            time.sleep(announce_s)
        driver.set_mode(name)
        acknowledged.update(mode=name, at=time.monotonic())  # see telemetry_message
        _LOG.warning("dead-man: vehicle mode %s", name)
        if not entering:
            driver.gate.require_fresh_after(time.monotonic())
            holding.clear()
    except DriverError as err:
        hold.request_failed(name)
        if entering:  # not held (a hold that took effect all the same shows in the mode)
            holding.clear()
        _LOG.warning("dead-man: mode %s not set: %s", name, err)


def main(config: NodeConfig) -> int:
    """Run the driver node until SIGTERM/SIGINT."""
    from bus.config import ConfigError

    try:
        settings = load_driver_settings(config.config_path or None)
        schedule = load_schedule_settings(config.config_path or None)
        node_table = config.settings.get("node", {}) if config.settings else {}
        rate = float(node_table.get("telemetry_rate_hz", _DEFAULT_TELEMETRY_HZ))
        if not 0.5 <= rate <= 50.0:
            raise ValueError(f"key 'node.telemetry_rate_hz': {rate} is outside [0.5, 50]")
        mode = node_table.get("mode", "")
        if mode:
            mode_number(mode)
        try:
            hold = DeadmanHold(
                node_table.get("deadman_mode", "POSHOLD"),
                node_table.get("deadman_fallback_mode", "ALT_HOLD"),
            )
        except ValueError as err:
            raise ValueError(
                f"key 'node.deadman_mode' or 'node.deadman_fallback_mode': {err}"
            ) from err
        try:
            unverified = UnverifiedNeutralWatch(float(node_table.get("unverified_hold_s", 0.1)))
        except (TypeError, ValueError) as err:
            raise ValueError(f"key 'node.unverified_hold_s': {err}") from err
        arm_on_start = node_table.get("arm_on_start", False)
        if not isinstance(arm_on_start, bool):
            raise ValueError(
                f"key 'node.arm_on_start': must be true or false, got {arm_on_start!r}"
            )
    except (ValueError, TypeError) as err:  # shield.plant's ConfigError is a ValueError
        raise ConfigError(f"{config.config_path or 'configs/driver.toml'}: {err}") from err
    driver = make_driver(settings)
    driver.configure_schedule(schedule)
    with run_node(config) as node, driver:

        def on_command(received: Any) -> None:
            command: Command = received.message
            unverified.observe(command.source, command.stamp)
            reason = driver.submit_command(
                *command.as_tuple(), stamp=command.stamp, apply_at=command.apply_at
            )
            if reason is not None:
                node.metrics["commands_rejected"] = float(driver.stats()["commands_rejected"])

        node.subscriber(keys.SHIELD_COMMAND, Command, on_command)
        telemetry = node.publisher(keys.DRIVER_TELEMETRY, Telemetry)
        period = 1.0 / rate
        start_pending = bool(mode) or arm_on_start
        mode_request = None
        next_start_try = 0.0
        unproven_seen, unproven_warn_until = 0, 0.0
        holding = threading.Event()  # Telemetry.holding (see _request_mode)
        acknowledged: dict[str, Any] = {}  # the last mode set: {"mode", "at"}
        while node.sleep(period):
            node.tick()
            if start_pending and driver.link_up and time.monotonic() >= next_start_try:
                next_start_try = time.monotonic() + 2.0
                start_pending = not _start_vehicle(driver, mode, arm_on_start)
            stats, snapshot = driver.stats(), driver.telemetry()
            heartbeat = snapshot.heartbeat
            if heartbeat is not None and (mode_request is None or not mode_request.is_alive()):
                neutral = stats.get("last_neutral_reason") if stats.get("deadman_neutral") else None
                neutral = neutral or unverified.reason(time.monotonic())
                wanted = hold.update(heartbeat.armed, heartbeat.mode, neutral)
                if wanted is None and hold.left_mode is None:
                    holding.clear()  # not holding (an operator's mode is the guard's concern)
                if wanted is not None:
                    mode_request = threading.Thread(
                        target=_request_mode,
                        args=(driver, hold, wanted, holding, 2.0 * period, acknowledged),
                        daemon=True,
                    )
                    mode_request.start()
            now = time.monotonic()
            telemetry.put(
                telemetry_message(
                    snapshot, stats, now, telemetry.next_seq(), holding.is_set(), acknowledged
                )
            )
            for name in ("manual_control_sent", "manual_control_neutral", "link_losses",
                         "scheduled_sends", "schedule_max_late_s",
                         "schedule_late_sends", "schedule_unproven_sends"):  # fmt: skip
                node.metrics[name] = float(stats.get(name, 0) or 0)
            unproven = int(stats.get("schedule_unproven_sends", 0) or 0)
            if unproven > unproven_seen:
                unproven_seen, unproven_warn_until = unproven, now + _LATE_WARN_S
                _LOG.warning(
                    "%d scheduled sends so far woke up later than the shield's proof covers "
                    "([schedule] proof_jitter_s; max %.1f ms late)",
                    unproven, 1e3 * float(stats.get("schedule_max_late_s", 0.0)),
                )  # fmt: skip
            if not stats.get("link_up"):
                node.set_status("warn", f"no vehicle link on {settings.connection}")
            elif now < unproven_warn_until:
                node.set_status("warn", f"{unproven} scheduled sends later than the proof covers")
            else:
                node.set_status("ok", str(stats.get("last_neutral_reason") or ""))
    return 0
