"""Engine "taylor": one candidate verified with the general Taylor-model closed loop.

`check_taylor(shield, lo, hi, command, held)`: N steps from the box, `command` at step 1 then
the policy network (observation noise as configured), or the held fallback `held` from step
1 (shield.reach.reach with the cage collision property; split from decision.py).
"""

from __future__ import annotations

import numpy as np

from shield.runtime.plans import NO_BOXES, Check

__all__ = ["check_taylor"]


def check_taylor(
    shield, lo: np.ndarray, hi: np.ndarray, command: np.ndarray, held: str | None = None
) -> Check:
    """Verify N steps from the box (see the module docstring); a failed enclosure proves
    nothing (unverified)."""
    from shield.reach.closed_loop import ClosedLoopProblem, reach
    from shield.reach.verdict import Verified

    network = shield.held_networks[held] if held is not None else shield.network
    problem = ClosedLoopProblem(
        dynamics=shield.dynamics,
        network=network,
        network_inputs=tuple(range(8)),
        initial_lo=lo,
        initial_hi=hi,
        control_period=shield.settings.control_period_s,
        steps=shield.settings.horizon_steps,
        observation_noise=None if held is not None else shield.settings.noise_array,
        first_control=None if held is not None else np.asarray(command, dtype=float),
        properties=(shield.collision,),
    )
    try:
        result = reach(problem, shield.reach_settings)
    except (ArithmeticError, ValueError) as err:  # a failed enclosure proves nothing
        return Check(False, f"verification failed: {err}", NO_BOXES, NO_BOXES)
    verdict = result.verdict
    reason = "verified" if isinstance(verdict, Verified) else getattr(verdict, "reason", "")
    if verdict.name == "violated":
        reason = f"violated: {verdict.counterexample.property}"
    return Check(isinstance(verdict, Verified), reason, result.period_lower, result.period_upper)
