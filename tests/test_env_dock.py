"""The gymnasium docking env: API conformance, registration, episodes' ends, reward terms."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from shield.plant.geometry import load_cage
from shield.plant.simulate import simulate
from sim_stub import DOCK_ENV_ID, register_envs
from sim_stub.env import BlueROVDockEnv

CAGE = load_cage()


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")
def test_check_env_passes():
    # the docking state is unbounded (yaw is not wrapped), hence the infinite Box bounds
    check_env(BlueROVDockEnv(), skip_render_check=True)


def test_registered_entry_point_builds_the_env():
    register_envs()
    register_envs()  # idempotent
    assert gym.spec(DOCK_ENV_ID).entry_point == "sim_stub.env:BlueROVDockEnv"
    env = gym.make(DOCK_ENV_ID)
    obs, info = env.reset(seed=1)
    assert obs.shape == (8,) and obs.dtype == np.float32
    assert info["outcome"] == "running"
    env.close()


def test_reset_is_seeded_and_draws_from_the_profile():
    env = BlueROVDockEnv()
    first = [env.reset(seed=s)[0] for s in range(20)]
    again = [env.reset(seed=s)[0] for s in range(20)]
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    obs = np.array(first)
    lo = np.array(env.profile.lo, dtype=np.float32)
    hi = np.array(env.profile.hi, dtype=np.float32)
    assert np.all(obs >= lo) and np.all(obs <= hi)
    assert len({tuple(o) for o in first}) == 20


def test_docking_ends_with_the_bonus():
    env = BlueROVDockEnv()
    goal = CAGE.dock_goal
    env.reset(seed=0, options={"initial_state": [goal[0] - 0.02, 0, 0, 0, 0.1, 0, 0, 0]})
    _, reward, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and not truncated
    assert info["outcome"] == "docked"
    assert reward > env.reward_settings.docking_bonus - 1.0


def test_collision_ends_without_a_bonus():
    env = BlueROVDockEnv()
    # nose 2 cm from the back wall, moving at 0.5 m/s into it
    env.reset(seed=0, options={"initial_state": [0.86 - 0.2285 - 0.02, 0, 0, 0, 0.5, 0, 0, 0]})
    _, reward, terminated, _, info = env.step(np.array([1.0, 0, 0, 0], dtype=np.float32))
    assert terminated and info["outcome"] == "collision"
    assert reward < 1.0


def test_timeout_truncates():
    env = BlueROVDockEnv()
    env.reset(seed=0, options={"initial_state": [-2.0, 0, 0, 0, 0, 0, 0, 0]})
    for k in range(env.profile.max_steps):
        _, _, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert not terminated
        assert truncated == (k == env.profile.max_steps - 1)
    assert info["outcome"] == "timeout"


def test_env_and_batched_simulator_agree():
    env = BlueROVDockEnv()
    rng = np.random.default_rng(0)

    def policy(states):
        x, y, z, psi, u, v, w, r = np.atleast_2d(states).T
        return np.column_stack([0.4 - u, -2 * y - v, -2 * z - w, -psi - r])

    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        state0 = env.state
        result = simulate(state0[None], policy, 40, env.vehicle, cage=env.cage)
        for k in range(40):
            obs, _, terminated, _, info = env.step(policy(env.state)[0])
            np.testing.assert_allclose(env.state, result.states[0, k + 1], atol=1e-9)
            if terminated:
                break
    del rng


@pytest.mark.parametrize("action", [[np.nan, 0, 0, 0], [0, 0, 0], [np.inf] * 4])
def test_bad_actions_are_rejected(action):
    env = BlueROVDockEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(action))


def test_out_of_range_actions_are_saturated():
    a, b = BlueROVDockEnv(), BlueROVDockEnv()
    a.reset(seed=3)
    b.reset(seed=3)
    a.step(np.array([5.0, -7.0, 2.0, -3.0]))
    b.step(np.array([1.0, -1.0, 1.0, -1.0]))
    assert np.array_equal(a.state, b.state)


def test_imports_stay_light():
    """`import sim_stub` registers nothing and `shield.plant.state` pulls in no numpy."""
    import subprocess
    import sys

    code = (
        "import sys, sim_stub, shield.plant.state; "
        "assert 'gymnasium' not in sys.modules and 'numpy' not in sys.modules, sorted(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=30)


def _reward_after(reward_settings, actions, initial=(-2.0, 0.1, 0.0, 0.1, 0.1, 0.0, 0.0, 0.0)):
    env = BlueROVDockEnv(reward=reward_settings)
    env.reset(seed=0, options={"initial_state": list(initial)})
    return [env.step(np.asarray(a, dtype=np.float32))[1] for a in actions]


def test_effort_penalty_is_minus_weight_times_squared_command():
    from sim_stub.env import RewardSettings

    action = [0.5, -1.0, 0.25, 0.75]  # exactly representable in float32
    free = RewardSettings(effort_penalty=0.0, action_change_penalty=0.0)
    taxed = RewardSettings(effort_penalty=0.2, action_change_penalty=0.0)
    (r_free,) = _reward_after(free, [action])
    (r_taxed,) = _reward_after(taxed, [action])
    assert r_taxed - r_free == pytest.approx(-0.2 * float(np.sum(np.square(action))), abs=1e-12)


def test_action_change_penalty_uses_the_previous_command_and_resets():
    from sim_stub.env import RewardSettings

    actions = [[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [-0.5, 0.25, 0.0, 0.0]]
    free = RewardSettings(effort_penalty=0.0, action_change_penalty=0.0)
    taxed = RewardSettings(effort_penalty=0.0, action_change_penalty=0.3)
    differences = np.subtract(_reward_after(taxed, actions), _reward_after(free, actions))
    # a_0 = 0 after reset; then no change; then a change of (-1, 0.25, 0, 0)
    expected = [-0.3 * 0.25, 0.0, -0.3 * (1.0 + 0.0625)]
    np.testing.assert_allclose(differences, expected, atol=1e-12)
    # a second episode starts again from a_0 = 0
    env = BlueROVDockEnv(reward=taxed)
    env2 = BlueROVDockEnv(reward=free)
    for e in (env, env2):
        e.reset(seed=0, options={"initial_state": [-2.0, 0, 0, 0, 0, 0, 0, 0]})
        e.step(np.ones(4, dtype=np.float32))
        e.reset(seed=0, options={"initial_state": [-2.0, 0, 0, 0, 0, 0, 0, 0]})
    a = np.array([0.5, 0, 0, 0], dtype=np.float32)
    assert env.step(a)[1] - env2.step(a)[1] == pytest.approx(-0.3 * 0.25, abs=1e-12)


@pytest.mark.parametrize("field", ["effort_penalty", "action_change_penalty", "time_penalty"])
@pytest.mark.parametrize("value", [-0.1, float("nan")])
def test_bad_reward_settings_are_rejected(field, value):
    from sim_stub.env import RewardSettings

    with pytest.raises(ValueError, match=field):
        RewardSettings(**{field: value})
