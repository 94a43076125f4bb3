"""sim_stub: the stand-in vehicle (simulation over shield.plant, gymnasium env, MAVLink stub).

`register_envs()` registers the gymnasium environment "rovshield/BlueROVDock-v0" (entry
point "sim_stub.env:BlueROVDockEnv"); nothing heavy happens at import.
"""

from __future__ import annotations

__all__ = ["register_envs", "DOCK_ENV_ID"]

DOCK_ENV_ID = "rovshield/BlueROVDock-v0"


def register_envs() -> None:
    """Register the rovshield gymnasium environments (idempotent)."""
    import gymnasium

    if DOCK_ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=DOCK_ENV_ID,
            entry_point="sim_stub.env:BlueROVDockEnv",
            max_episode_steps=None,
        )
