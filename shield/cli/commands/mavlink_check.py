"""`rovshield mavlink-check CONNECTION`: bench check of an ArduSub vehicle (or the stub).

Waits for the heartbeat, sets MANUAL, arms, sends forward surge (x = 500) for 3 s, reads back
attitude, depth and (when present) local position, sends neutral, disarms. Exit 0 only if
every step worked (and, when the vehicle reports a local position, it moved).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

NAME = "mavlink-check"
HELP = "Bench-check a vehicle over MAVLink: heartbeat, MANUAL, arm, surge 3 s, disarm."

# With a position source, a working vehicle moves at least this far in the surge window [m].
_MIN_MOVE_M = 0.05


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("connection", metavar="CONNECTION", help="e.g. tcp:127.0.0.1:5760")
    parser.add_argument("--backend", choices=("pymavlink", "mavsdk"), default=None)
    parser.add_argument("--config", default=None, help="driver settings (configs/driver.toml)")
    parser.add_argument("--signing-key-file", default=None, help="MAVLink 2 signing key file")
    parser.add_argument("--timeout", type=float, default=10.0, help="heartbeat wait [s]")
    parser.add_argument("--surge-seconds", type=float, default=3.0, help="surge duration [s]")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _wait_armed(driver, armed: bool, timeout_s: float, after: float) -> bool:
    """True once a heartbeat received after `after` (monotonic s) shows the armed state."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        heartbeat = driver.telemetry().heartbeat
        if heartbeat is not None and heartbeat.armed == armed and heartbeat.stamp > after:
            return True
        time.sleep(0.05)
    return False


def _hold(driver, surge: float, seconds: float) -> None:
    """Submit the same command at 20 Hz for `seconds` (faster than the dead-man timeout)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.submit_command(surge, 0.0, 0.0, 0.0)
        time.sleep(0.05)


def _check(args: argparse.Namespace, report: dict) -> None:
    from drivers.mavlink_driver import DriverError, load_driver_settings, make_driver

    overrides: dict[str, object] = {"connection": args.connection}
    if args.backend:
        overrides["backend"] = args.backend
    if args.signing_key_file:
        overrides["signing_key_file"] = args.signing_key_file
    settings = load_driver_settings(args.config, **overrides)
    errors = report["errors"]
    with make_driver(settings) as driver:
        try:
            driver.wait_heartbeat(args.timeout)
            report["heartbeat"] = True
        except DriverError as err:
            errors.append(str(err))
            return
        try:
            driver.set_mode("MANUAL")
            report["mode_set"] = True
        except DriverError as err:
            errors.append(str(err))
        try:
            asked = time.monotonic()
            driver.arm()
            report["armed"] = _wait_armed(driver, True, 3.0, asked)
            if not report["armed"]:
                errors.append("arm was acknowledged but the heartbeat never showed armed")
        except DriverError as err:
            errors.append(str(err))
        if not report["armed"]:
            return
        before = driver.telemetry().local_position
        _hold(driver, 0.5, args.surge_seconds)  # x = 500
        seen = driver.telemetry()
        after = seen.local_position
        if seen.attitude is not None:
            a = seen.attitude
            report["attitude_rad"] = {"roll": a.roll, "pitch": a.pitch, "yaw": a.yaw}
        else:
            errors.append("no ATTITUDE received")
        if seen.depth is not None:
            report["depth_m"] = seen.depth.depth_m
        else:
            errors.append("no SCALED_PRESSURE2 (depth) received")
        if before is not None and after is not None:
            moved = math.dist((before.x, before.y, before.z), (after.x, after.y, after.z))
            report["moved_m"] = moved
            report["local_position_m"] = [after.x, after.y, after.z]
            if moved < _MIN_MOVE_M:
                errors.append(f"vehicle moved only {moved:.3f} m under surge x=500")
        _hold(driver, 0.0, 0.3)
        try:
            asked = time.monotonic()
            driver.disarm()
            report["disarmed"] = _wait_armed(driver, False, 3.0, asked)
            if not report["disarmed"]:
                errors.append("disarm was acknowledged but the heartbeat still shows armed")
        except DriverError as err:
            errors.append(str(err))
        report["status_texts"] = [t.text for t in driver.telemetry().status_texts]


def run(args: argparse.Namespace) -> int:
    from drivers.mavlink_transport import TransportError, parse_endpoint
    from drivers.mavlink_wire import SigningKeyError
    from shield.plant.config_io import ConfigError

    report: dict = {
        "heartbeat": False,
        "armed": False,
        "mode_set": False,
        "moved_m": None,
        "disarmed": False,
        "errors": [],
    }
    try:
        parse_endpoint(args.connection)
        if not (math.isfinite(args.timeout) and args.timeout > 0):
            raise ValueError(f"--timeout: {args.timeout} must be > 0")
        if not (math.isfinite(args.surge_seconds) and 0 < args.surge_seconds <= 30):
            raise ValueError(f"--surge-seconds: {args.surge_seconds} is outside (0, 30]")
        _check(args, report)
    except (TransportError, ConfigError, SigningKeyError, ValueError) as err:
        print(f"rovshield mavlink-check: {err}", file=sys.stderr)
        return 2
    ok = all(report[k] for k in ("heartbeat", "armed", "mode_set", "disarmed"))
    ok = ok and not report["errors"]
    if args.json:
        print(json.dumps(report))
    else:
        for key in ("heartbeat", "mode_set", "armed", "disarmed"):
            print(f"{key:10s} {'ok' if report[key] else 'FAILED'}")
        moved = report["moved_m"]
        print(f"moved      {'n/a (no local position)' if moved is None else f'{moved:.2f} m'}")
        if "depth_m" in report:
            print(f"depth      {report['depth_m']:.2f} m")
        if "attitude_rad" in report:
            att = report["attitude_rad"]
            print(
                f"attitude   roll {att['roll']:.3f} pitch {att['pitch']:.3f} yaw {att['yaw']:.3f}"
            )
        for error in report["errors"]:
            print(f"error      {error}")
    return 0 if ok else 1
