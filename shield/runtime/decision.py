"""The shield's decision for one control period: approve, veto (verified fallback) or fail closed.

Each period (DESIGN.md, issue 7):
1. Inputs are checked: an estimate that is missing, invalid or older than the limit, or a
   missing or stale proposal, fails closed to neutral thrust (nothing to verify, or no
   controller to follow a fallback with).
2. The estimate's interval is aged soundly to "now" (bounded velocity and acceleration),
   then the closed loop is verified over N steps: step 1 under the proposed command exactly,
   steps 2..N under the policy network itself, which sees the state plus a bounded
   observation error; the vehicle body must stay clear of every cage wall on every
   whole-period enclosure (between sampling instants too).
3. Verified -> approve. Also approved: a proposal whose backup plan (the proposal at step 1,
   then a fallback held for steps 2..N) is verified; that plan is committed. Otherwise each
   fallback candidate (configs/shield.toml) is verified as a command held for N steps; the
   first that verifies is sent (and committed). If none does, the committed plan of an
   earlier decision is continued while it covers the period; else neutral, unverified, and
   an alarm.
4. A decision that overruns its deadline fails closed to neutral: a late answer is no answer.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from bus.messages import Command, ShieldDecision, StateEstimate
from shield.runtime.settings import ShieldSettings

__all__ = ["DecisionInput", "Shield", "held_command_network", "split_box"]

NEUTRAL = np.zeros(4)
_NO_BOXES = np.zeros((0, 8))


@dataclass(frozen=True)
class DecisionInput:
    """What the shield knows at `now` (monotonic seconds): the latest estimate and proposal."""

    estimate: StateEstimate | None
    proposal: Command | None
    now: float


def split_box(
    lo: np.ndarray, hi: np.ndarray, dims: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """The box (n,) bisected along each of `dims`: (2^len(dims), n) pieces covering it."""
    piece_lo, piece_hi = np.asarray(lo, float)[None], np.asarray(hi, float)[None]
    for d in dims:
        mid = 0.5 * (piece_lo[:, d] + piece_hi[:, d])
        lower_hi, upper_lo = piece_hi.copy(), piece_lo.copy()
        lower_hi[:, d], upper_lo[:, d] = mid, mid  # the halves share `mid`: nothing is lost
        piece_lo = np.concatenate([piece_lo, upper_lo])
        piece_hi = np.concatenate([lower_hi, piece_hi])
    return piece_lo, piece_hi


def held_command_network(command: np.ndarray, n_inputs: int = 8):
    """A network whose output is `command` for every input (a held fallback as a controller)."""
    from shield.reach.network import Layer, Network

    command = np.asarray(command, dtype=float)
    return Network(layers=(Layer(np.zeros((command.size, n_inputs)), command, "affine"),))


@dataclass(frozen=True)
class _Check:
    verified: bool
    reason: str
    lower: np.ndarray  # (K, 8) whole-period boxes of steps 1..K
    upper: np.ndarray


_UNVERIFIED = _Check(False, "", _NO_BOXES, _NO_BOXES)


@dataclass
class _Plan:
    """A verified plan: `command` held for steps 2..N of the decision that made it.

    lower/upper: that decision's whole-period boxes per step; steps_left: periods still
    covered. Continuing it is sound while the commands applied are the plan's (the shield
    sends them; the driver's dead-man would only send neutral if the shield went silent).
    """

    name: str
    command: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    steps_left: int

    def __post_init__(self) -> None:
        self.steps = self.steps_left


class Shield:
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
        self.held_networks = {
            f.name: held_command_network(np.asarray(f.command)) for f in settings.fallbacks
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
        self._plan: _Plan | None = None

    # -- verification -------------------------------------------------------------------
    def recent_command_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Hull of the commands that can be acting now: the last few sent, and neutral
        (the driver's dead-man). Before anything was sent: any command."""
        if not self._recent_sent:
            return -np.ones(4), np.ones(4)
        commands = np.vstack([*self._recent_sent, NEUTRAL])
        return commands.min(axis=0), commands.max(axis=0)

    def derivative_bounds(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        command_lo: np.ndarray | None = None,
        command_hi: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sound bounds of the state derivative over the state box and the command box
        (default: any command in [-1, 1]^4).

        The plant's one state_derivative, evaluated on a first-order Taylor model over the
        12 variables (8 states, 4 commands) and range-bounded (outward rounded).
        """
        from shield.reach import TaylorModel, bound
        from shield.reach.ops import TM_OPS

        command_lo = -np.ones(4) if command_lo is None else command_lo
        command_hi = np.ones(4) if command_hi is None else command_hi
        box_lo = np.concatenate([lo, command_lo])
        box_hi = np.concatenate([hi, command_hi])
        variables = TaylorModel.from_box(box_lo, box_hi, 1)
        components = [variables[i] for i in range(12)]
        derivative = self.dynamics.rhs(components[:8], components[8:], TM_OPS)
        bounds = [bound(d) for d in derivative]
        return (
            np.array([float(b[0]) for b in bounds]),
            np.array([float(b[1]) for b in bounds]),
        )

    def aged_box(self, estimate: StateEstimate, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The estimate's interval widened to contain the state at `now`, or None.

        A-priori enclosure: if F bounds the derivative over a guess box G (for the commands
        that can be acting: recent_command_box), and X0 + [0, T] F lies inside G, then every
        state over the age T lies in X0 + [0, T] F. None when that cannot be shown (the
        estimate is too old for its speeds).
        """
        lo = np.asarray(estimate.lower, dtype=float)
        hi = np.asarray(estimate.upper, dtype=float)
        age = max(0.0, now - estimate.stamp)
        if age == 0.0:
            return lo, hi
        margin = np.asarray(self.settings.age_margin, dtype=float)
        guess_lo, guess_hi = lo - margin, hi + margin
        d_lo, d_hi = self.derivative_bounds(guess_lo, guess_hi, *self.recent_command_box())
        # X0 + [0, T] F, rounded outward by a relative margin far above float64 error
        new_lo = lo + age * np.minimum(d_lo, 0.0)
        new_hi = hi + age * np.maximum(d_hi, 0.0)
        pad = 1e-12 * (1.0 + np.abs(new_lo) + np.abs(new_hi))
        new_lo, new_hi = new_lo - pad, new_hi + pad
        if np.all(new_lo >= guess_lo) and np.all(new_hi <= guess_hi):
            return new_lo, new_hi
        return None

    def check_candidates(
        self, lo: np.ndarray, hi: np.ndarray, proposal: np.ndarray | None
    ) -> tuple[_Check | None, list[tuple[str, np.ndarray, _Check]], list]:
        """Verify the proposal (if any), the proposal followed by each fallback held (backup
        plans), and every fallback held, in ONE fast_reach batch.

        Each candidate's box is bisected along settings.split_dims (2^k pieces, extra rows
        cost little next to the per-step overhead); a candidate is verified when every piece
        is. Returns (the proposal's check or None, [(fallback name, command, check), ...] in
        configuration order, [(name, backup command, check), ...] likewise); a check's boxes
        are the hull of its pieces' whole-period boxes (unbounded after a piece stopped).
        """
        from shield.runtime.fast_reach import fast_reach

        commands = [np.asarray(f.command, dtype=float) for f in self.settings.fallbacks]
        names = [f.name for f in self.settings.fallbacks]
        later = list(commands)  # held fallbacks: the same command at every step
        if proposal is not None:
            proposal = np.asarray(proposal, dtype=float)
            # rows: the proposal then the policy; the proposal then each fallback held (a
            # backup plan); then each fallback held from step 1
            commands = [proposal] + [proposal] * len(names) + commands
            later = [proposal] + later + later
        piece_lo, piece_hi = split_box(lo, hi, self.settings.split_dims)
        candidates, pieces = len(commands), piece_lo.shape[0]
        use_network = np.zeros(candidates, dtype=bool)
        use_network[0] = proposal is not None
        try:
            result = fast_reach(
                self.dynamics,
                self.network,
                np.tile(piece_lo, (candidates, 1)),
                np.tile(piece_hi, (candidates, 1)),
                np.repeat(np.vstack(commands), pieces, axis=0),
                np.repeat(use_network, pieces),
                self.settings.horizon_steps,
                self.settings.control_period_s,
                self.settings.noise_array,
                self.collision.hook.check_batch,
                self.fast_settings,
                later_control=np.repeat(np.vstack(later), pieces, axis=0),
            )
        except (ArithmeticError, ValueError) as err:  # a failed enclosure proves nothing
            failed = _Check(False, f"verification failed: {err}", _NO_BOXES, _NO_BOXES)
            checks = [failed] * candidates
        else:
            checks = []
            for k in range(candidates):
                part = slice(k * pieces, (k + 1) * pieces)
                verified = bool(np.all(result.verified[part]))
                steps = int(result.steps_done[part].min())
                failing = [r for r in result.reasons[part] if r]
                reason = "verified" if verified else failing[0]
                box_lo = result.period_lower[part, :steps].min(axis=0)
                box_hi = result.period_upper[part, :steps].max(axis=0)
                checks.append(_Check(verified, reason, box_lo, box_hi))
        held_rows = slice(candidates - len(names), candidates)
        fallbacks = list(zip(names, commands[held_rows], checks[held_rows], strict=True))
        if proposal is None:
            return None, fallbacks, []
        backup_rows = slice(1, 1 + len(names))
        backups = list(zip(names, later[backup_rows], checks[backup_rows], strict=True))
        return checks[0], fallbacks, backups

    def check(
        self, lo: np.ndarray, hi: np.ndarray, command: np.ndarray, held: str | None = None
    ) -> _Check:
        """Verify N steps from the box: `command` at step 1 then the policy, or `held` fallback."""
        from shield.reach.closed_loop import ClosedLoopProblem, reach
        from shield.reach.verdict import Verified

        network = self.held_networks[held] if held is not None else self.network
        problem = ClosedLoopProblem(
            dynamics=self.dynamics,
            network=network,
            network_inputs=tuple(range(8)),
            initial_lo=lo,
            initial_hi=hi,
            control_period=self.settings.control_period_s,
            steps=self.settings.horizon_steps,
            observation_noise=None if held is not None else self.settings.noise_array,
            first_control=None if held is not None else np.asarray(command, dtype=float),
            properties=(self.collision,),
        )
        try:
            result = reach(problem, self.reach_settings)
        except (ArithmeticError, ValueError) as err:  # a failed enclosure proves nothing
            return _Check(False, f"verification failed: {err}", _NO_BOXES, _NO_BOXES)
        verdict = result.verdict
        reason = "verified" if isinstance(verdict, Verified) else getattr(verdict, "reason", "")
        if verdict.name == "violated":
            reason = f"violated: {verdict.counterexample.property}"
        return _Check(
            isinstance(verdict, Verified), reason, result.period_lower, result.period_upper
        )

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
        if not (np.all(np.isfinite(estimate.lower)) and np.all(np.isfinite(estimate.upper))):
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
        aged = self.aged_box(inp.estimate, inp.now)  # type: ignore[arg-type]
        if aged is None:
            return self._finish(
                inp,
                started,
                "fail_closed",
                "state estimate too old to bound the state now: neutral",
                NEUTRAL,
                "neutral_unverified",
                _UNVERIFIED,
            )
        lo, hi = aged
        proposal_problem = self.proposal_problem(inp)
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
    ) -> ShieldDecision:
        """Steps 2-3 of the module docstring with every candidate in one batch.

        Also approves a proposal whose backup plan (the proposal, then a fallback held for
        N - 1 steps) is verified, and commits that plan: if a later decision can verify
        nothing, the shield continues the committed plan, which an earlier decision proved
        safe, instead of sending unverified neutral.
        """
        proposal = np.asarray(inp.proposal.as_tuple(), dtype=float)  # type: ignore[union-attr]
        outcome, fallbacks, backups = self.check_candidates(lo, hi, proposal)
        assert outcome is not None
        backup = next(((n, c, k) for n, c, k in backups if k.verified), None)
        if outcome.verified or backup is not None:
            if backup is not None:
                self._commit(backup[0], backup[1], backup[2])
            else:
                self._plan = None
            reason = (
                "proposal verified (policy follows)"
                if outcome.verified
                else f"proposal verified with backup plan {backup[0]}"  # type: ignore[index]
            )
            check = outcome if outcome.verified else backup[2]  # type: ignore[index]
            return self._finish(inp, started, "approve", reason, proposal, "", check)
        verdict, reason = "veto", f"proposal not proven safe ({outcome.reason})"
        for name, command, check in fallbacks:
            if check.verified:
                self._commit(name, command, check)
                return self._finish(inp, started, verdict, reason, command, name, check)
        if self._plan is not None and self._plan.steps_left > 0:
            plan = self._plan
            plan.steps_left -= 1
            step = plan.steps - plan.steps_left  # this period's step of the committed plan
            check = _Check(True, "committed plan", plan.lower[step:], plan.upper[step:])
            reason = f"{reason}; continuing the plan {plan.name} verified {step} decision(s) ago"
            return self._finish(
                inp, started, verdict, reason, plan.command, f"plan:{plan.name}", check
            )
        reason = f"{reason}; no fallback verified: neutral (alarm)"
        return self._finish(
            inp, started, verdict, reason, NEUTRAL, "neutral_unverified", _UNVERIFIED
        )

    def _commit(self, name: str, command: np.ndarray, check: _Check) -> None:
        """Remember a verified plan whose steps 2..N hold `command` (boxes per step)."""
        steps = self.settings.horizon_steps - 1
        self._plan = _Plan(name, np.asarray(command, dtype=float), check.lower, check.upper, steps)

    def _finish(
        self,
        inp: DecisionInput,
        started: float,
        verdict: str,
        reason: str,
        command: np.ndarray,
        fallback: str,
        outcome: _Check,
    ) -> ShieldDecision:
        compute_ms = (time.perf_counter() - started) * 1e3
        if compute_ms > self.settings.deadline_ms and outcome.verified:
            verdict, fallback, command, outcome = (
                "fail_closed",
                "neutral_unverified",
                NEUTRAL,
                _UNVERIFIED,
            )
            reason = f"deadline overrun ({compute_ms:.1f} ms > {self.settings.deadline_ms} ms)"
        self._recent_sent.append(np.asarray(command, dtype=float))
        source = "shield" if verdict == "approve" else f"fallback:{fallback}"
        sent = Command.from_values(command, stamp=inp.now, seq=self._seq, source=source)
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
