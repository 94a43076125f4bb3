"""The one mapping from the normalised command to ArduSub's MANUAL_CONTROL (contract section 1).

Command (body frame, each component in [-1, 1]): surge +forward, sway +starboard,
heave +down, yaw +clockwise from above. MANUAL_CONTROL: x, y, r in -1000..1000 and z in
0..1000 with 500 neutral, where z > 500 means *up* in ArduSub. So

    x = 1000 * surge,   y = 1000 * sway,   r = 1000 * yaw,   z = 500 - 500 * heave

The stub (sim_stub/ardusub_input.py) inverts exactly this, through ArduSub's pilot gain and
RC-override PWM, back to the normalised command. Pure functions, no I/O, no pymavlink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "NEUTRAL_COMMAND",
    "NEUTRAL_MANUAL_CONTROL",
    "BadCommandError",
    "ManualControl",
    "NormalisedCommand",
    "command_to_manual_control",
    "validate_command",
]


class BadCommandError(ValueError):
    """A command is non-finite or outside [-1, 1]; the message names the component."""


@dataclass(frozen=True)
class NormalisedCommand:
    """The 4 command components, each in [-1, 1] (order of shield.plant.state.COMMAND_NAMES)."""

    surge: float
    sway: float
    heave: float
    yaw: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.surge, self.sway, self.heave, self.yaw)


@dataclass(frozen=True)
class ManualControl:
    """MANUAL_CONTROL axes as ArduSub reads them: x, y, r in -1000..1000, z in 0..1000."""

    x: int
    y: int
    z: int
    r: int


NEUTRAL_COMMAND = NormalisedCommand(0.0, 0.0, 0.0, 0.0)
NEUTRAL_MANUAL_CONTROL = ManualControl(0, 0, 500, 0)


def validate_command(surge: float, sway: float, heave: float, yaw: float) -> NormalisedCommand:
    """Check a command component by component; raise BadCommandError naming the bad one.

    Non-finite numbers and values outside [-1, 1] are bad input (they never become thrust).
    """
    values = {"surge": surge, "sway": sway, "heave": heave, "yaw": yaw}
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BadCommandError(f"command.{name}: must be a number, got {value!r}")
        if not math.isfinite(value):
            raise BadCommandError(f"command.{name}: must be finite, got {value}")
        if not -1.0 <= value <= 1.0:
            raise BadCommandError(f"command.{name}: {value} is outside [-1, 1]")
    return NormalisedCommand(float(surge), float(sway), float(heave), float(yaw))


def command_to_manual_control(command: NormalisedCommand) -> ManualControl:
    """The contract mapping; rounds to the nearest MANUAL_CONTROL unit.

    The command must already be validated (validate_command); the result is clamped to the
    message's ranges anyway so that a rounding edge never leaves them.
    """

    def axis(value: float) -> int:
        # x = 1000 * value, clamped to -1000..1000
        return max(-1000, min(1000, round(1000.0 * value)))

    # z = 500 - 500 * heave   (heave +down, z > 500 = up)
    z = max(0, min(1000, round(500.0 - 500.0 * command.heave)))
    return ManualControl(x=axis(command.surge), y=axis(command.sway), z=z, r=axis(command.yaw))
