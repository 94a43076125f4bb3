"""The BlueROV2 docking system: config, Monte Carlo failures, verifier soundness by simulation."""

from __future__ import annotations

import numpy as np
import pytest

from shield.reliability.docking import DEFAULT_CONFIG, docking_system, load_reliability_config


def _config(tmp_path, steps=8, **changes):
    text = DEFAULT_CONFIG.read_text().replace("steps = 200", f"steps = {steps}")
    for key, value in changes.items():
        text = "\n".join(
            f"{key} = {value}" if line.split("=")[0].strip() == key else line
            for line in text.splitlines()
        )
    path = tmp_path / "reliability.toml"
    path.write_text(text)
    return path


def test_config_errors_name_file_and_key(tmp_path):
    assert load_reliability_config().steps == 200
    with pytest.raises(ValueError, match=r"reliability.toml: key 'horizon.steps'.*allowed"):
        load_reliability_config(_config(tmp_path, steps=0))
    with pytest.raises(ValueError, match="verifier.mode"):
        docking_system(_config(tmp_path, mode='"fast"'))


def test_monte_carlo_failure_is_the_simulated_collision(tmp_path):
    from policy.actor import load_actor
    from shield.plant import body_collides, load_cage, load_vehicle
    from shield.plant.simulate import simulate

    system = docking_system(_config(tmp_path, steps=30))
    rng = np.random.default_rng(0)
    x0 = np.zeros((40, 8))
    x0[:, 0] = rng.uniform(-1.5, -0.3, 40)
    x0[:, 1] = rng.uniform(-0.5, 0.5, 40)
    x0[:, 3] = rng.uniform(-0.5, 0.5, 40)
    x0[0] = [0.43, 0.31, 0, 0, 0, 0, 0, 0]  # the body box in the starboard wall at the start
    cage = load_cage()
    assert body_collides(x0[0], cage)
    failed = system.failure_fn(x0)
    expected = simulate(x0, load_actor().act, 30, load_vehicle(), 0.1, 5, cage, record=False)
    np.testing.assert_array_equal(failed, expected.collided)
    assert failed[0]


def _reach_ready() -> bool:
    try:
        from shield.reach import NetworkReachSettings, propagate_network  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _reach_ready(), reason="shield.reach network propagation not there yet")
def test_verified_cells_are_safe_in_simulation_and_counterexamples_are_real(tmp_path):
    from shield.reliability.verdicts import verdict_outcome

    system = docking_system(_config(tmp_path, steps=8, search_samples=16))
    centres = np.array([[-1.6, 0.0, 0.0, 0.0, 0.2, 0, 0, 0], [0.43, 0.31, 0, 0, 0, 0, 0, 0]])
    radius = np.array([0.01, 0.01, 0.01, 0.005, 0.005, 0.005, 0.005, 0.005])
    lo, hi = centres - radius, centres + radius
    verdicts = system.verifier.verify_cells(lo, hi)
    outcomes = [verdict_outcome(v) for v in verdicts]
    # Far from the cage, 0.8 s ahead: proven; starting inside the starboard wall: never.
    assert outcomes[0] == "verified" and outcomes[1] != "verified"
    rng = np.random.default_rng(1)
    x0 = centres[0] + radius * rng.uniform(-1, 1, (64, 8))
    assert not system.failure_fn(np.vstack([x0, lo[:1], hi[:1]])).any()
    if outcomes[1] == "violated":
        start = np.asarray(verdicts[1].counterexample.initial_state)
        assert np.all((lo[1] <= start) & (start <= hi[1]))
        assert system.failure_fn(start[None])[0]
