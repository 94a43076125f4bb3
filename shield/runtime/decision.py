"""The shield's decision for one control period: approve, veto (verified fallback) or fail closed.

Each period (DESIGN.md, issue 7):
1. Inputs are checked: an estimate that is missing, invalid or older than the limit, or a
   missing or stale proposal, fails closed to neutral thrust (nothing to verify, or no
   controller to follow a fallback with); so does an estimate taken while the vehicle was
   held or not obeying commands (vehicle_mode.py), with a neutral that asks the driver to
   end its hold.
2. Actuation latency. With actuation_latency_s = L > 0 (scheduled actuation,
   actuation.py; the plan bookkeeping in plan_book.py) every verified command is sent with
   apply_at = now + L, the driver applies it exactly then, and the candidates are verified
   from the states over their switch window now + L +- switch_jitter_s: the estimate aged
   under the commands already scheduled (exact between their windows, any switching inside
   them, neutral where the driver's dead-man may fire); a backup's held tail from the
   states over its own switch window one period later; the states on the way must be clear
   of the cage. With correlated_start (the default) every row instead starts from the
   estimate's own box at its stamp and is carried on its affine form through the schedule
   and its switch windows (fast_reach's prefix, actuation.prefix_stages), the lead until its
   command acts counting as its step 1. Only held plans are committed (their proofs cover
   jittered switches), each for one period fewer. With L = 0 the proof assumes the command acts at
   `now`: the interval is aged to now for any switching among the recent commands and
   neutral (ageing.py). Then the closed loop is verified over N steps from that box: step
   1 under the proposed command exactly, steps 2..N under the policy network itself, which
   sees the state plus a bounded observation error; the vehicle body must stay clear of
   every cage wall on every whole-period enclosure (between sampling instants too).
3. Candidates (shield.runtime.candidates), all verified in one fast_reach batch: the
   proposal then the policy; the proposal then each fallback (backup plans); each fallback
   from step 1. Fallbacks are held commands or state-feedback laws (configs/shield.toml; a
   law's command is computed from the estimate mean, and its rows are verified with the law
   acting on the reach set plus its observation-noise bound; its first command held is a
   candidate too). Fallback rows are proven for up to plan_steps steps.
   Approve: the proposal with a proven continuation (a backup plan, or the policy). Every
   proven continuation is committed as a plan (plans.py); held ones are preferred.
   Veto: the first fallback (configuration order) proven from step 1 is sent and committed,
   with the other proven fallbacks that start with the same command as spares; for
   engaged_steps periods after that, a backup plan alone does not hand control back to the
   policy (the proposal then the policy must be proven): that ends the approve / back-off
   livelock at the cage opening (benchmarks/results/shield_loop.md).
   With require_held_plan, a command is committed only when a held-command plan starting
   with it is proven (a law's plan needs the estimate within its noise bound to go on).
   Nothing proven: the committed plan goes on while its proof covers the period; else
   neutral, unverified, with an alarm (sent at once under scheduled actuation). Any command
   that is not a committed plan's step clears the plans: their proofs assumed their own
   commands. Under scheduled actuation, with hysteresis_steps > 0, a committed plan of an
   earlier fallback goes on instead of a later fallback while it has more than that many
   steps left (plan_book.py: liveness; the wider boxes at now + L livelock realign / align).
4. A decision that overruns its deadline is not used (its command would act later than it
   assumed): a held plan committed earlier that keeps the acting command goes on, else
   neutral (fail closed); under scheduled actuation either is sent at once (no instant to
   be late for).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from bus.messages import Command, ShieldDecision, StateEstimate
from shield.runtime import candidates
from shield.runtime.actuation import ActuationSchedule
from shield.runtime.ageing import AgedInterval
from shield.runtime.candidates import Row, split_box
from shield.runtime.plan_book import PlanBook
from shield.runtime.plans import NO_BOXES, UNVERIFIED, Check, Plan
from shield.runtime.settings import ShieldSettings
from shield.runtime.vehicle_mode import RESUME_SOURCE

__all__ = ["DecisionInput", "Shield", "held_command_network", "split_box"]

NEUTRAL = np.zeros(4)
_NO_BOXES = NO_BOXES
_UNVERIFIED = UNVERIFIED
_Check = Check


@dataclass(frozen=True)
class DecisionInput:
    """What the shield knows at `now` (monotonic seconds): the latest estimate and proposal;
    vehicle_problem: why the vehicle may not have obeyed the commands sent (a hold mode,
    shield.runtime.vehicle_mode), or None."""

    estimate: StateEstimate | None
    proposal: Command | None
    now: float
    vehicle_problem: str | None = None


def held_command_network(command: np.ndarray, n_inputs: int = 8):
    """A network whose output is `command` for every input (a held fallback as a controller)."""
    from shield.reach.network import Layer, Network

    command = np.asarray(command, dtype=float)
    return Network(layers=(Layer(np.zeros((command.size, n_inputs)), command, "affine"),))


class Shield(PlanBook):
    """Verifies proposals for the BlueROV2 docking loop (stateful only in its sequence number).

    network: the policy as a shield.reach Network (default: the shipped actor);
    params / cage: the plant (default: configs/bluerov2.toml, configs/cage.toml).
    passthrough: approve every fresh proposal WITHOUT verification - only for the demo's
    "no shield" comparison; stale or invalid inputs still fail closed.
    """

    def __init__(
        self,
        settings: ShieldSettings,
        network=None,
        params=None,
        cage=None,
        passthrough: bool = False,
    ) -> None:
        from policy.actor import actor_network
        from shield.plant import BlueROVDynamics, load_cage, load_vehicle
        from shield.plant.box_check import CageCollisionCheck
        from shield.reach.closed_loop import ReachSettings
        from shield.reach.properties import SafeSetProperty

        self.settings = settings
        self.passthrough = passthrough
        self.params = params if params is not None else load_vehicle()
        self.cage = cage if cage is not None else load_cage()
        self.dynamics = BlueROVDynamics(self.params)
        self.network = network if network is not None else actor_network()
        self.collision = SafeSetProperty(CageCollisionCheck(self.cage))
        self.held_networks = {  # engine "taylor": held fallbacks as constant networks
            f.name: held_command_network(np.asarray(f.command))
            for f in settings.fallbacks
            if f.kind == "held"
        }
        self.reach_settings = ReachSettings(
            taylor_order=settings.taylor_order,
            bernstein_order=settings.bernstein_order,
            mode=settings.mode,  # type: ignore[arg-type]
            substeps=settings.substeps,
            search="never",
            stop_when_unproven=True,
        )
        from shield.runtime.fast_reach import FastReachSettings

        self.fast_settings = FastReachSettings(
            substeps=settings.substeps,
            max_generators=settings.max_generators,
            mode=settings.mode,
        )
        self._seq = 0
        self._recent_sent: deque[np.ndarray] = deque(maxlen=3)
        self._plans: list[Plan] = []  # committed plans sharing the commands sent so far
        self._plans_before: list[Plan] = []  # the plans as this decision found them
        self._committed_now = False  # set by _commit, consumed by _finish
        self._engaged_left = 0  # periods the engaged fallback keeps control (engaged_steps)
        # scheduled actuation (actuation.py): every command acts from now + latency
        self.scheduled = settings.actuation_latency_s > 0.0
        self.schedule = ActuationSchedule(settings.deadman_timeout_s)
        # a held plan covers one period fewer: its switches jitter and it starts from the
        # switch window's box (actuation.py, 2.), or, with correlated starts, its step 1 is
        # the decision's own period until its command acts (actuation.py, "Correlated starts")
        self._jitter_steps = int(self.scheduled and (settings.switch_jitter_s > 0.0
                                                     or settings.correlated_start))  # fmt: skip
        if settings.engine == "affine":  # the one-time tracing now, not in the first decision
            from shield.runtime.fast_reach import warm_up

            warm_up(self.dynamics, self.fast_settings)

    def reset(self) -> None:
        """Forget what earlier decisions committed and sent (a new mission, or unrelated
        inputs as in a benchmark): plans, the engaged fallback, the recent commands. The
        actuation schedule stays (the driver still holds what was sent): assume_acting
        or a new Shield replaces it."""
        self._plans, self._plans_before = [], []
        self._committed_now = False
        self._engaged_left = 0
        self._recent_sent.clear()

    def assume_acting(self, command: np.ndarray) -> None:
        """Declare the command acting now and since forever (e.g. neutral at a simulated
        mission start); otherwise, before its first command, the shield assumes any."""
        self.schedule.assume_acting(np.asarray(command, dtype=float))
        self._recent_sent.clear()
        self._recent_sent.append(np.asarray(command, dtype=float))

    # -- verification -------------------------------------------------------------------
    def recent_command_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Hull of the commands that can be acting now: the last few sent, and neutral
        (the driver's dead-man). Before anything was sent: any command."""
        if not self._recent_sent:
            return -np.ones(4), np.ones(4)
        commands = np.vstack([*self._recent_sent, NEUTRAL])
        return commands.min(axis=0), commands.max(axis=0)

    def aged_box(
        self,
        estimate: StateEstimate,
        now: float,
        candidates: tuple[np.ndarray, ...] = (),
    ) -> AgedInterval | None:
        """The estimate's interval aged to now (zero actuation latency: the command acts at
        `now`; ageing.age_interval), for any switching among the recent commands, neutral
        and `candidates`; None when no enclosure is proven (too old for its speeds)."""
        from shield.runtime.ageing import age_interval

        lo = np.asarray(estimate.lower, dtype=float)
        hi = np.asarray(estimate.upper, dtype=float)
        age = max(0.0, now - estimate.stamp)
        command_lo, command_hi = self.recent_command_box()
        if candidates:
            stacked = np.vstack([command_lo, command_hi, *candidates])
            command_lo, command_hi = stacked.min(axis=0), stacked.max(axis=0)
        return age_interval(self.dynamics, lo, hi, age, command_lo, command_hi)

    def candidate_rows(self, proposal: np.ndarray | None, mean: np.ndarray) -> list[Row]:
        """The rows of one decision (shield.runtime.candidates.candidate_rows)."""
        return candidates.candidate_rows(self, proposal, mean)

    def verify_rows(
        self, lo: np.ndarray, hi: np.ndarray, proposal: np.ndarray | None, mean=None
    ) -> list[tuple[Row, Check]]:
        """Every candidate row with its check (shield.runtime.candidates.verify_rows)."""
        return candidates.verify_rows(self, lo, hi, proposal, mean)

    def check_candidates(
        self, lo: np.ndarray, hi: np.ndarray, proposal: np.ndarray | None, mean=None
    ) -> tuple[Check | None, list[tuple[str, np.ndarray, Check]], list]:
        """(proposal's check, fallbacks from step 1, backup plans): candidates.check_candidates."""
        return candidates.check_candidates(self, lo, hi, proposal, mean)

    def check(
        self, lo: np.ndarray, hi: np.ndarray, command: np.ndarray, held: str | None = None
    ) -> Check:
        """Verify N steps from the box: `command` at step 1 then the policy, or `held` fallback
        (engine "taylor": shield.reach.reach, one call; taylor_check.py)."""
        from shield.runtime.taylor_check import check_taylor

        return check_taylor(self, lo, hi, command, held)

    # -- the decision --------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq - 1

    def estimate_problem(self, inp: DecisionInput) -> str | None:
        """Why the estimate cannot be acted on, or None when it can."""
        estimate = inp.estimate
        if estimate is None:
            return "no state estimate"
        if not estimate.valid:
            return "state estimate flagged invalid"
        if inp.now - estimate.stamp > self.settings.max_estimate_age_s:
            return f"state estimate stale ({inp.now - estimate.stamp:.3f} s old)"
        if not all(np.all(np.isfinite(v)) for v in (estimate.lower, estimate.upper, estimate.mean)):
            return "state estimate not finite"
        return None

    def proposal_problem(self, inp: DecisionInput) -> str | None:
        """Why the proposal cannot be acted on, or None when it can."""
        if inp.proposal is None:
            return "no proposal"
        if inp.now - inp.proposal.stamp > self.settings.max_proposal_age_s:
            return f"proposal stale ({inp.now - inp.proposal.stamp:.3f} s old)"
        if not np.all(np.isfinite(inp.proposal.as_tuple())):
            return "proposal not finite"
        return None

    def decide(self, inp: DecisionInput) -> ShieldDecision:
        """One decision (see the module docstring). Never raises on bad input."""
        started = time.perf_counter()
        estimate_problem = self.estimate_problem(inp)
        if estimate_problem is not None:  # nothing can be verified: neutral
            return self._finish(
                inp,
                started,
                "fail_closed",
                f"{estimate_problem}: neutral",
                NEUTRAL,
                "neutral_unverified",
                _UNVERIFIED,
            )
        proposal_problem = self.proposal_problem(inp)
        if inp.vehicle_problem is not None:  # the schedule's commands may not have acted
            if proposal_problem is not None:  # nothing to resume for: the hold may stay
                reason, fallback = (
                    f"{proposal_problem}; {inp.vehicle_problem}",
                    "neutral_unverified",
                )
            else:  # ask for the vehicle back (not the driver's hold trigger), verify after
                reason, fallback = inp.vehicle_problem, RESUME_SOURCE
            return self._finish(
                inp, started, "fail_closed", f"{reason}: neutral", NEUTRAL, fallback, _UNVERIFIED
            )
        if proposal_problem is None and self.passthrough:
            proposal = np.asarray(inp.proposal.as_tuple(), dtype=float)  # type: ignore[union-attr]
            return self._finish(
                inp,
                started,
                "approve",
                "passthrough: NOT verified (no-shield baseline)",
                proposal,
                "",
                _UNVERIFIED,
            )
        self._plans_before = [replace(p) for p in self._plans]
        if self.scheduled:
            return self._decide_scheduled(inp, started, proposal_problem)
        aged = self.aged_box(inp.estimate, inp.now)  # type: ignore[arg-type]
        if aged is None:
            problem = "state estimate too old to bound the state when the command acts"
            return self._continue_or_fail(inp, started, problem)
        lo, hi = aged.end_lo, aged.end_hi
        if proposal_problem is None and self.settings.engine == "affine":
            return self._decide_batched(inp, started, lo, hi)
        if proposal_problem is None:
            proposal = np.asarray(inp.proposal.as_tuple(), dtype=float)  # type: ignore[union-attr]
            outcome = self.check(lo, hi, proposal)
            if outcome.verified:
                return self._finish(
                    inp, started, "approve", "proposal verified", proposal, "", outcome
                )
            verdict, reason = "veto", f"proposal not proven safe ({outcome.reason})"
        else:  # no usable proposal: the policy is gone or stuck; no controller -> neutral
            return self._finish(
                inp,
                started,
                "fail_closed",
                f"{proposal_problem}: neutral",
                NEUTRAL,
                "neutral_unverified",
                _UNVERIFIED,
            )
        for fallback in self.settings.fallbacks:
            if fallback.kind != "held":  # feedback fallbacks: engine "affine" only
                continue
            command = np.asarray(fallback.command, dtype=float)
            outcome = self.check(lo, hi, command, held=fallback.name)
            if outcome.verified:
                return self._finish(inp, started, verdict, reason, command, fallback.name, outcome)
        reason = f"{reason}; no fallback verified: neutral (alarm)"
        return self._finish(
            inp, started, verdict, reason, NEUTRAL, "neutral_unverified", _UNVERIFIED
        )

    def _decide_batched(
        self,
        inp: DecisionInput,
        started: float,
        lo: np.ndarray,
        hi: np.ndarray,
        start_of=None,
        stages_of=None,
    ) -> ShieldDecision:
        """Steps 2-3 of the module docstring with every candidate verified in batches.

        Approve: the proposal with a verified continuation (a backup plan, or the policy
        itself); the continuation is committed. Veto: the first fallback (configuration
        order) verified from step 1, committed. Else the committed plan goes on while its
        proof covers the period and it can be executed soundly (plans.py), else neutral.
        """
        proposal = np.asarray(inp.proposal.as_tuple(), dtype=float)  # type: ignore[union-attr]
        mean = np.asarray(inp.estimate.mean, dtype=float)  # type: ignore[union-attr]
        engaged = self._engaged_left > 0
        # once the approval below is certain, the fallbacks' own rows stop (only a veto reads
        # them): candidates.approval_settled mirrors the rule
        settle = candidates.approval_settled(self.settings.require_held_plan, engaged)
        checked = candidates.verify_rows(self, lo, hi, proposal, mean, start_of, stages_of,
                                         settle)  # fmt: skip
        policy = next((c for r, c in checked if r.role == "policy"), UNVERIFIED)
        continuations = [(r, c) for r, c in checked if r.role == "backup" and c.verified]
        if policy.verified:
            continuations.append(next((r, c) for r, c in checked if r.role == "policy"))
        self._engaged_left = max(0, self._engaged_left - 1)
        if engaged and not policy.verified:
            # a fallback is engaged: a backup plan alone does not hand control back to the
            # policy (that is what livelocks at the opening: one proposal approved, the next
            # vetoed); only a proof that the policy itself is safe does
            continuations = []
        if self.settings.require_held_plan and not any(r.later is not None
                                                       for r, _ in continuations):  # fmt: skip
            continuations = []  # a law's plan alone may become unexecutable (plans.py)
        if continuations:
            # every verified continuation shares this step's command: all are committed
            # (spares); the one proven longest, held first, justifies the approval
            continuations.sort(key=lambda rc: (rc[0].later is not None, rc[1].proven_steps),
                               reverse=True)  # fmt: skip
            row, check = continuations[0]
            self._commit(continuations)
            if policy.verified:
                reason, shown = f"proposal verified (policy follows; plan {row.name})", policy
            else:
                reason, shown = f"proposal verified with backup plan {row.name}", check
            return self._finish(inp, started, "approve", reason, proposal, "", shown)
        verdict, reason = "veto", f"proposal not proven safe ({policy.reason})"
        order = []
        for f in self.settings.fallbacks:
            order += [f.name] if f.kind == "held" else [f.name, f"{f.name}/held"]
        own = {r.name: (r, c) for r, c in checked if r.role == "own"}
        for name in order:
            row, check = own[name]
            if check.verified:
                # the rows that start with the same command are spares of this plan
                same = [(r, c) for r, c in own.values()
                        if c.verified and np.array_equal(r.first, row.first)]  # fmt: skip
                if self.settings.require_held_plan and not any(r.later is not None
                                                               for r, _ in same):  # fmt: skip
                    continue
                if self.scheduled and self._earlier_plan_live(order, name):
                    break  # keep to the earlier fallback's proven plan (hysteresis, below)
                self._commit([(row, check)] + [rc for rc in same if rc[0] is not row])
                self._engaged_left = self.settings.engaged_steps
                if engaged:
                    reason = f"{reason}; fallback engaged (backup plans do not hand back)"
                return self._finish(inp, started, verdict, reason, row.first, name, check)
        if self._plans:
            continued = self._continue_plans(inp, started, verdict, reason, mean, lo, hi)
            if isinstance(continued, ShieldDecision):
                return continued
            reason = continued
        reason = f"{reason}; no fallback verified: neutral (alarm)"
        return self._finish(
            inp, started, verdict, reason, NEUTRAL, "neutral_unverified", UNVERIFIED
        )

    def _finish(
        self,
        inp: DecisionInput,
        started: float,
        verdict: str,
        reason: str,
        command: np.ndarray,
        fallback: str,
        outcome: Check,
        keep_plan: bool = False,
    ) -> ShieldDecision:
        """Publishable decision; the committed plan survives only if this decision sent its
        step (just committed, or continued): any other command invalidates its proof."""
        compute_ms = (time.perf_counter() - started) * 1e3
        overrun = compute_ms > self.settings.deadline_ms
        if overrun and (outcome.verified or keep_plan):
            reason = f"deadline overrun ({compute_ms:.1f} ms > {self.settings.deadline_ms} ms)"
            verdict, fallback, command, outcome = (
                "fail_closed",
                "neutral_unverified",
                NEUTRAL,
                _UNVERIFIED,
            )
            self._committed_now = keep_plan = False
            self._plans = []
            held = self._held_plan_keeping_command(self._plans_before)
            if held is not None:
                step, outcome = self._advance(held)
                self._plans, keep_plan = [held], True
                command, fallback = held.command, f"plan:{held.name}"
                reason = f"{reason}; continuing the held plan {held.name} at its step {step}"
            else:
                reason = f"{reason}: neutral"
        if not (keep_plan or self._committed_now):
            self._plans = []
        self._committed_now = False
        self._recent_sent.append(np.asarray(command, dtype=float))
        source = "shield" if verdict == "approve" else f"fallback:{fallback}"
        apply_at = self._schedule_command(inp.now, command, fallback, compute_ms, overrun)
        sent = Command.from_values(command, stamp=inp.now, seq=self._seq, source=source,
                                   apply_at=apply_at)  # fmt: skip
        return ShieldDecision(
            stamp=inp.now,
            seq=self._next_seq(),
            verdict=verdict,
            reason=reason,
            proposed=inp.proposal,
            sent=sent,
            fallback=fallback,
            verified=outcome.verified,
            reach_lower=outcome.lower,
            reach_upper=outcome.upper,
            compute_ms=compute_ms,
            estimate_seq=inp.estimate.seq if inp.estimate is not None else -1,
            proposal_seq=inp.proposal.seq if inp.proposal is not None else -1,
        )
