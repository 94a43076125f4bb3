"""Spec loader: the shared benchmark specs load; every kind of bad spec names its field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from shield.reach.spec import SpecError, load_spec

BENCHMARKS = Path(__file__).parents[1].parent / "shared" / "benchmarks"
SPECS = sorted(BENCHMARKS.glob("*.json")) if BENCHMARKS.is_dir() else []
needs_benchmarks = pytest.mark.skipif(
    not SPECS, reason=f"shared benchmark specs not found in {BENCHMARKS}"
)

B1 = {
    "format": "rovshield-reach/1",
    "name": "b1-test",
    "states": ["x0", "x1"],
    "controls": ["u"],
    "dynamics": {"kind": "ode", "rhs": {"x0": "x1", "x1": "u*x1^2 - x0"}},
    "controller": {
        "network": "net.txt",
        "format": "polar",
        "inputs": ["x0", "x1"],
        "outputs": ["u"],
    },  # fmt: skip
    "control_period": 0.2,
    "steps": 35,
    "initial_set": {"x0": [0.8, 0.9], "x1": [0.5, 0.6]},
    "goal": {"at_step": 35, "box": {"x0": [0.0, 0.2], "x1": [0.05, 0.3]}},
}


def write(tmp_path: Path, data: dict | str) -> Path:
    (tmp_path / "net.txt").write_text("2\n1\n0\nAffine\n1\n1\n0\n0\n1\n")
    path = tmp_path / "spec.json"
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


@needs_benchmarks
@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_shared_specs_load(path: Path) -> None:
    spec = load_spec(path)
    assert spec.name == path.stem
    assert spec.network_path.is_file()
    assert spec.initial_lo.shape == (len(spec.states),)
    assert np.all(spec.initial_lo <= spec.initial_hi)
    assert spec.properties, "every shared benchmark has a property"
    # the dynamics evaluate on numpy arrays in the spec's state order
    from shield.reach import NUMPY_OPS

    x = list(0.5 * (spec.initial_lo + spec.initial_hi))
    derivative = spec.dynamics.rhs(x, [0.1] * len(spec.controls), NUMPY_OPS)
    assert len(derivative) == len(spec.states)
    assert all(np.isfinite(float(d)) for d in derivative)


def test_valid_minimal_spec(tmp_path: Path) -> None:
    spec = load_spec(write(tmp_path, B1))
    assert spec.states == ("x0", "x1")
    assert spec.goal is not None and spec.goal.at_step == 35
    np.testing.assert_array_equal(spec.goal.lo, [0.0, 0.05])


def mutate(change) -> dict:
    data = copy.deepcopy(B1)
    change(data)
    return data


BAD = [
    (lambda d: d.update(format="rovshield-reach/2"), "format"),
    (lambda d: d["dynamics"]["rhs"].update(x1="u*x2^2"), "dynamics.rhs.x1: unknown name(s) x2"),
    (lambda d: d["dynamics"]["rhs"].update(x1="foo(x0)"), "unsupported function 'foo'"),
    (lambda d: d["dynamics"]["rhs"].pop("x1"), "dynamics.rhs.x1: missing"),
    (lambda d: d["dynamics"]["rhs"].update(x9="x0"), "dynamics.rhs.x9: unknown state"),
    (lambda d: d["dynamics"].update(kind="hybrid"), "dynamics.kind"),
    (lambda d: d["initial_set"].update(x0=[0.9, 0.8]), "initial_set.x0: lo 0.9 > hi 0.8"),
    (lambda d: d["initial_set"].pop("x1"), "initial_set.x1: missing"),
    (lambda d: d["initial_set"].update(x0=[0.1, 0.2, 0.3]), "initial_set.x0: expected [lo, hi]"),
    (lambda d: d["initial_set"].update(x7=[0.1, 0.2]), "initial_set.x7: unknown state"),
    (lambda d: d["goal"]["box"].update(z=[0, 1]), "goal.box.z: unknown state"),
    (lambda d: d["goal"].update(at_step=36), "goal.at_step"),
    (lambda d: d["controller"].update(network="missing.txt"), "controller.network: no such"),
    (lambda d: d["controller"].update(format="keras"), "controller.format"),
    (lambda d: d["controller"].update(inputs=["x0", "q"]), "controller.inputs[1]"),
    (lambda d: d["controller"].update(outputs=["v"]), "controller.outputs"),
    (lambda d: d.update(control_period=-0.2), "control_period: must be > 0"),
    (lambda d: d.update(steps=0), "steps: must be >= 1"),
    (lambda d: d.update(steps=3.5), "steps: expected an integer"),
    (lambda d: d.update(always=["x0 > 1"]), "always[0]"),
    (lambda d: d.update(avoid=[{"x0": [2, 1]}]), "avoid[0].x0: lo 2.0 > hi 1.0"),
    (lambda d: d.update(settings={"taylor_order": 40}), "settings.taylor_order"),
    (lambda d: d.update(settings={"colour": 1}), "settings.colour: unknown"),
    (lambda d: d.update(states=["x0", "x0"]), "states: duplicate"),
    (lambda d: d.update(states=["x0", "sin"]), "states[1]"),
    (lambda d: d.update(extra=1), "extra: unknown field"),
]


@pytest.mark.parametrize("change, fragment", BAD, ids=[f for _, f in BAD])
def test_bad_specs_name_the_field(tmp_path: Path, change, fragment: str) -> None:
    with pytest.raises(SpecError) as info:
        load_spec(write(tmp_path, mutate(change)))
    assert fragment in str(info.value)
    assert "spec.json" in str(info.value)


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_rejected(tmp_path: Path, literal: str) -> None:
    text = json.dumps(B1).replace('"x0": [0.8, 0.9]', f'"x0": [{literal}, 0.9]')
    with pytest.raises(SpecError, match=r"initial_set\.x0\[0\]: not finite"):
        load_spec(write(tmp_path, text))


def test_not_json(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="not valid JSON"):
        load_spec(write(tmp_path, "{format: nope"))
