"""Flying docking missions over the bus: put the vehicle at a start, watch until it ends.

A mission starts with a MissionEvent "start" on rov/<vehicle>/mission carrying the initial
state; the sim node moves the vehicle there and tags its SimTruth with the mission id, the
perception node restarts its filter. The mission ends at the first docked or collided truth,
or at the timeout, with a MissionEvent "end" carrying the outcome (the reliability tool reads
both from the log).

Hardware in the loop (`hil=True`): a real vehicle cannot be moved. The camera node places the
virtual cage so that the vehicle's reported pose is the drawn (x, y, z, psi) and tags its
sim/truth (the reported pose in that cage) with the mission id; the velocities are whatever the
vehicle has, so the start event carries the drawn pose with the body velocities (u, v, w, r)
of the latest driver/telemetry (shield.demo.hil.body_velocities).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bus import keys
from bus.messages import MissionEvent, ShieldDecision, SimTruth, Telemetry

__all__ = ["MissionResult", "MissionRunner", "summarise"]


@dataclass
class MissionResult:
    """What happened in one mission. decision_ms: compute time of every shield decision."""

    mission_id: str
    initial_state: tuple[float, ...]
    outcome: str
    duration_s: float
    vetoes: int = 0
    decisions: int = 0
    decision_ms: list[float] = field(default_factory=list)
    # compute time of the decisions that ran a verification (not those that failed closed
    # on their inputs in microseconds): what the latency figures are about
    verify_ms: list[float] = field(default_factory=list)
    trajectory: list[tuple[float, ...]] = field(default_factory=list)


class MissionRunner:
    """Publishes mission events and watches sim truth and shield decisions (one bus session)."""

    def __init__(self, session, vehicle: str, hil: bool = False) -> None:
        from bus.pubsub import Publisher, Subscriber

        self.hil = hil
        self._lock = threading.Lock()
        self._current: MissionResult | None = None
        self._truth: SimTruth | None = None
        self._missions = Publisher(session, keys.key(vehicle, keys.MISSION), MissionEvent)
        self._subs = [
            Subscriber(session, keys.key(vehicle, keys.SIM_TRUTH), SimTruth, self._on_truth),
            Subscriber(
                session, keys.key(vehicle, keys.SHIELD_DECISION), ShieldDecision, self._on_decision
            ),
        ]
        self._telemetry = Subscriber(session, keys.key(vehicle, keys.DRIVER_TELEMETRY), Telemetry)
        self._subs.append(self._telemetry)

    def _on_truth(self, received) -> None:
        with self._lock:
            self._truth = received.message
            mission = self._current
            if mission is not None and received.message.mission_id == mission.mission_id:
                mission.trajectory.append(received.message.state)

    def _on_decision(self, received) -> None:
        decision: ShieldDecision = received.message
        with self._lock:
            mission = self._current
            if mission is None:
                return
            mission.decisions += 1
            mission.decision_ms.append(decision.compute_ms)
            if decision.verdict != "fail_closed" or "deadline overrun" in decision.reason:
                mission.verify_ms.append(decision.compute_ms)
            if decision.verdict == "veto":
                mission.vetoes += 1

    def wait_for_truth(self, timeout_s: float) -> bool:
        """True once the sim's truth is heard (the system is up)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._truth is not None:
                    return True
            time.sleep(0.05)
        return False

    def reported_velocities(self) -> tuple[float, float, float, float] | None:
        """(u, v, w, r) of the latest driver telemetry, None when it reports no pose."""
        from shield.demo.hil import HilSettings, body_velocities, reported_pose

        got = self._telemetry.latest()
        pose = reported_pose(got.message, HilSettings()) if got is not None else None
        return None if pose is None or isinstance(pose, str) else body_velocities(pose)

    def fly(self, mission_id: str, initial_state: np.ndarray, timeout_s: float) -> MissionResult:
        """Fly one mission from `initial_state` (8,) and return its result (HIL: the drawn
        pose with the vehicle's own velocities, see the module docstring)."""
        state = tuple(float(v) for v in initial_state)
        if self.hil:
            velocities = self.reported_velocities()
            state = state[:4] + (velocities if velocities is not None else state[4:])
        result = MissionResult(mission_id, state, "timeout", 0.0)
        start_event = MissionEvent(
            stamp=time.monotonic(),
            seq=self._missions.next_seq(),
            event="start",
            mission_id=mission_id,
            initial_state=state,
        )
        with self._lock:
            self._current = result
        self._missions.put(start_event)
        started = time.monotonic()
        acknowledged = False
        while time.monotonic() - started < timeout_s:
            time.sleep(0.02)
            with self._lock:
                truth = self._truth
            if truth is None or truth.mission_id != mission_id:
                if not acknowledged and time.monotonic() - started > 1.0:
                    self._missions.put(start_event)  # the sim may have missed it: say it again
                    started = time.monotonic()
                    acknowledged = True
                continue
            acknowledged = True
            if truth.collided or truth.docked:
                result.outcome = "collision" if truth.collided else "docked"
                break
        result.duration_s = time.monotonic() - started
        with self._lock:
            self._current = None
        self._missions.put(
            MissionEvent(
                stamp=time.monotonic(),
                seq=self._missions.next_seq(),
                event="end",
                mission_id=mission_id,
                initial_state=state,
                outcome=result.outcome,
            )
        )
        return result

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
        self._missions.close()


def summarise(results: list[MissionResult], log: str) -> dict:
    """The demo's per-configuration summary (the `--json` keys of the issue)."""
    times = np.array([ms for r in results for ms in r.verify_ms], dtype=float)
    decisions = sum(len(r.decision_ms) for r in results)
    return {
        "missions": len(results),
        "docked": sum(r.outcome == "docked" for r in results),
        "collisions": sum(r.outcome == "collision" for r in results),
        "timeouts": sum(r.outcome == "timeout" for r in results),
        "vetoes": sum(r.vetoes for r in results),
        "decisions": decisions,
        "verifying_decisions": int(times.size),  # the decision_ms percentiles are over these
        "decision_ms_p50": float(np.percentile(times, 50)) if times.size else None,
        "decision_ms_p99": float(np.percentile(times, 99)) if times.size else None,
        "log": log,
    }
