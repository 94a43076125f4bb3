"""The demo's main job: prepare, launch, fly, summarise, report (see shield.cli demo)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from shield.demo.launch import prepare_run, running_system
from shield.demo.missions import MissionResult, MissionRunner, summarise

__all__ = ["DemoError", "fly_configuration", "hil_note", "run_demo"]


class DemoError(RuntimeError):
    """The system could not be brought up or flown (the message says which part)."""


def _log(message: str, quiet: bool) -> None:
    if not quiet:
        print(message, file=sys.stderr, flush=True)


def fly_configuration(
    folder: Path,
    shield_on: bool,
    initial_states: np.ndarray,
    mission_timeout_s: float,
    vehicle: str | None,
    quiet: bool,
) -> tuple[list[MissionResult], Path]:
    """Bring the system up in `folder`, fly every mission, bring it down; results and logs."""
    from bus.config import load_bus_config
    from bus.session import BusConnectError, open_session

    run = prepare_run(folder, shield_on, vehicle)
    label = "shield" if shield_on else "no shield"
    results: list[MissionResult] = []
    with running_system(run) as supervisor:
        try:
            session = open_session(load_bus_config(run.bus_config), "observer")
        except BusConnectError as err:
            raise DemoError(f"cannot reach the bus router: {err}") from err
        with session:
            vehicle_name = load_bus_config(run.bus_config).vehicle
            runner = MissionRunner(session, vehicle_name, hil=vehicle is not None)
            try:
                if not runner.wait_for_truth(60.0):
                    dead = [name for name, code in supervisor.exited()]
                    what = (
                        f"no reported pose from the vehicle at {vehicle} in the virtual cage "
                        "(does it stream LOCAL_POSITION_NED and ATTITUDE? camera health says)"
                        if vehicle
                        else "no sim truth"
                    )
                    raise DemoError(f"{what} within 60 s (exited nodes: {dead or 'none'})")
                time.sleep(3.0)  # let the driver arm and perception lock on
                for i, state in enumerate(initial_states):
                    mission_id = f"{'shield' if shield_on else 'noshield'}-{i:03d}"
                    result = runner.fly(mission_id, state, mission_timeout_s)
                    results.append(result)
                    _log(
                        f"[{label}] mission {i + 1}/{len(initial_states)}: {result.outcome} "
                        f"after {result.duration_s:.1f} s, {result.vetoes} vetoes",
                        quiet,
                    )
                    exited = supervisor.exited()
                    if exited:
                        raise DemoError(f"node(s) exited during the run: {exited}")
                time.sleep(1.5)  # the recorder flushes every second
            finally:
                runner.close()
    return results, run.log_folder


def _cell(value: object) -> str:
    if value is None:
        return "-"
    return f"{value:.1f}" if isinstance(value, float) else str(value)


def hil_note(vehicle: str | None) -> str | None:
    """The line that marks a hardware-in-the-loop run's results (None for the stub)."""
    if vehicle is None:
        return None
    return (
        f"HIL: vehicle {vehicle}; docked / collided judged from its reported pose in a virtual cage"
    )


def _table(summaries: dict[str, dict], vehicle: str | None = None) -> str:
    rows = ["missions", "docked", "collisions", "timeouts", "vetoes"]
    rows += ["decision_ms_p50", "decision_ms_p99"]
    names = list(summaries)
    note = hil_note(vehicle)
    lines = [note] if note else []
    lines.append(f"{'':18}" + "".join(f"{n:>14}" for n in names))
    for row in rows:
        lines.append(f"{row:18}" + "".join(f"{_cell(summaries[n][row]):>14}" for n in names))
    return "\n".join(lines)


def run_demo(args: argparse.Namespace) -> int:
    """Fly the demo's configurations; print the table or JSON; write the report."""
    from shield.plant import load_profile

    out = Path(args.out or f"runs/demo-{datetime.now(UTC):%Y%m%dT%H%M%SZ}").resolve()
    profile = load_profile()
    initial_states = profile.sample(np.random.default_rng(args.seed), args.missions)
    configurations = []
    if not args.no_shield:
        configurations.append(("shield", True))
    if not args.shield_only:
        configurations.append(("no_shield", False))
    summaries: dict[str, dict] = {}
    all_results: dict[str, list[MissionResult]] = {}
    for name, shield_on in configurations:
        results, logs = fly_configuration(
            out / name, shield_on, initial_states, args.mission_timeout, args.vehicle, args.json
        )
        all_results[name] = results
        summaries[name] = {**summarise(results, str(logs)), "hil": args.vehicle is not None}
    from shield.demo.report import write_report

    report = write_report(out, summaries, all_results, hil_note(args.vehicle))
    if args.json:
        mode = {"mode": "hil" if args.vehicle else "stub", "vehicle": args.vehicle}
        print(json.dumps({**summaries, **mode, "report": str(report)}))
    else:
        print(_table(summaries, args.vehicle))
        print(f"report: {report}")
    return 0
