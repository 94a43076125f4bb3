"""Batched numerical simulation over `state_derivative`: RK4, command held per control period.

One generic integrator (`rk4_period`) works on a list of 8 components that are floats (the
gymnasium env, one vehicle, fast) or arrays (B,) (Monte Carlo, 10^5 vehicles at once).
`simulate` runs a closed loop: every control period it asks `policy_fn(states (B, 8)) ->
commands (B, 4)`, saturates the command into [-1, 1]^4 and integrates `substeps` RK4 steps.
With a cage it also tracks collisions (checked after every RK4 sub-step) and docking (checked
at the sampling instants); a vehicle that collided or docked is frozen from then on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shield.plant.dynamics import saturate_command, state_derivative
from shield.plant.geometry import CageGeometry, body_collides, is_docked
from shield.plant.numpy_ops import PLANT_NUMPY_OPS
from shield.plant.params import VehicleParams
from shield.plant.state import N_COMMANDS, N_STATES

__all__ = ["rk4_period", "simulate", "SimulationResult", "MATH_OPS"]


class _MathOps:
    """ops for plain Python floats (faster than numpy for one vehicle)."""

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)

    @staticmethod
    def signed_square(x: float) -> float:
        return x * abs(x)

    @staticmethod
    def clip(x: float, lo: float, hi: float) -> float:
        return min(max(x, lo), hi)


MATH_OPS = _MathOps()


def rk4_period(
    state: Sequence[Any],
    command: Sequence[Any],
    params: VehicleParams,
    dt: float,
    substeps: int,
    ops: Any = PLANT_NUMPY_OPS,
    on_substep: Callable[[list[Any]], None] | None = None,
) -> list[Any]:
    """Integrate dt [s] with `substeps` classical RK4 steps, command held; components in/out.

    s_{k+1} = s_k + h/6 (k1 + 2 k2 + 2 k3 + k4),  h = dt / substeps
    """
    h = dt / substeps
    s = list(state)
    for _ in range(substeps):
        k1 = state_derivative(s, command, params, ops)
        k2 = state_derivative(
            [a + 0.5 * h * b for a, b in zip(s, k1, strict=True)], command, params, ops
        )
        k3 = state_derivative(
            [a + 0.5 * h * b for a, b in zip(s, k2, strict=True)], command, params, ops
        )
        k4 = state_derivative([a + h * b for a, b in zip(s, k3, strict=True)], command, params, ops)
        s = [
            a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
        ]
        if on_substep is not None:
            on_substep(s)
    return s


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of `simulate` for B vehicles.

    states (B, steps + 1, 8) and commands (B, steps, 4) when record=True, else None;
    final_states (B, 8); collided, docked bool (B,); collision_step, docked_step int (B,)
    (the control step during which it happened, 1-based; -1 if never).
    """

    states: np.ndarray | None
    commands: np.ndarray | None
    final_states: np.ndarray
    collided: np.ndarray
    docked: np.ndarray
    collision_step: np.ndarray
    docked_step: np.ndarray


def simulate(
    state0: np.ndarray,
    policy_fn: Callable[[np.ndarray], np.ndarray],
    steps: int,
    params: VehicleParams,
    dt_control: float = 0.1,
    substeps: int = 5,
    cage: CageGeometry | None = None,
    record: bool = True,
    skip_finished: bool = False,
) -> SimulationResult:
    """Closed-loop batched rollouts from state0 (B, 8) for `steps` control periods.

    policy_fn(states (B, 8)) -> commands (B, 4) is called on the whole batch every period
    (commands for vehicles that collided or docked are ignored: they are frozen and not
    integrated; their recorded commands are 0). With skip_finished=True it is called on the
    vehicles still under way only, (b, 8) -> (b, 4) with b <= B: faster for long Monte Carlo
    missions, for stateless policies (e.g. Actor.act) whose rows do not refer to a vehicle
    index. Commands are saturated into [-1, 1]^4; non-finite ones raise ValueError.
    """
    states = np.array(state0, dtype=float, ndmin=2)
    if states.ndim != 2 or states.shape[1] != N_STATES:
        raise ValueError(f"state0 must have shape (B, {N_STATES}), got {np.shape(state0)}")
    if not np.all(np.isfinite(states)):
        raise ValueError("state0 has non-finite values")
    if steps < 0 or substeps < 1 or not dt_control > 0:
        raise ValueError(
            f"need steps >= 0, substeps >= 1, dt_control > 0; got {steps}, {substeps}, {dt_control}"
        )
    B = states.shape[0]
    collided = np.zeros(B, dtype=bool)
    docked = np.zeros(B, dtype=bool)
    collision_step = np.full(B, -1)
    docked_step = np.full(B, -1)
    if cage is not None:
        collided = body_collides(states, cage)
        collision_step[collided] = 0
    reach_x = 0.0
    if cage is not None:
        # bounding radius of the body footprint, padded for rounding
        reach_x = float(np.hypot(*cage.body_half_extents[:2])) + 1e-9
    traj = np.empty((B, steps + 1, N_STATES)) if record else None
    cmds = np.empty((B, steps, N_COMMANDS)) if record else None
    if record:
        traj[:, 0] = states
    for k in range(steps):
        # only vehicles still under way are integrated (with skip_finished: shown to the policy)
        active = np.flatnonzero(~(collided | docked))
        if record:
            cmds[:, k] = 0.0
        if active.size:
            sub = states[active]
            if skip_finished:
                command = saturate_command(policy_fn(sub))
                expected = active.size
            else:
                command = saturate_command(policy_fn(states))
                expected = B
            if command.shape != (expected, N_COMMANDS):
                raise ValueError(
                    f"policy_fn must return ({expected}, {N_COMMANDS}), got {command.shape}"
                )
            if not skip_finished:
                command = command[active]
            hit = np.zeros(active.size, dtype=bool)

            def check(components: list[np.ndarray], hit: np.ndarray = hit) -> None:
                if cage is None:
                    return
                # only bodies whose bounding circle reaches x >= 0 can touch a wall (x >= 0)
                near = np.flatnonzero(components[0] >= -reach_x)
                if near.size:
                    stacked = np.stack([c[near] for c in components], axis=-1)
                    hit[near] |= body_collides(stacked, cage)

            new = rk4_period(sub.T, command.T, params, dt_control, substeps, PLANT_NUMPY_OPS, check)
            sub_new = np.stack(new, axis=-1)
            states[active] = sub_new
            if cage is not None:
                collided[active[hit]] = True
                collision_step[active[hit]] = k + 1
                arrived = active[~hit & is_docked(sub_new, cage)]
                docked[arrived] = True
                docked_step[arrived] = k + 1
            if record:
                cmds[active, k] = command
        if record:
            traj[:, k + 1] = states
    return SimulationResult(traj, cmds, states, collided, docked, collision_step, docked_step)
