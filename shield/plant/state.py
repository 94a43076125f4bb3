"""The docking state and the command: names, order and sizes (contract section 1).

Importable without numpy: every part of rovshield uses these tuples to index states and
commands, so the order here is the order everywhere.

State (cage frame C: origin at the centre of the open face, x into the cage, y starboard,
z down):
    x, y, z   position of the body-box centre in C [m]
    psi       yaw of the body x axis relative to C's x axis [rad] (+ clockwise from above)
    u, v, w   body-frame surge, sway, heave velocity [m/s]
    r         yaw rate [rad/s]
Command (body frame, each in [-1, 1]): surge +forward, sway +starboard, heave +down,
yaw +clockwise seen from above (same sign as psi).
"""

from __future__ import annotations

__all__ = [
    "STATE_NAMES",
    "COMMAND_NAMES",
    "N_STATES",
    "N_COMMANDS",
    "STATE_INDEX",
    "COMMAND_INDEX",
]

STATE_NAMES: tuple[str, ...] = ("x", "y", "z", "psi", "u", "v", "w", "r")
COMMAND_NAMES: tuple[str, ...] = ("surge", "sway", "heave", "yaw")
N_STATES = 8
N_COMMANDS = 4

# name -> position, e.g. state[..., STATE_INDEX["psi"]]
STATE_INDEX: dict[str, int] = {name: i for i, name in enumerate(STATE_NAMES)}
COMMAND_INDEX: dict[str, int] = {name: i for i, name in enumerate(COMMAND_NAMES)}
