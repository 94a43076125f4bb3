"""Verified plans: what the shield has proven it can keep doing, and when it may continue one.

A plan is the command of its first step (sent by the decision that verified it) followed by a
controller for the later steps: a held command ("held"), or a state-feedback law acting on
the estimate mean ("feedback": a linear law from configs/shield.toml, or the policy network
itself). Its proof: the whole-period boxes of steps 1..P from the box the state was in, all
clear of the cage, for exactly those controls.

Continuing a plan at its step j (2..P) keeps the proof valid when
- every command sent since the plan was committed was the plan's own (the shield clears the
  plan whenever it sends anything else: another plan, fail-closed neutral, an overrun), and
- under scheduled actuation (actuation.py) only held plans are committed, and a plan proven
  for P steps is continued for P - 2 periods after its first (its switches jitter by up to
  switch_jitter_s, so its command may act up to 2 x that longer than the periods counted);
- for a feedback plan, the state now lies within the law's observation-noise bound of the
  estimate mean the shield feeds the law: |mean - x| <= noise for every x in the (aged)
  interval, i.e. interval upper - mean <= noise and mean - interval lower <= noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Check", "Plan", "UNVERIFIED", "NO_BOXES"]

NO_BOXES = np.zeros((0, 8))


@dataclass(frozen=True)
class Check:
    """One candidate's verification.

    verified: proven for the policy horizon N; lower/upper (<= N, 8): the whole-period boxes
    of steps 1..N (hull over box pieces); proven_steps: steps proven (up to the plan length
    P >= N) with plan_lower/plan_upper (proven_steps, 8) their boxes; noise: the bound on
    the observation error the row's law (policy or feedback) was verified with (None: held).
    """

    verified: bool
    reason: str
    lower: np.ndarray
    upper: np.ndarray
    proven_steps: int = 0
    plan_lower: np.ndarray = field(default_factory=lambda: NO_BOXES)
    plan_upper: np.ndarray = field(default_factory=lambda: NO_BOXES)
    noise: np.ndarray | None = None  # the observation error bound the law was verified with


UNVERIFIED = Check(False, "", NO_BOXES, NO_BOXES)


@dataclass
class Plan:
    """A committed plan (see the module docstring).

    name: what it came from ("back_off", "realign", "policy", ...); command: the held command
    (kind "held"); law(observed (8,)) -> command (4,) and noise (8,) for kind "feedback";
    lower/upper (P, 8): the proof's whole-period boxes of steps 1..P; steps_left: periods
    still covered after the decision that committed it (P - 1 at first).
    """

    name: str
    kind: str
    lower: np.ndarray
    upper: np.ndarray
    steps_left: int
    command: np.ndarray | None = None
    law: Callable[[np.ndarray], np.ndarray] | None = None
    noise: np.ndarray | None = None

    @property
    def total_steps(self) -> int:
        return int(self.lower.shape[0])

    def peek(self, mean: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | str:
        """The command of the plan's next step, or why it cannot be continued soundly.
        mean: the estimate mean the law sees; lo, hi: the interval holding the state now."""
        if self.steps_left <= 0:
            return f"the plan {self.name} ran out ({self.total_steps} steps)"
        if self.kind == "feedback":
            assert self.law is not None and self.noise is not None
            from shield.reach import rounding

            # upper bounds of the true differences (rounded up): sound against an ulp
            error = np.maximum(rounding.sub_up(hi, mean), rounding.sub_up(mean, lo))
            if np.any(error > self.noise):
                worst = int(np.argmax(error - self.noise))
                return (
                    f"the plan {self.name} needs the estimate within its noise bound "
                    f"(state {worst}: {error[worst]:.3f} > {self.noise[worst]:.3f})"
                )
            return np.asarray(self.law(mean), dtype=float)
        assert self.command is not None
        return self.command

    def advance(self) -> int:
        """Take the next step (its command was sent); returns that step's index 2..P."""
        self.steps_left -= 1
        return self.total_steps - self.steps_left

    def next_command(
        self, mean: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, int] | str:
        """peek, and advance when the plan can go on: (command, step index) or why not."""
        command = self.peek(mean, lo, hi)
        if isinstance(command, str):
            return command
        return command, self.advance()
