"""Loader and validator of `rovshield-reach/1` spec files (../shared/benchmarks/README.md).

`load_spec(path) -> ReachSpec` validates everything that can be checked without the network
(names, dimensions, intervals, finiteness, expressions); `ReachSpec.to_problem()` loads the
network and builds the `ClosedLoopProblem`. Every error is a `SpecError` naming the file and
the field, e.g. `b1.json: initial_set.x0: lo 0.9 > hi 0.8`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shield.reach.expressions import (
    FUNCTIONS,
    Compiled,
    ExpressionError,
    compile_constraint,
    compile_expression,
)
from shield.reach.properties import AlwaysConstraint, AvoidBox, GoalBox

__all__ = ["ExpressionDynamics", "ReachSpec", "SpecError", "load_spec", "parse_spec"]

FORMAT = "rovshield-reach/1"
# Longest integration sub-step [s] unless the spec says otherwise (rounded to period / 2^k).
DEFAULT_INTEGRATION_STEP = 0.125
NETWORK_FORMATS = ("polar", "onnx", "torch")
# Settings hints a spec may carry, with their allowed ranges.
SETTING_RANGES: dict[str, tuple[float, float]] = {
    "taylor_order": (1, 12),
    "bernstein_order": (1, 12),
    "integration_step": (1e-6, 1e3),
    "substeps": (1, 1000),
    "remainder_estimation": (0.0, 1e6),
    "cutoff": (0.0, 1.0),
    "split_budget": (0, 100000),
}


class SpecError(ValueError):
    """A bad spec; the message names the file and the field."""


@dataclass(frozen=True)
class ExpressionDynamics:
    """`Dynamics` (contract section 4) from spec expressions: one expression per state.

    `rhs(state, control, ops)` returns the derivative (kind "ode") or the next state
    (kind "discrete"); state (n,) and control (m,) are sequences of floats, arrays or
    Taylor models.
    """

    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    kind: str
    expressions: tuple[str, ...]
    compiled: tuple[Compiled, ...] = field(repr=False, compare=False)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    def rhs(self, state: Sequence[Any], control: Sequence[Any], ops: Any) -> list[Any]:
        env = dict(zip(self.state_names, state, strict=True))
        env.update(zip(self.control_names, control, strict=True))
        return [function(env, ops) for function in self.compiled]


@dataclass(frozen=True)
class ReachSpec:
    """A validated spec. Arrays are in the spec's state order."""

    path: Path
    name: str
    states: tuple[str, ...]
    controls: tuple[str, ...]
    dynamics: ExpressionDynamics
    network_path: Path
    network_format: str
    network_inputs: tuple[int, ...]
    control_period: float
    steps: int
    initial_lo: np.ndarray
    initial_hi: np.ndarray
    goal: GoalBox | None
    always: tuple[AlwaysConstraint, ...]
    avoid: tuple[AvoidBox, ...]
    settings: Mapping[str, float]

    def reach_settings(
        self, mode: str = "optimized", order: int | None = None, substeps: int | None = None
    ) -> Any:
        """ReachSettings from the spec's hints, overridden by explicit arguments.

        Sub-steps: `substeps` hint, else period / integration_step (default
        DEFAULT_INTEGRATION_STEP), rounded up to a power of two.
        """
        from shield.reach.closed_loop import ReachSettings

        hints = self.settings
        if substeps is None:
            if "substeps" in hints:
                substeps = int(hints["substeps"])
            else:
                step = hints.get("integration_step", DEFAULT_INTEGRATION_STEP)
                substeps = max(1, math.ceil(self.control_period / step - 1e-9))
        substeps = 1 << max(0, (int(substeps) - 1).bit_length())
        return ReachSettings(
            taylor_order=int(order or hints.get("taylor_order", 4)),
            bernstein_order=int(hints.get("bernstein_order", 4)),
            mode=mode,
            substeps=substeps,
        )

    @property
    def properties(self) -> tuple[Any, ...]:
        return ((self.goal,) if self.goal else ()) + self.always + self.avoid

    def to_problem(self) -> Any:
        """Load the network and build the ClosedLoopProblem (raises SpecError on a bad file)."""
        from shield.reach.closed_loop import ClosedLoopProblem
        from shield.reach.loaders import load_network
        from shield.reach.network import NetworkFormatError

        try:
            network = load_network(self.network_path, format=self.network_format)
        except (NetworkFormatError, OSError, ValueError) as error:
            raise SpecError(f"{self.path.name}: controller.network: {error}") from error
        if network.n_inputs != len(self.network_inputs):
            raise SpecError(
                f"{self.path.name}: controller.inputs: {len(self.network_inputs)} names but "
                f"the network has {network.n_inputs} inputs"
            )
        if network.n_outputs != len(self.controls):
            raise SpecError(
                f"{self.path.name}: controller.outputs: {len(self.controls)} names but "
                f"the network has {network.n_outputs} outputs"
            )
        return ClosedLoopProblem(
            dynamics=self.dynamics,
            network=network,
            network_inputs=self.network_inputs,
            initial_lo=self.initial_lo,
            initial_hi=self.initial_hi,
            control_period=self.control_period,
            steps=self.steps,
            properties=self.properties,
        )


class _Reader:
    def __init__(self, path: Path) -> None:
        self.file = path.name

    def fail(self, where: str, message: str) -> SpecError:
        return SpecError(f"{self.file}: {where}: {message}")

    def get(self, data: Mapping[str, Any], key: str, kind: type | tuple, where: str = "") -> Any:
        where = where or key
        if key not in data:
            raise self.fail(where, "missing")
        value = data[key]
        if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
            raise self.fail(where, f"expected {_kind_name(kind)}, got {type(value).__name__}")
        return value

    def number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(where, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(where, f"not finite: {value!r}")
        return float(value)

    def names(self, data: Mapping[str, Any], key: str) -> tuple[str, ...]:
        names = self.get(data, key, list)
        if not names:
            raise self.fail(key, "empty")
        for i, name in enumerate(names):
            if not isinstance(name, str) or not name.isidentifier():
                raise self.fail(f"{key}[{i}]", f"not a valid name: {name!r}")
            if name in FUNCTIONS:
                raise self.fail(f"{key}[{i}]", f"{name!r} is a function name")
        if len(set(names)) != len(names):
            raise self.fail(key, "duplicate names")
        return tuple(names)

    def interval(self, value: Any, where: str) -> tuple[float, float]:
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(where, f"expected [lo, hi], got {value!r}")
        lo, hi = self.number(value[0], where + "[0]"), self.number(value[1], where + "[1]")
        if lo > hi:
            raise self.fail(where, f"lo {lo} > hi {hi}")
        return lo, hi

    def box(
        self, value: Any, where: str, states: tuple[str, ...], complete: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(value, dict):
            raise self.fail(where, "expected an object {state: [lo, hi]}")
        unknown = sorted(set(value) - set(states))
        if unknown:
            raise self.fail(f"{where}.{unknown[0]}", f"unknown state; known: {', '.join(states)}")
        missing = [s for s in states if s not in value]
        if complete and missing:
            raise self.fail(f"{where}.{missing[0]}", "missing (every state must be named)")
        lo = np.full(len(states), -np.inf)
        hi = np.full(len(states), np.inf)
        for i, state in enumerate(states):
            if state in value:
                lo[i], hi[i] = self.interval(value[state], f"{where}.{state}")
        return lo, hi


def _kind_name(kind: type | tuple) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {dict: "an object", list: "a list", str: "a string", int: "an integer"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def parse_spec(data: Any, path: Path) -> ReachSpec:
    """Validate the decoded JSON `data` of the spec file at `path`."""
    reader = _Reader(path)
    if not isinstance(data, dict):
        raise reader.fail("(top level)", "expected a JSON object")
    if data.get("format") != FORMAT:
        raise reader.fail("format", f"expected {FORMAT!r}, got {data.get('format')!r}")
    known_keys = {
        "format", "name", "states", "controls", "dynamics", "controller", "control_period",
        "steps", "initial_set", "goal", "always", "avoid", "settings", "description",
    }  # fmt: skip
    unknown_keys = sorted(set(data) - known_keys)
    if unknown_keys:
        raise reader.fail(unknown_keys[0], "unknown field")
    name = reader.get(data, "name", str)
    states = reader.names(data, "states")
    controls = reader.names(data, "controls")
    if set(states) & set(controls):
        raise reader.fail("controls", f"names shared with states: {set(states) & set(controls)}")

    controller = reader.get(data, "controller", dict)
    network_file = reader.get(controller, "network", str, "controller.network")
    network_path = (path.parent / network_file).resolve()
    if not network_path.is_file():
        raise reader.fail("controller.network", f"no such file: {network_path}")
    network_format = reader.get(controller, "format", str, "controller.format")
    if network_format not in NETWORK_FORMATS:
        raise reader.fail("controller.format", f"{network_format!r} not in {NETWORK_FORMATS}")
    inputs = reader.get(controller, "inputs", list, "controller.inputs")
    for i, input_name in enumerate(inputs):
        if input_name not in states:
            raise reader.fail(f"controller.inputs[{i}]", f"unknown state {input_name!r}")
    outputs = reader.get(controller, "outputs", list, "controller.outputs")
    if sorted(map(str, outputs)) != sorted(controls) or len(outputs) != len(controls):
        raise reader.fail("controller.outputs", f"must name each control once: {controls}")

    dynamics_data = reader.get(data, "dynamics", dict)
    kind = reader.get(dynamics_data, "kind", str, "dynamics.kind")
    if kind not in ("ode", "discrete"):
        raise reader.fail("dynamics.kind", f"expected 'ode' or 'discrete', got {kind!r}")
    rhs = reader.get(dynamics_data, "rhs", dict, "dynamics.rhs")
    extra = sorted(set(rhs) - set(states))
    if extra:
        raise reader.fail(f"dynamics.rhs.{extra[0]}", "unknown state")
    expressions, compiled = [], []
    for state in states:
        where = f"dynamics.rhs.{state}"
        text = rhs.get(state)
        if text is None:
            raise reader.fail(where, "missing (one expression per state)")
        if isinstance(text, int | float) and not isinstance(text, bool):
            text = repr(reader.number(text, where))
        if not isinstance(text, str):
            raise reader.fail(where, f"expected an expression string, got {text!r}")
        try:
            compiled.append(compile_expression(text, states + tuple(outputs)))
        except ExpressionError as error:
            raise reader.fail(where, str(error)) from error
        expressions.append(text)
    dynamics = ExpressionDynamics(states, tuple(outputs), kind, tuple(expressions), tuple(compiled))

    control_period = reader.number(reader.get(data, "control_period", (int, float)),
                                   "control_period")  # fmt: skip
    if control_period <= 0:
        raise reader.fail("control_period", f"must be > 0, got {control_period}")
    steps = reader.get(data, "steps", int)
    if steps < 1:
        raise reader.fail("steps", f"must be >= 1, got {steps}")
    initial_lo, initial_hi = reader.box(
        reader.get(data, "initial_set", dict), "initial_set", states, complete=True
    )

    goal = None
    if "goal" in data:
        goal_data = reader.get(data, "goal", dict)
        at_step = reader.get(goal_data, "at_step", int, "goal.at_step")
        if not 1 <= at_step <= steps:
            raise reader.fail("goal.at_step", f"must be in 1..{steps}, got {at_step}")
        goal_lo, goal_hi = reader.box(
            reader.get(goal_data, "box", dict, "goal.box"), "goal.box", states, complete=False
        )
        goal = GoalBox(at_step, goal_lo, goal_hi, f"goal at step {at_step}")

    always = []
    for i, text in enumerate(data.get("always", [])):
        try:
            always.append(AlwaysConstraint(compile_constraint(text, states), states))
        except ExpressionError as error:
            raise reader.fail(f"always[{i}]", str(error)) from error
    avoid_list = data.get("avoid", [])
    if not isinstance(avoid_list, list):
        raise reader.fail("avoid", "expected a list of boxes")
    avoid = []
    for i, box in enumerate(avoid_list):
        lo, hi = reader.box(box, f"avoid[{i}]", states, complete=False)
        avoid.append(AvoidBox(lo, hi, f"avoid box {i}"))

    settings: dict[str, float] = {}
    for key, value in data.get("settings", {}).items():
        if key not in SETTING_RANGES:
            raise reader.fail(f"settings.{key}", f"unknown; known: {', '.join(SETTING_RANGES)}")
        number = reader.number(value, f"settings.{key}")
        low, high = SETTING_RANGES[key]
        if not low <= number <= high:
            raise reader.fail(f"settings.{key}", f"{number} outside [{low}, {high}]")
        settings[key] = number

    return ReachSpec(
        path=path,
        name=name,
        states=states,
        controls=tuple(outputs),
        dynamics=dynamics,
        network_path=network_path,
        network_format=network_format,
        network_inputs=tuple(states.index(s) for s in inputs),
        control_period=control_period,
        steps=steps,
        initial_lo=initial_lo,
        initial_hi=initial_hi,
        goal=goal,
        always=tuple(always),
        avoid=tuple(avoid),
        settings=settings,
    )


def load_spec(path: str | Path) -> ReachSpec:
    """Read and validate a `rovshield-reach/1` JSON file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise SpecError(f"{path}: cannot read: {error}") from error
    try:
        data = json.loads(text, parse_constant=lambda c: math.nan)
    except json.JSONDecodeError as error:
        raise SpecError(f"{path.name}: not valid JSON: {error}") from error
    return parse_spec(data, path)
