"""The Gym env refuses wrong calls instead of guessing (issue 11, case 5)."""

import gymnasium as gym
import numpy as np
import pytest

from eril.tasks.env import EnvUsageError, ResetNeededError, TaskEnv


@pytest.fixture(scope="module")
def env():
    env = TaskEnv("push_buttons")
    yield env
    env.close()


def stay(obs):
    state = obs["robot_state"]
    return np.concatenate([state[14:17], state[17:21], [1.0, 0.0]])


def test_a_3x3_action_is_refused_not_reshaped(env):
    obs, _ = env.reset(seed=0, options={"variation": 0})
    with pytest.raises(EnvUsageError, match=r"shape \(9,\).*got shape \(3, 3\)"):
        env.step(stay(obs).reshape(3, 3))
    with pytest.raises(EnvUsageError, match="got shape"):
        env.step(stay(obs)[:8])
    obs, *_ = env.step(stay(obs))  # the refused calls did not count as key actions
    assert env.k == 1


@pytest.mark.parametrize("variation", [1.5, "2", True, -1, 10**6])
def test_bad_variations_are_refused(env, variation):
    with pytest.raises(EnvUsageError, match="variation must be"):
        env.reset(seed=0, options={"variation": variation})


def test_numpy_integer_variation_is_accepted(env):
    _, info = env.reset(seed=0, options={"variation": np.int64(3)})
    assert info["variation"] == 3


def test_step_after_termination_needs_a_reset(env):
    obs, _ = env.reset(seed=0, options={"variation": 0})
    bad = stay(obs)
    bad[0] = np.nan
    *_, terminated, _, info = env.step(bad)
    assert terminated and info["invalid_action"]
    with pytest.raises(ResetNeededError, match=r"call env.reset\(\)"):
        env.step(stay(obs))
    assert issubclass(ResetNeededError, gym.error.ResetNeeded)
    obs, _ = env.reset(seed=0, options={"variation": 0})
    env.step(stay(obs))  # fine again


def test_step_before_reset_is_refused():
    env = TaskEnv("push_buttons")
    with pytest.raises(ResetNeededError):
        env.step(np.zeros(9))
    env.close()
