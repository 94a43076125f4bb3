"""perception.node.AppliedCommands: which approved command the filter's prediction uses."""

from __future__ import annotations

from bus.messages import Command
from bus.pubsub import Received
from perception.node import COMMAND_FRESH_S, AppliedCommands


def _received(surge: float, received: float, apply_at: float | None = None) -> Received:
    message = Command.from_values(
        [surge, 0.0, 0.0, 0.0], stamp=received - 0.01, seq=0, source="shield", apply_at=apply_at
    )
    return Received(message=message, key="rov/x/shield/command", received=received, payload=b"")


def test_a_scheduled_command_acts_from_its_apply_at_not_on_arrival() -> None:
    applied = AppliedCommands()
    applied.observe(_received(0.1, received=10.00))  # no schedule: acts on arrival
    applied.observe(_received(0.5, received=10.05, apply_at=10.09))
    assert applied.at(10.06) == (0.1, 0.0, 0.0, 0.0)  # the previous one still acts
    assert applied.at(10.09) == (0.5, 0.0, 0.0, 0.0)
    assert applied.at(10.20) == (0.5, 0.0, 0.0, 0.0)


def test_the_same_sample_seen_twice_is_recorded_once_and_unknown_before_any() -> None:
    applied = AppliedCommands()
    assert applied.at(5.0) is None
    sample = _received(0.3, received=5.0, apply_at=5.1)
    applied.observe(sample)
    applied.observe(sample)
    applied.observe(None)
    assert applied.at(5.05) is None  # nothing has started yet
    assert applied.at(5.1) == (0.3, 0.0, 0.0, 0.0)


def test_a_command_older_than_the_dead_man_is_unknown() -> None:
    applied = AppliedCommands()
    applied.observe(_received(0.2, received=1.0, apply_at=1.1))
    assert applied.at(1.1 + COMMAND_FRESH_S - 1e-9) == (0.2, 0.0, 0.0, 0.0)
    assert applied.at(1.1 + COMMAND_FRESH_S + 0.01) is None


def test_a_newer_schedule_replaces_a_pending_one_it_precedes() -> None:
    applied = AppliedCommands()
    applied.observe(_received(0.2, received=1.0, apply_at=1.3))
    applied.observe(_received(0.7, received=1.05, apply_at=1.2))  # re-planned, starts sooner
    assert applied.at(1.25) == (0.7, 0.0, 0.0, 0.0)
    assert applied.at(1.35) == (0.7, 0.0, 0.0, 0.0)
