"""The shield's bookkeeping of committed plans and of what it sent (a mixin of Shield).

Split from decision.py: committing the plans a decision proved (plans.py), continuing them
(with the deadline-overrun and no-estimate paths), and, under scheduled actuation, the
decision's start boxes (actuation.py) and each sent command's apply_at with its record in
the actuation schedule. Shield (decision.py) provides settings, the plant, the candidates'
verification (_decide_batched) and _finish.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from bus.messages import ShieldDecision
from shield.runtime import candidates
from shield.runtime.actuation import prefix_stages, start_boxes
from shield.runtime.candidates import Row, RowStart
from shield.runtime.plans import UNVERIFIED, Check, Plan
from shield.runtime.vehicle_mode import RESUME_SOURCE

if TYPE_CHECKING:
    from shield.runtime.decision import DecisionInput

__all__ = ["PlanBook"]

NEUTRAL = np.zeros(4)


class PlanBook:
    """Committed plans and the actuation schedule of a Shield (see the module docstring)."""

    def _decide_scheduled(
        self, inp: DecisionInput, started: float, proposal_problem: str | None
    ) -> ShieldDecision:
        """Steps 2-3 under scheduled actuation (actuation.py): every candidate verified from
        the estimate's box through its prefix (correlated_start) or from its own start box at
        now + latency, under the commands already scheduled."""
        if proposal_problem is not None:  # no controller to follow a fallback with
            return self._finish(inp, started, "fail_closed", f"{proposal_problem}: neutral",
                                NEUTRAL, "neutral_unverified", UNVERIFIED)  # fmt: skip
        estimate = inp.estimate
        assert estimate is not None and inp.proposal is not None
        lo = np.asarray(estimate.lower, dtype=float)
        hi = np.asarray(estimate.upper, dtype=float)
        mean = np.asarray(estimate.mean, dtype=float)
        proposal = np.asarray(inp.proposal.as_tuple(), dtype=float)
        s = self.settings
        self.schedule.start_unknown(inp.now)
        if s.correlated_start:  # every row from the estimate's box through its prefix
            apply_at = inp.now + s.actuation_latency_s

            def stages_of(firsts: np.ndarray, tails: np.ndarray) -> list:
                return prefix_stages(self.schedule, estimate.stamp, apply_at, s.switch_jitter_s,
                                     s.control_period_s, firsts, tails)  # fmt: skip

            return self._decide_batched(inp, started, lo, hi, stages_of=stages_of)
        rows = candidates.candidate_rows(self, proposal, mean, held_backups_only=True)
        firsts = {tuple(r.first.tolist()): None for r in rows}
        tails = {tuple(r.later.tolist()): None for r in rows
                 if r.role == "backup" and r.later is not None}  # fmt: skip
        first_index = {key: k for k, key in enumerate(firsts)}
        tail_index = {key: k for k, key in enumerate(tails)}
        boxes = start_boxes(self.dynamics, self.schedule, lo, hi, estimate.stamp,
                            inp.now + s.actuation_latency_s, s.switch_jitter_s,
                            s.control_period_s, np.array(list(firsts)), proposal,
                            np.array(list(tails)).reshape(-1, 4))  # fmt: skip
        if boxes is None:
            problem = "state estimate too old to bound the state when the command acts"
            return self._continue_or_fail(inp, started, problem)
        window = self.collision.hook.check_batch(boxes.prefix_lo[None], boxes.prefix_hi[None])
        if window[0] != 0:
            problem = "the state until this decision's command acts is not proven clear"
            return self._continue_or_fail(inp, started, problem)

        def start_of(row: Row) -> RowStart:
            if row.role == "backup":
                j = tail_index[tuple(row.later.tolist())]  # type: ignore[union-attr]
                if not np.all(np.isfinite(boxes.tail_lo[j])):
                    return RowStart(None, None)
                return RowStart(boxes.tail_lo[j], boxes.tail_hi[j],
                                boxes.step1_lo[j], boxes.step1_hi[j])  # fmt: skip
            k = first_index[tuple(row.first.tolist())]
            return RowStart(boxes.first_lo[k], boxes.first_hi[k])

        return self._decide_batched(inp, started, lo, hi, start_of)

    def _earlier_plan_live(self, order: list[str], name: str) -> bool:
        """Hysteresis (settings.hysteresis_steps > 0, scheduled actuation only): a committed
        plan of a fallback earlier in `order` than `name` with more than hysteresis_steps
        steps left goes on instead of a switch to the later fallback. Liveness only (the
        plan is proven either way): the boxes at now + latency are wider than the
        estimate's, and near the opening realign's proof reaches the horizon only every other
        period, so the vehicle oscillates between realign and align at the stand-off; with
        it, plans run out more often (unverified neutral; benchmarks/results/shield_loop.md)."""
        keep = self.settings.hysteresis_steps
        if keep <= 0:
            return False
        rank = order.index(name)
        return any(p.steps_left > keep and p.name in order and order.index(p.name) < rank
                   for p in self._plans)  # fmt: skip

    def _continue_plans(
        self, inp: DecisionInput, started: float, verdict: str, reason: str, mean, lo, hi
    ) -> ShieldDecision | str:
        """Nothing new is proven: the committed plan goes on while its proof covers the
        period (the decision), else the reason why none can (a string)."""
        peeked = [(p, p.peek(mean, lo, hi)) for p in self._plans]
        usable = [(p, c) for p, c in peeked if not isinstance(c, str)]
        if not usable:
            return f"{reason}; {peeked[0][1]}"
        # held (needs no estimate) before feedback, then the longest remaining proof
        plan, command = max(usable, key=lambda pc: (pc[0].kind == "held", pc[0].steps_left))
        # only plans whose own next command is the one sent stay valid
        self._plans = [p for p, c in usable if np.array_equal(c, command)]
        index, boxes = self._advance(plan)
        for other in self._plans:
            if other is not plan:
                other.advance()
        reason = f"{reason}; continuing the plan {plan.name} at its step {index}"
        return self._finish(inp, started, verdict, reason, command, f"plan:{plan.name}", boxes,
                            keep_plan=True)  # fmt: skip

    def _continue_or_fail(self, inp: DecisionInput, started: float, problem: str) -> ShieldDecision:
        """Nothing can be verified from this estimate: a held plan committed earlier that keeps
        the acting command goes on (its proof needs no new estimate), else neutral. Under
        scheduled actuation any held plan with steps left (its switch on the schedule is
        covered, actuation.py)."""
        held = self._held_plan_keeping_command(self._plans)
        if held is None and self.scheduled:
            held = next((p for p in self._plans if p.kind == "held" and p.steps_left > 0), None)
        if held is None:
            return self._finish(inp, started, "fail_closed", f"{problem}: neutral", NEUTRAL,
                                "neutral_unverified", UNVERIFIED)  # fmt: skip
        step, check = self._advance(held)
        self._plans = [held]
        reason = f"{problem}; continuing the held plan {held.name} at its step {step}"
        return self._finish(inp, started, "fail_closed", reason, held.command,
                            f"plan:{held.name}", check, keep_plan=True)  # fmt: skip

    def _advance(self, plan: Plan) -> tuple[int, Check]:
        """Take the plan's next step: its index (2..P) and the proof's boxes from it on (up to
        the horizon), as this decision's check."""
        step = plan.advance()
        horizon = self.settings.horizon_steps
        return step, Check(True, "committed plan", plan.lower[step - 1 : step - 1 + horizon],
                           plan.upper[step - 1 : step - 1 + horizon])  # fmt: skip

    def _commit(self, rows: list[tuple[Row, Check]]) -> None:
        """Remember the plans the rows proved (all start with the command sent now): each
        its later controller for proven_steps steps; the first is the preferred one. Under
        scheduled actuation only held plans (their proofs cover jittered switches)."""
        if self.scheduled:
            rows = [(row, check) for row, check in rows if row.later is not None]
        self._plans = [self._plan_of(row, check) for row, check in rows]
        self._committed_now = True

    def _plan_of(self, row: Row, check: Check) -> Plan:
        lower, upper = check.plan_lower, check.plan_upper
        steps_left = check.proven_steps - 1 - self._jitter_steps
        if row.later is not None:
            return Plan(row.name, "held", lower, upper, steps_left, command=row.later)
        if row.fallback is None:  # the policy network itself, on the estimate mean
            from shield.reach.network import network_forward

            network = self.network
            return Plan(
                "policy", "feedback", lower, upper, steps_left,
                law=lambda x: network_forward(network, np.asarray(x)[None])[0],
                noise=check.noise,
            )  # fmt: skip
        return Plan(
            row.name, "feedback", lower, upper, steps_left,
            law=row.fallback.command_for, noise=check.noise,
        )  # fmt: skip

    def _held_plan_keeping_command(self, plans: list[Plan]) -> Plan | None:
        """A plan of `plans` that holds the command acting now and has steps left (its proof
        covers going on without a switch), or None."""
        for plan in plans:
            if (plan.kind == "held" and plan.steps_left > 0 and self._recent_sent
                    and np.array_equal(plan.command, self._recent_sent[-1])):  # fmt: skip
                return plan
        return None

    def _schedule_command(
        self, now: float, command: np.ndarray, fallback: str, compute_ms: float, overrun: bool
    ) -> float | None:
        """The command's apply_at (None: at once), recorded in the actuation schedule.

        A verified command acts from now + latency (the driver holds it until then). An
        unverified neutral (also the one sent while the vehicle leaves a hold), or anything
        after an overrun (it may reach the driver after
        now + latency: late), is sent at once: it switches in [now, now + compute + link + d].
        """
        if not self.scheduled:
            return None
        s = self.settings
        d = s.switch_jitter_s
        if overrun or fallback in ("neutral_unverified", RESUME_SOURCE):
            link = max(0.0, s.actuation_latency_s - s.deadline_ms * 1e-3)
            self.schedule.record(command, now, now + compute_ms * 1e-3 + link + d, now)
            return None
        apply_at = now + s.actuation_latency_s
        self.schedule.record(command, apply_at - d, apply_at + d, apply_at)
        return apply_at

    @property
    def _plan(self) -> Plan | None:
        """The preferred committed plan (None: nothing committed)."""
        return self._plans[0] if self._plans else None
