"""Settings of the runtime shield, from configs/shield.toml (validated on load)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shield.plant.config_io import ConfigReader, repo_config_path
from shield.plant.state import N_COMMANDS, N_STATES

__all__ = ["FallbackCandidate", "ShieldSettings", "load_shield_settings"]


@dataclass(frozen=True)
class FallbackCandidate:
    """What the shield may send instead of a vetoed proposal.

    kind "held": `command` held over the plan. kind "feedback": the state-feedback law
    u = clip(gain @ x_hat + offset, -1, 1) (gain (4, 8), offset (4,); shield.runtime.feedback),
    its command computed from the estimate mean, verified with the law acting at steps 2..N on
    the reach set plus an observation error inside `observation_noise` (8 half-widths); for a
    feedback fallback `command` is unused (zeros).
    """

    name: str
    command: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    kind: str = "held"
    gain: tuple[tuple[float, ...], ...] = ()
    offset: tuple[float, ...] = ()
    observation_noise: tuple[float, ...] = ()

    def command_for(self, observed: np.ndarray) -> np.ndarray:
        """The command this fallback sends when the state is observed as `observed` (8,)."""
        if self.kind == "held":
            return np.asarray(self.command, dtype=float)
        from shield.runtime.feedback import feedback_command

        return feedback_command(np.asarray(self.gain), np.asarray(self.offset), observed)


@dataclass(frozen=True)
class ShieldSettings:
    """See configs/shield.toml for the meaning and units of each field.

    plan_steps (>= horizon_steps): steps fallback rows and backup plans are verified for;
    engaged_steps: periods after a veto during which only a proof of the policy itself
    (not a backup plan) hands control back to it. require_held_plan: commit (approve, or
    send a fallback) only when a held-command plan starting with that command is proven.
    hysteresis_steps (scheduled actuation only; 0 = off): a committed plan of an earlier
    fallback with more steps left than this goes on instead of a later fallback.
    correlated_start (scheduled actuation only): every candidate starts from the estimate's
    box through its fast_reach prefix (actuation.prefix_stages; True) or from the boxes at
    its switch window (actuation.start_boxes; False, the earlier method).
    """

    control_period_s: float = 0.1
    horizon_steps: int = 10
    max_estimate_age_s: float = 0.3
    max_proposal_age_s: float = 0.3
    deadline_ms: float = 80.0
    actuation_latency_s: float = 0.0
    switch_jitter_s: float = 0.01
    deadman_timeout_s: float = 0.3
    taylor_order: int = 2
    bernstein_order: int = 3
    mode: str = "optimized"
    substeps: int = 1
    engine: str = "affine"
    max_generators: int = 24
    split_dims: tuple[int, ...] = ()
    plan_steps: int = 10
    engaged_steps: int = 0
    require_held_plan: bool = False
    hysteresis_steps: int = 0
    correlated_start: bool = True
    observation_noise: tuple[float, ...] = (0.03,) * N_STATES
    fallbacks: tuple[FallbackCandidate, ...] = (FallbackCandidate("neutral", (0.0, 0.0, 0.0, 0.0)),)

    @property
    def noise_array(self) -> np.ndarray:
        return np.asarray(self.observation_noise, dtype=float)


def _split_dims(cfg: ConfigReader) -> tuple[int, ...]:
    raw = cfg.raw("verification.split_dims")
    if (
        not isinstance(raw, list)
        or len(raw) > 4
        or not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d < N_STATES
                   for d in raw)
    ):  # fmt: skip
        raise cfg.error(
            "verification.split_dims",
            f"must be a list of at most 4 state indices 0..7, got {raw!r}",
        )
    return tuple(raw)


def _optional_flag(cfg: ConfigReader, table: str, key: str, default: bool) -> bool:
    section = cfg.raw(table)
    if not isinstance(section, dict) or key not in section:
        return default
    return cfg.flag(f"{table}.{key}")


def _fallback(cfg: ConfigReader, i: int, entry: object) -> FallbackCandidate:
    """One [[fallback]] table, validated (errors name fallback[i].key and the range)."""
    key = f"fallback[{i}]"
    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
        raise cfg.error(f"{key}.name", "each fallback needs a name (string)")
    sub = ConfigReader(cfg.path, {key: entry})
    kind = entry.get("kind", "held")
    if kind not in ("held", "feedback"):
        raise cfg.error(f"{key}.kind", f"{kind!r} is not one of ('held', 'feedback')")
    if kind == "held":
        command = sub.numbers(f"{key}.command", N_COMMANDS, lo=-1.0, hi=1.0)
        return FallbackCandidate(entry["name"], command)  # type: ignore[arg-type]
    rows = entry.get("gain")
    if not isinstance(rows, list) or len(rows) != N_COMMANDS:
        raise cfg.error(
            f"{key}.gain", f"must be {N_COMMANDS} rows (surge, sway, heave, yaw) of "
            f"{N_STATES} numbers (per x y z psi u v w r), got {rows!r}"
        )  # fmt: skip
    gain = tuple(
        ConfigReader(cfg.path, {key: {"gain": {str(j): row}}}).numbers(
            f"{key}.gain.{j}", N_STATES, lo=-100.0, hi=100.0
        )
        for j, row in enumerate(rows)
    )
    offset = sub.numbers(f"{key}.offset", N_COMMANDS, lo=-10.0, hi=10.0)
    noise = sub.numbers(f"{key}.observation_noise", N_STATES, lo=0.0, hi=10.0)
    return FallbackCandidate(
        entry["name"], kind="feedback", gain=gain, offset=offset, observation_noise=noise
    )


def load_shield_settings(path: str | Path | None = None) -> ShieldSettings:
    """Read and validate configs/shield.toml (or `path`); errors name file, key and range."""
    cfg = ConfigReader.open(path or repo_config_path("shield.toml"))
    raw_fallbacks = cfg.raw("fallback")
    if not isinstance(raw_fallbacks, list) or not raw_fallbacks:
        raise cfg.error("fallback", "must be a non-empty list of [[fallback]] tables")
    fallbacks = tuple(_fallback(cfg, i, entry) for i, entry in enumerate(raw_fallbacks))
    names = [f.name for f in fallbacks]
    if len(set(names)) != len(names):
        raise cfg.error("fallback", f"fallback names must be unique, got {names}")
    horizon = cfg.integer("timing.horizon_steps", 1, 200)
    substeps = cfg.integer("verification.substeps", 1, 64)
    if substeps & (substeps - 1):
        raise cfg.error("verification.substeps", f"{substeps} is not a power of two (1, 2, 4, ..)")
    period = cfg.number("timing.control_period_s", 0.0, 10.0, lo_open=True)
    deadline_ms = cfg.number("timing.deadline_ms", 0.0, 10_000.0, lo_open=True)
    latency = cfg.number("timing.actuation_latency_s", 0.0, 10.0)
    jitter = cfg.number("timing.switch_jitter_s", 0.0, 0.5 * period, hi_open=True)
    if latency > 0.0 and latency < deadline_ms * 1e-3 + jitter:
        raise cfg.error(
            "timing.actuation_latency_s",
            f"{latency} s is shorter than the deadline ({deadline_ms} ms) plus switch_jitter_s: a "
            "command could reach the driver after its instant; allowed: 0 (off) or >= "
            f"{deadline_ms * 1e-3 + jitter:.3f}",
        )
    engine = cfg.choice("verification.engine", ("affine", "taylor"))
    if latency > 0.0 and engine != "affine":
        raise cfg.error("verification.engine", 'scheduled actuation needs engine "affine"')
    return ShieldSettings(
        control_period_s=period,
        horizon_steps=horizon,
        max_estimate_age_s=cfg.number("timing.max_estimate_age_s", 0.0, 10.0, lo_open=True),
        max_proposal_age_s=cfg.number("timing.max_proposal_age_s", 0.0, 10.0, lo_open=True),
        deadline_ms=deadline_ms,
        actuation_latency_s=latency,
        switch_jitter_s=jitter,
        deadman_timeout_s=cfg.number("timing.deadman_timeout_s", 0.0, 5.0, lo_open=True),
        taylor_order=cfg.integer("verification.taylor_order", 1, 6),
        bernstein_order=cfg.integer("verification.bernstein_order", 1, 10),
        mode=cfg.choice("verification.mode", ("optimized", "polar")),
        substeps=substeps,
        engine=engine,
        max_generators=cfg.integer("verification.max_generators", 1, 256),
        split_dims=_split_dims(cfg),
        plan_steps=cfg.integer("verification.plan_steps", horizon, 400),
        engaged_steps=cfg.integer("verification.engaged_steps", 0, 10_000),
        require_held_plan=cfg.flag("verification.require_held_plan"),
        hysteresis_steps=cfg.integer("verification.hysteresis_steps", 0, 400),
        correlated_start=_optional_flag(cfg, "timing", "correlated_start", True),
        observation_noise=cfg.numbers("verification.observation_noise", N_STATES, 0.0, 10.0),
        fallbacks=fallbacks,
    )
