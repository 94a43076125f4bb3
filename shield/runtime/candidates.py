"""The shield's candidate rows and their verification in fast_reach batches.

Each decision verifies, from the (aged) estimate box: the proposal then the policy (N steps);
per fallback the proposal then that fallback (a backup plan) and the fallback from step 1;
per feedback fallback also its first command held ("<name>/held"). Fallback rows are verified
for up to plan_steps steps; a row's Check reports how many steps were proven (plans.py).
Functions take the Shield (settings, plant, network, collision hook, fast_settings).

Under scheduled actuation (shield/runtime/actuation.py) each row starts from its RowStart:
B*, the states over the switch window; a backup with a held tail is verified as that tail
from B*_2 for plan_steps - 1 steps, after the proposal's step whose states (RowStart.step1)
must be clear of the cage; backups onto a feedback law are not built (the shield commits
held plans only). With correlated starts (`stages_of`, actuation.prefix_stages) every row
starts from the estimate's box instead and goes through its fast_reach prefix (the schedule
up to its switch; a backup's proposal step and its tail's switch), whose states must be
clear of the cage; the lead (the stages up to its first command's switch) is every row's
step 1 and a backup's own two stages its step 2, so fast_reach proves the rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from shield.runtime.plans import NO_BOXES, Check
from shield.runtime.settings import FallbackCandidate

NOISE_SLACK = 1e-6  # relative: feedback rows are verified for noise * (1 + NOISE_SLACK)

__all__ = ["Row", "RowStart", "split_box", "candidate_rows", "row_groups", "verify_group",
           "verify_rows", "check_candidates", "approval_settled"]  # fmt: skip

# settle(rows, verified (R,), failed (R,)) -> (R,) bool: rows whose outcome no longer matters
Settle = Callable[[list, np.ndarray, np.ndarray], np.ndarray]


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


@dataclass(frozen=True)
class Row:
    """One verification row: `first` at step 1, then `later` held (None: the group's law).

    role: "policy" (the proposal, then the policy), "backup" (the proposal, then a fallback)
    or "own" (a fallback from step 1); fallback: the candidate it belongs to (None: policy);
    steps: how many steps this row is verified for.
    """

    name: str
    role: str
    fallback: FallbackCandidate | None
    first: np.ndarray
    later: np.ndarray | None
    steps: int


@dataclass(frozen=True)
class RowStart:
    """Where a row is verified from (scheduled actuation): the box lo, hi (n,); a backup
    verified as its held tail has step1_lo/hi (n,), the states over the proposal's step
    before it (None otherwise). lo None: no start box was proven (the row is unverified)."""

    lo: np.ndarray | None
    hi: np.ndarray | None
    step1_lo: np.ndarray | None = None
    step1_hi: np.ndarray | None = None


def candidate_rows(
    shield, proposal: np.ndarray | None, mean: np.ndarray, held_backups_only: bool = False
) -> list[Row]:
    """The rows of one decision: the proposal then the policy (N steps); per held
    fallback the proposal then it held (backup) and it held from step 1; per feedback
    fallback the proposal then its law (backup), its command for `mean` then its law,
    and that command held ("<name>/held"). Fallback rows are verified for plan_steps."""
    horizon, plan = shield.settings.horizon_steps, shield.settings.plan_steps
    rows: list[Row] = []
    if proposal is not None:
        rows.append(Row("policy", "policy", None, proposal, None, horizon))
    for f in shield.settings.fallbacks:
        first = f.command_for(mean)
        if f.kind == "held":
            if proposal is not None:
                rows.append(Row(f.name, "backup", f, proposal, first, plan))
            rows.append(Row(f.name, "own", f, first, first, plan))
            continue
        if proposal is not None and not held_backups_only:
            rows.append(Row(f.name, "backup", f, proposal, None, plan))
        rows.append(Row(f.name, "own", f, first, None, plan))
        rows.append(Row(f"{f.name}/held", "own", f, first, first, plan))
    return rows


def row_groups(shield, rows: list[Row]) -> list:
    """[(network, noise, feedback, rows)]: ONE batch verifies `rows`, fast_reach's affine
    `feedback` rows carrying the feedback laws; the observation error bound is the
    elementwise max of observation_noise and every feedback fallback's (sound for each law,
    conservative for the policy)."""
    feedback_rows = [r for r in rows if r.later is None and r.fallback is not None]
    noise = shield.settings.noise_array
    for r in feedback_rows:
        noise = np.maximum(noise, np.asarray(r.fallback.observation_noise))  # type: ignore[union-attr]
    gain = np.zeros((len(rows), 4, 8))
    offset = np.zeros((len(rows), 4))
    for k, r in enumerate(rows):
        if r.later is None and r.fallback is not None:
            gain[k], offset[k] = r.fallback.gain, r.fallback.offset
    # verified with a hair more than the configured bound, so that an estimate exactly at
    # it (its interval's rounding included) still lets a committed law go on
    return [(shield.network, noise * (1.0 + NOISE_SLACK), (gain, offset), rows)]


def verify_group(
    shield,
    network,
    noise,
    feedback,
    rows: list[Row],
    lo,
    hi,
    starts: list[RowStart] | None = None,
    stages_of: Callable | None = None,
    settle: Settle | None = None,
) -> list[Check]:
    """Verify one group's rows from the box (bisected along split_dims) in ONE batch; with
    `starts`, each row from its own box (a tail row: its held command from step 2 on); with
    `stages_of(firsts (R, 4), tails (R, 4), NaN: none) -> [PrefixStage]`, each row from the
    box through its prefix (a backup: its held tail from step 2 on). With `settle(rows,
    verified (R,), failed (R,)) -> (R,) bool` (e.g. approval_settled), asked after every
    step, the running rows it marks stop (fast_reach's settle hook): their Check is
    unverified with a reason starting with fast_reach.NOT_NEEDED; every other row's Check is
    the same as without it."""
    from shield.runtime.fast_reach import NOT_NEEDED, fast_reach

    if starts is None:
        starts = [RowStart(np.asarray(lo, float), np.asarray(hi, float))] * len(rows)
    tails = [s.step1_lo is not None for s in starts]
    if stages_of is not None:
        tails = [r.role == "backup" and r.later is not None for r in rows]
    usable = [k for k, s in enumerate(starts) if s.lo is not None and np.all(np.isfinite(s.lo))]
    checks: list[Check] = [Check(False, "no start box proven for this command", NO_BOXES,
                                 NO_BOXES)] * len(rows)  # fmt: skip
    if not usable:
        return checks
    blocked = set()
    for k in usable:  # a tail row: the states over the proposal's step must be clear first
        if tails[k] and stages_of is None:
            code = shield.collision.hook.check_batch(starts[k].step1_lo[None],
                                                     starts[k].step1_hi[None])[0]  # fmt: skip
            if code != 0:
                checks[k] = Check(False, "cage clearance not proven at step 1", NO_BOXES, NO_BOXES)
                blocked.add(k)
    usable = [k for k in usable if k not in blocked]
    if not usable:
        return checks
    sub_rows = [rows[k] for k in usable]
    pieces_lo, pieces_hi = [], []
    for k in usable:
        piece_lo, piece_hi = split_box(starts[k].lo, starts[k].hi, shield.settings.split_dims)
        pieces_lo.append(piece_lo)
        pieces_hi.append(piece_hi)
    pieces = pieces_lo[0].shape[0]
    # a tail row verifies its held command from step 2 on: held from its own step 1
    first = np.vstack([r.later if tails[k] else r.first for k, r in zip(usable, sub_rows,
                                                                         strict=True)])  # fmt: skip
    later = np.vstack([r.first if r.later is None else r.later for r in sub_rows])
    use_network = np.array([r.later is None and r.fallback is None for r in sub_rows])
    if feedback is None:  # a group of one law: the network is that law
        use_network = np.array([r.later is None for r in sub_rows])
    # with a prefix, the decision's own period until the row's command acts is the row's
    # step 1 (its "lead"; actuation.py, "Correlated starts"): fast_reach proves one step fewer
    lead_steps = int(stages_of is not None)
    target = np.array([max(1, r.steps - lead_steps - int(tails[k]))
                       for k, r in zip(usable, sub_rows, strict=True)])  # fmt: skip
    steps = int(target.max())
    extra = {"row_steps": np.repeat(target, pieces)}
    if feedback is not None:
        gain, offset = feedback[0][usable], feedback[1][usable]
        extra["feedback"] = (np.repeat(gain, pieces, axis=0), np.repeat(offset, pieces, axis=0))
    if stages_of is not None:
        nan = np.full(4, np.nan)
        row_tails = np.vstack([rows[k].later if tails[k] else nan for k in usable])
        stages = stages_of(np.vstack([r.first for r in sub_rows]), row_tails)
        # stages of every row (up to its first command's switch) and a backup's own ones
        lead_stages = [i for i, st in enumerate(stages) if st.active is None]
        tail_stages = [i for i, st in enumerate(stages) if st.active is not None]
        extra["prefix"] = [replace(st, command_lo=np.repeat(st.command_lo, pieces, axis=0),
                                   command_hi=np.repeat(st.command_hi, pieces, axis=0),
                                   active=None if st.active is None
                                   else np.repeat(st.active, pieces)) for st in stages]  # fmt: skip
    if settle is not None:
        extra["settle"] = _piece_settle(settle, rows, usable, pieces)
    try:
        result = fast_reach(
            shield.dynamics,
            network,
            np.concatenate(pieces_lo),
            np.concatenate(pieces_hi),
            np.repeat(first, pieces, axis=0),
            np.repeat(use_network, pieces),
            steps,
            shield.settings.control_period_s,
            noise,
            shield.collision.hook.check_batch,
            shield.fast_settings,
            later_control=np.repeat(later, pieces, axis=0),
            **extra,
        )
    except (ArithmeticError, ValueError) as err:  # a failed enclosure proves nothing
        for k in usable:
            checks[k] = Check(False, f"verification failed: {err}", NO_BOXES, NO_BOXES)
        return checks
    horizon = shield.settings.horizon_steps
    for index, (k, row) in enumerate(zip(usable, sub_rows, strict=True)):
        part = slice(index * pieces, (index + 1) * pieces)
        if row.later is not None:
            row_noise = None
        elif row.fallback is None or feedback is not None:
            row_noise = noise
        else:
            row_noise = np.asarray(row.fallback.observation_noise) * (1.0 + NOISE_SLACK)
        done = result.steps_done[part]
        moot = [r for r in result.reasons[part] if r.startswith(NOT_NEEDED)]
        if moot:  # stopped by `settle`: the decision does not depend on this row
            checks[k] = Check(False, moot[0], NO_BOXES, NO_BOXES)
            continue
        if stages_of is not None and np.any(done == 0):  # a piece's prefix failed
            failing = [r for r in result.reasons[part] if r]
            checks[k] = Check(False, failing[0] if failing else "prefix not proven", NO_BOXES,
                              NO_BOXES)  # fmt: skip
            continue
        # a row that stopped unproven at step s is proven for steps 1..s-1
        proven_each = np.where(result.verified[part], done, done - 1)
        proven = int(min(proven_each.min(), target[index]))
        failing = [r for r in result.reasons[part] if r]
        shown = int(done.min())
        period_lo = result.period_lower[part].min(axis=0)
        period_hi = result.period_upper[part].max(axis=0)
        if tails[k]:  # step 1 is the proposal's (its states checked above / in the prefix)
            proven, shown = proven + 1, shown + 1
            if stages_of is None:
                step1_lo, step1_hi = starts[k].step1_lo, starts[k].step1_hi
            else:  # the proposal's stage and its tail's switch window
                step1_lo = _stage_hull(result.prefix_stage_lower[part], tail_stages, np.nanmin)
                step1_hi = _stage_hull(result.prefix_stage_upper[part], tail_stages, np.nanmax)
            period_lo = np.vstack([step1_lo[None], period_lo])
            period_hi = np.vstack([step1_hi[None], period_hi])
        if lead_steps:  # step 1: the states until the row's first command acts
            proven, shown = proven + 1, shown + 1
            lead_lo = _stage_hull(result.prefix_stage_lower[part], lead_stages, np.nanmin)
            lead_hi = _stage_hull(result.prefix_stage_upper[part], lead_stages, np.nanmax)
            period_lo = np.vstack([lead_lo[None], period_lo])
            period_hi = np.vstack([lead_hi[None], period_hi])
        verified = proven >= horizon
        reason = "verified" if verified else (failing[0] if failing else "not proven")
        shown = horizon if verified else shown
        checks[k] = Check(verified, reason, period_lo[:shown], period_hi[:shown], proven,
                          period_lo[:proven], period_hi[:proven], row_noise)  # fmt: skip
    return checks


def _piece_settle(settle: Settle, rows: list[Row], usable: list[int], pieces: int):
    """fast_reach's settle hook over the batch's pieces (usable rows x pieces, row-major)
    from `settle` over the group's rows: a row is verified when all its pieces are proven
    over their whole horizon (then its Check is verified: proven = target + its lead and
    tail steps >= row.steps), failed when one stopped otherwise (or it is not in the batch:
    no start box). So `settle` sees a subset of the rows whose Checks will be verified."""

    def hook(verified: np.ndarray, running: np.ndarray) -> np.ndarray:
        row_verified = np.zeros(len(rows), dtype=bool)
        row_failed = np.ones(len(rows), dtype=bool)
        stopped = (~verified & ~running).reshape(-1, pieces).any(axis=1)
        row_failed[usable] = stopped
        row_verified[usable] = verified.reshape(-1, pieces).all(axis=1)
        stop = np.asarray(settle(rows, row_verified, row_failed), dtype=bool)
        return np.repeat(stop[usable], pieces)

    return hook


def approval_settled(require_held_plan: bool, engaged: bool) -> Settle:
    """The settle rule of Shield._decide_batched (decision.py): once the proposal is sure to
    be approved, the fallbacks' own rows ("own": only a veto reads them) are not needed.
    Approved: some continuation is verified (a backup plan, or the policy), a held one
    when require_held_plan, and, while a fallback is engaged, the policy itself."""

    def settle(rows: list[Row], verified: np.ndarray, failed: np.ndarray) -> np.ndarray:
        proven = [r for r, v in zip(rows, verified, strict=True) if v]
        policy = any(r.role == "policy" for r in proven)
        backup = any(r.role == "backup" and (r.later is not None or not require_held_plan)
                     for r in proven)  # fmt: skip
        approved = (backup or (policy and not require_held_plan)) and (policy or not engaged)
        return np.array([approved and r.role == "own" for r in rows], dtype=bool)

    return settle


def _stage_hull(boxes: np.ndarray, stages: list[int], reduce) -> np.ndarray:
    """(n,) hull bound of some prefix stages' boxes (pieces, S, n) (NaN: a stage that did not
    apply, skipped)."""
    return reduce(boxes[:, stages].reshape(-1, boxes.shape[-1]), axis=0)


def verify_rows(
    shield,
    lo: np.ndarray,
    hi: np.ndarray,
    proposal: np.ndarray | None,
    mean=None,
    start_of: Callable[[Row], RowStart] | None = None,
    stages_of: Callable | None = None,
    settle: Settle | None = None,
) -> list[tuple[Row, Check]]:
    """Every candidate row of the decision (candidate_rows) with its check; with
    `start_of` (scheduled actuation) each row from its own start box, with `stages_of`
    (scheduled, correlated starts) each from the box through its prefix; held backups only
    in both. settle: see verify_group (rows still needed are checked as without it)."""
    mean = 0.5 * (np.asarray(lo) + np.asarray(hi)) if mean is None else np.asarray(mean)
    proposal = None if proposal is None else np.asarray(proposal, dtype=float)
    scheduled = start_of is not None or stages_of is not None
    rows = candidate_rows(shield, proposal, mean, held_backups_only=scheduled)
    checked = []
    for network, noise, feedback, group in row_groups(shield, rows):
        starts = None if start_of is None else [start_of(r) for r in group]
        checks = verify_group(shield, network, noise, feedback, group, lo, hi, starts,
                              stages_of, settle)  # fmt: skip
        checked += list(zip(group, checks, strict=True))
    return checked


def check_candidates(
    shield, lo: np.ndarray, hi: np.ndarray, proposal: np.ndarray | None, mean=None
) -> tuple[Check | None, list[tuple[str, np.ndarray, Check]], list]:
    """Verify the proposal (if any), the proposal followed by each fallback (backup
    plans), and every fallback from step 1: one fast_reach batch per group
    (candidate_rows). mean: the estimate mean feedback fallbacks compute their command
    from (default: the box centre).

    Returns (the proposal's check or None, [(name, first command, check), ...] of the
    fallbacks from step 1 in configuration order (a feedback fallback's law row, then
    its held row), [(name, command, check), ...] of the backup plans). A check's boxes
    are the hull of its pieces' whole-period boxes.
    """
    outcome, own, backups = None, {}, {}
    for row, check in verify_rows(shield, lo, hi, proposal, mean):
        if row.role == "policy":
            outcome = check
        elif row.role == "backup":
            backups[row.name] = (row.name, row.later, check, row)
        else:
            own[row.name] = (row.name, row.first, check, row)
    order = []
    for f in shield.settings.fallbacks:
        order += [f.name] if f.kind == "held" else [f.name, f"{f.name}/held"]
    fallbacks = [own[name][:3] for name in order if name in own]
    backup_list = [backups[f.name][:3] for f in shield.settings.fallbacks if f.name in backups]
    return outcome, fallbacks, backup_list
