"""shield/plant: the BlueROV2 dynamics and the cage geometry, written once.

Public API (contract section 5), imported lazily so that `shield.plant.state` stays light:
    STATE_NAMES, COMMAND_NAMES, N_STATES, N_COMMANDS            (shield.plant.state)
    VehicleParams, load_vehicle                                  (shield.plant.params)
    state_derivative, BlueROVDynamics, saturate_command          (shield.plant.dynamics)
    CageGeometry, load_cage, body_collides, is_docked            (shield.plant.geometry)
    box_may_collide, box_collision_verdicts, CageCollisionCheck  (shield.plant.box_check)
    SimulationResult, rk4_period                                 (shield.plant.simulate)
The batched simulator is `from shield.plant.simulate import simulate` (not re-exported here:
the package attribute `simulate` would clash with the submodule of that name).
    OperationalProfile, load_profile                             (shield.plant.profile)
    ConfigError                                                  (shield.plant.config_io)
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "STATE_NAMES": "state",
    "COMMAND_NAMES": "state",
    "N_STATES": "state",
    "N_COMMANDS": "state",
    "VehicleParams": "params",
    "load_vehicle": "params",
    "state_derivative": "dynamics",
    "BlueROVDynamics": "dynamics",
    "saturate_command": "dynamics",
    "CageGeometry": "geometry",
    "load_cage": "geometry",
    "body_collides": "geometry",
    "is_docked": "geometry",
    "box_may_collide": "box_check",
    "box_collision_verdicts": "box_check",
    "CageCollisionCheck": "box_check",
    "SimulationResult": "simulate",
    "rk4_period": "simulate",
    "OperationalProfile": "profile",
    "load_profile": "profile",
    "ConfigError": "config_io",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'shield.plant' has no attribute {name!r}")
    module = importlib.import_module(f"shield.plant.{_EXPORTS[name]}")
    return getattr(module, name)
