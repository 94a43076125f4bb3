"""Scheduled actuation: which command acts when, and the boxes a decision verifies from.

The shield decides at `now` for a command that acts from t_act = now + L (L =
actuation_latency_s >= the decision deadline + the bus link): the approved Command carries
apply_at = t_act, and the driver holds it and sends it exactly then
(drivers/command_gate.py); until then the previous command acts. The driver's switch
reaches the vehicle within the residual jitter d (switch_jitter_s: the driver's timer, the
serial/UDP link, the autopilot's input loop): the command acting at time t is

    c_j   for t in [a_j + e_j, a_(j+1) + e_(j+1)],   |e_j| <= d,

for the commands c_j the shield sent with instants a_j, plus neutral where the driver's
dead-man may have fired (t > ref_j + deadman_timeout_s, ref_j = a_j; the shield assumes a
timeout no longer than the driver's). A fail-closed neutral is sent "at once" (apply_at
None, no instant to be late for): it switches somewhere in [now, now + compute + link + d].
Before any command is known, any command in [-1, 1]^4 may act (until the dead-man
neutralises it, counted from the shield's first decision: start_unknown). `ActuationSchedule` keeps
these switch windows; `pieces(t1, t2)` cuts [t1, t2] into intervals with the box of the
commands that may act there (a single command where the schedule is exact).

The boxes one decision verifies from (ages by ageing.age_intervals, which encloses the
state for ANY switching among the commands of a box, Picard; where one command is held
exactly, by ageing.age_held, fast_step's validated Taylor step):
1. prefix: the estimate's box [lo, hi] at its stamp t_e aged through the schedule's pieces
   to a - d (a = now + L): exact single commands except inside earlier switch windows;
   every state on the way (the window enclosures) must be clear of the cage;
2. start box of every candidate (whatever its first command c):
       B* = { x(t) : t in [a - d, a + d], under the commands already scheduled }
   (the whole-window enclosure of that 2d window; c plays no part: until the switch to c
   only the scheduled commands act), so whenever the switch to c really happens (at
   s_0 = a + e_0), x(s_0) is in B*.
   Safety is time-invariant: a plan verified from B* for its steps covers the real
   trajectory from s_0 on, as long as its commands switch on the grid s_0 + jT. A HELD plan
   (c held: no further switch) is therefore covered exactly, but only for its proven length
   P T counted from s_0, while its command is replaced at a_(k+m) + e_m, up to 2d later
   than s_0 + m T: a held plan proven for P steps covers m <= P - 1 periods, i.e. it may be
   continued by P - 2 decisions after the one that sent its first step (one fewer than at
   d = 0);
3. a backup plan (proposal p for one step, then c' held) switches once more, at
   a + T + e_1; that switch is handled like the first: p switches in somewhere in
   [a - d, a + d] (any switching between the scheduled commands and p there), acts alone
   over [a + d, a + T - d], and until the tail's switch p still acts, so
       B*_2 = { x(t) : t in [a + T - d, a + T + d], p acting since its switch }
   is the start box of every held tail c' (proven for P - 1 steps, continued by P - 2 later
   decisions as in 2). The states over the proposal's step (the hull of those three
   windows) must be clear of the cage.
Plans that switch at every step (the policy, a feedback law) are not covered by this
argument (each step's duration varies by up to 2d): under scheduled actuation the shield
verifies them (the policy's proof still decides when control goes back to the policy) but
commits and continues only held plans, so every command it sends is justified by a held
plan proven as above. Outside the proof, as at zero latency: a command the driver rejects as
late or bad, or a link loss, gives neutral at an unknown time (the system's fail-closed
state).

Correlated starts (prefix_stages; settings.correlated_start, the default under scheduled
actuation): instead of restarting every candidate from the box B* (which loses the
correlation between position and velocity the estimate's affine form carries), every row of
the fast_reach batch starts from the estimate's own box at its stamp t_e and goes through
fast_prefix stages on the affine forms:
1. the schedule's pieces from t_e to a - d (exact where one command is held, any switching
   inside earlier switch windows and where the dead-man may fire);
2. the row's switch window [a - d, a + d]: any switching among the commands scheduled there
   and the row's first command c (before the switch the former act, after it c);
3. a backup row only (proposal p, then c' held): p exactly over [a + d, a + T - d] (or any
   switching if the schedule says something else may act), then the tail's switch window
   [a + T - d, a + T + d] with any switching between p and c'.
The row's plan then goes on from a + d (a + T + d after a backup's tail switch) under its
command, which certainly acts by then, and its commands switch no earlier than the plan's
grid assumes. Its steps, as plan_book counts them: step 1 the lead (every state from t_e to
a + d, the decision's own period), step 2 the first command's period (a backup: the
proposal's, up to its tail's switch a + T + d), then one per period; fast_reach proves the
steps after the prefix. A held plan of P steps covers the vehicle until a + d + (P - 1) T,
so its command may be continued by P - 2 later decisions: the replacement by the m-th comes
at a + m T + e <= a + m T + d, covered for m <= P - 1 (the same count as the B* argument,
whose plans start up to 2d late; here the lead takes that step). The horizon N counts the
lead too: a verified row is proven until now + L + d + (N - 1) T, i.e. at least until
now + N T as at zero latency when L + d >= T.
Every stage's whole-stage box must be clear of the cage. Each switch window is widened by
time_margin (TIME_MARGIN_S plus 16 ulp of the instants) on both sides: the float
differences of the instants round by a few ulp, so the modelled stages always cover the
real switch (the exact piece before it shrinks by as much).

Times are float differences of monotonic instants whose rounding (1e-16 s) is far inside the
+-d windows that surround every switch.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from shield.runtime.ageing import AgedInterval, age_held, age_intervals
from shield.runtime.fast_prefix import PrefixStage

__all__ = ["ActuationSchedule", "Sent", "StartBoxes", "prefix_stages", "start_boxes",
           "time_margin"]  # fmt: skip

TIME_MARGIN_S = 1e-9  # every switch window widened by this on both sides (float instants)

N_COMMANDS = 4
NEUTRAL = np.zeros(N_COMMANDS)
ANY_LO, ANY_HI = -np.ones(N_COMMANDS), np.ones(N_COMMANDS)


@dataclass(frozen=True)
class Sent:
    """A command the driver was given: it starts acting somewhere in [switch_lo, switch_hi]
    (monotonic s) and the driver's dead-man counts from `ref`."""

    command: np.ndarray | None  # None: unknown, any command in [-1, 1]^4
    switch_lo: float
    switch_hi: float
    ref: float


class ActuationSchedule:
    """The commands sent recently with their switch windows (oldest first), and what may act
    at any time from them (module docstring)."""

    def __init__(self, deadman_s: float, keep: int = 12) -> None:
        self.deadman_s = float(deadman_s)
        self.entries: deque[Sent] = deque(maxlen=keep)

    def record(self, command: np.ndarray, switch_lo: float, switch_hi: float, ref: float) -> None:
        self.entries.append(Sent(np.asarray(command, dtype=float), switch_lo, switch_hi, ref))

    def assume_acting(self, command: np.ndarray) -> None:
        """Declare `command` acting since forever (e.g. neutral at a simulated start); the
        dead-man does not apply to it."""
        self.entries.clear()
        self.entries.append(Sent(np.asarray(command, dtype=float), -math.inf, -math.inf, math.inf))

    def start_unknown(self, now: float) -> None:
        """Nothing sent yet: any command may be acting (one the driver got before this shield
        started), until the dead-man has neutralised it, at the latest now + deadman_s."""
        if not self.entries:
            self.entries.append(Sent(None, -math.inf, -math.inf, now))  # type: ignore[arg-type]

    def clear(self) -> None:
        self.entries.clear()

    def _box_at(self, t: float, entries: list[Sent]) -> tuple[np.ndarray, np.ndarray]:
        """Hull of the commands that may act at `t` (not a breakpoint)."""
        started = [k for k, e in enumerate(entries) if e.switch_hi <= t]
        newest_certain = started[-1] if started else -1
        commands = []
        if newest_certain < 0:  # nothing known has certainly taken over: anything may act
            commands += [ANY_LO, ANY_HI]
        for k in range(max(newest_certain, 0), len(entries)):
            e = entries[k]
            if e.switch_lo > t:
                continue
            if t > e.ref + self.deadman_s:
                commands.append(NEUTRAL)
            elif e.command is None:  # unknown (what the driver held when we started)
                commands += [ANY_LO, ANY_HI]
            else:
                commands.append(e.command)
        stacked = np.vstack(commands)
        return stacked.min(axis=0), stacked.max(axis=0)

    def pieces(
        self, t1: float, t2: float, extra: tuple[Sent, ...] = ()
    ) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
        """[t1, t2] cut at every switch window end and dead-man instant: (start, end,
        command_lo, command_hi) per piece, neighbours with the same box merged."""
        entries = [*self.entries, *extra]
        if t2 <= t1:  # an empty interval: nothing acts long enough to matter
            lo, hi = self._box_at(t1, entries)
            return [(t1, t1, lo, hi)]
        cuts = {t1, t2}
        for e in entries:
            for t in (e.switch_lo, e.switch_hi, e.ref + self.deadman_s):
                if t1 < t < t2:
                    cuts.add(t)
        times = sorted(cuts)
        out: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        for start, end in zip(times[:-1], times[1:], strict=True):
            lo, hi = self._box_at(0.5 * (start + end), entries)
            if out and np.array_equal(out[-1][2], lo) and np.array_equal(out[-1][3], hi):
                out[-1] = (out[-1][0], end, lo, hi)
            else:
                out.append((start, end, lo, hi))
        return out

    def hull_over(
        self, t1: float, t2: float, extra: tuple[Sent, ...] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hull of the commands that may act at some time in [t1, t2]."""
        boxes = self.pieces(t1, t2, extra)
        return (np.min([b[2] for b in boxes], axis=0), np.max([b[3] for b in boxes], axis=0))


@dataclass(frozen=True)
class StartBoxes:
    """The boxes of one decision (module docstring).

    prefix_lo/hi (n,): every state from the estimate's stamp to a - d. first_lo/hi (K, n):
    B* per first command (the same box; NaN where not proven). tail_lo/hi (J, n): B*_2
    per held tail c'; step1_lo/hi (J, n): the hull of the states over the proposal's step
    before that tail (NaN where not proven).
    """

    prefix_lo: np.ndarray
    prefix_hi: np.ndarray
    first_lo: np.ndarray
    first_hi: np.ndarray
    tail_lo: np.ndarray
    tail_hi: np.ndarray
    step1_lo: np.ndarray
    step1_hi: np.ndarray


def _age_pieces(dynamics, lo, hi, pieces) -> tuple[AgedInterval | None, np.ndarray, np.ndarray]:
    """Age one box through consecutive pieces: (aged end or None, window hull lo, hi)."""
    window_lo, window_hi = lo.copy(), hi.copy()
    aged = AgedInterval(lo, hi, lo, hi)
    for start, end, command_lo, command_hi in pieces:
        if np.array_equal(command_lo, command_hi):  # one command held: the Taylor step
            step = age_held(dynamics, aged.end_lo, aged.end_hi, end - start, command_lo)
        else:
            (step,) = age_intervals(dynamics, aged.end_lo[None], aged.end_hi[None],
                                    np.array([end - start]), command_lo[None],
                                    command_hi[None])  # fmt: skip
        if step is None:
            return None, window_lo, window_hi
        aged = step
        window_lo = np.minimum(window_lo, step.window_lo)
        window_hi = np.maximum(window_hi, step.window_hi)
    return aged, window_lo, window_hi


def start_boxes(
    dynamics,
    schedule: ActuationSchedule,
    lo: np.ndarray,
    hi: np.ndarray,
    stamp: float,
    apply_at: float,
    jitter: float,
    period: float,
    firsts: np.ndarray,
    proposal: np.ndarray | None,
    tails: np.ndarray,
) -> StartBoxes | None:
    """The boxes for a decision whose command acts from `apply_at` (module docstring, items
    1-3); firsts (K, 4): the candidates' first commands; tails (J, 4): the held commands the
    proposal may hand over to. None when the prefix cannot be aged (estimate too old)."""
    n = lo.shape[0]
    a, d = float(apply_at), float(jitter)
    prefix, prefix_lo, prefix_hi = _age_pieces(dynamics, lo, hi, schedule.pieces(stamp, a - d))
    if prefix is None:
        return None
    firsts = np.atleast_2d(np.asarray(firsts, dtype=float))
    tails = np.asarray(tails, dtype=float).reshape(-1, N_COMMANDS)
    nan = np.full(n, np.nan)
    # B*: every state over [a - d, a + d] while the scheduled commands act (the switch to any
    # candidate happens somewhere in there, and until it does only they act)
    window, w_lo, w_hi = _age_pieces(dynamics, prefix.end_lo, prefix.end_hi,
                                     schedule.pieces(a - d, a + d))  # fmt: skip
    first_lo = np.tile(nan if window is None else w_lo, (len(firsts), 1))
    first_hi = np.tile(nan if window is None else w_hi, (len(firsts), 1))
    tail_lo = np.full((len(tails), n), np.nan)
    tail_hi, step1_lo, step1_hi = tail_lo.copy(), tail_lo.copy(), tail_lo.copy()
    if proposal is not None and len(tails):
        # the proposal p switches in at a +- d, acts alone until a + T - d, and the tail's
        # switch comes in [a + T - d, a + T + d], with p acting until it does: B*_2
        p_sent = (Sent(np.asarray(proposal, dtype=float), a - d, a + d, a),)
        b = a + period
        stages = [(a - d, a + d), (a + d, b - d), (b - d, b + d)]
        box_lo, box_hi = prefix.end_lo, prefix.end_hi
        hulls = []
        for t1, t2 in stages:
            aged, s_lo, s_hi = _age_pieces(dynamics, box_lo, box_hi,
                                           schedule.pieces(t1, t2, p_sent))  # fmt: skip
            if aged is None:
                break
            hulls.append((s_lo, s_hi))
            box_lo, box_hi = aged.end_lo, aged.end_hi
        if len(hulls) == len(stages):
            tail_lo[:], tail_hi[:] = hulls[-1]
            step1_lo[:] = np.minimum.reduce([h[0] for h in hulls])
            step1_hi[:] = np.maximum.reduce([h[1] for h in hulls])
    return StartBoxes(prefix_lo, prefix_hi, first_lo, first_hi, tail_lo, tail_hi,
                      step1_lo, step1_hi)  # fmt: skip


def time_margin(*instants: float) -> float:
    """How much every modelled switch window is widened on each side [s]: TIME_MARGIN_S plus
    16 units in the last place of the largest instant (the float differences of instants
    near it round by a few of those; monotonic clocks count from boot, so they grow)."""
    largest = max([1.0] + [abs(t) for t in instants])
    return TIME_MARGIN_S + 16.0 * float(np.spacing(largest))


def _hull_with(box: tuple[np.ndarray, np.ndarray], commands: np.ndarray):
    """(R, 4) lo, hi: the hull of one command box with each row's command."""
    return np.minimum(box[0], commands), np.maximum(box[1], commands)


def prefix_stages(
    schedule: ActuationSchedule,
    stamp: float,
    apply_at: float,
    jitter: float,
    period: float,
    firsts: np.ndarray,
    tails: np.ndarray | None = None,
) -> list[PrefixStage]:
    """The fast_reach prefix of every row (module docstring, "Correlated starts"): from the
    estimate's stamp to the row's step 1. firsts (R, 4): each row's first command (a
    backup's: the proposal p); tails (R, 4) or None: a backup row's held tail c' (NaN rows:
    no tail; the row's step 1 is then its first command's)."""
    firsts = np.atleast_2d(np.asarray(firsts, dtype=float))
    rows = firsts.shape[0]
    a, d = float(apply_at), float(jitter)
    margin = time_margin(a, float(stamp))
    window_start = max(float(stamp), a - d - margin)
    stages = []
    for start, end, lo, hi in schedule.pieces(float(stamp), window_start):
        if end > start:
            stages.append(PrefixStage(end - start, np.tile(lo, (rows, 1)), np.tile(hi, (rows, 1))))
    # the first switch: the scheduled commands, then each row's first command
    scheduled = schedule.hull_over(window_start, a + d + margin)
    lo, hi = _hull_with(scheduled, firsts)
    stages.append(PrefixStage(a + d + margin - window_start, lo, hi))
    if tails is None:
        return stages
    tails = np.asarray(tails, dtype=float).reshape(rows, N_COMMANDS)
    has_tail = np.all(np.isfinite(tails), axis=1)
    if not has_tail.any():
        return stages
    # between the switches the row's first command acts (what the schedule adds to it:
    # the first command switched in within [a - d, a + d], its dead-man counted from a)
    t1, t2, t3 = a + d + margin, a + period - d - margin, a + period + d + margin
    lo_p, hi_p = firsts.copy(), firsts.copy()
    lo_w, hi_w = firsts.copy(), firsts.copy()
    for k in np.flatnonzero(has_tail):
        sent = (Sent(firsts[k], a - d - margin, a + d + margin, a),)
        lo_p[k], hi_p[k] = schedule.hull_over(t1, t2, sent)
        window = schedule.hull_over(t2, t3, sent)
        lo_w[k], hi_w[k] = np.minimum(window[0], tails[k]), np.maximum(window[1], tails[k])
    stages.append(PrefixStage(t2 - t1, lo_p, hi_p, has_tail))
    stages.append(PrefixStage(t3 - t2, lo_w, hi_w, has_tail))
    return stages
