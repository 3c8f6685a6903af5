"""The Gymnasium environment, on push_buttons (the task the framework was built with)."""

import gymnasium as gym
import numpy as np
import pytest

import eril.tasks.env  # noqa: F401  (registers eril/<task>-v0)
from eril.tasks import TASK_NAMES
from eril.tasks.env import TaskEnv


@pytest.fixture(scope="module")
def env():
    env = gym.make("eril/push_buttons-v0").unwrapped
    yield env
    env.close()


def scripted_actions(env):
    """The task's demo waypoints as 9-D key actions (what a perfect policy would output)."""
    actions = []
    for wp in env.task.waypoints(env.sim):
        pos, quat = wp.pose()
        actions.append(np.concatenate([pos, quat, [0.0, 1.0]]))
    return actions


def test_all_tasks_are_registered():
    for name in TASK_NAMES:
        assert f"eril/{name}-v0" in gym.registry


def test_reset_is_seeded_and_takes_a_variation(env):
    obs1, info1 = env.reset(seed=5, options={"variation": 4})
    obs2, info2 = env.reset(seed=5, options={"variation": 4})
    assert info1["variation"] == 4 and "button" in info1["description"]
    np.testing.assert_array_equal(obs1["task_state"], obs2["task_state"])
    assert env.observation_space.contains(obs1)
    obs3, _ = env.reset(seed=6, options={"variation": 4})
    assert not np.allclose(obs1["task_state"], obs3["task_state"])


def test_step_reports_work_and_ends_on_success(env):
    env.reset(seed=1, options={"variation": 1})  # two buttons
    actions = scripted_actions(env)
    total, taken = 0.0, 0
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        total += info["work"]
        taken += 1
        assert info["work"] >= 0 and info["n_steps"] >= 0 and obs["robot_state"].shape == (21,)
        if terminated:
            break
    assert info["success"] and reward == 1.0 and terminated and not truncated
    assert taken == len(actions)
    assert total > 0


def test_invalid_action_ends_the_episode(env):
    env.reset(seed=2, options={"variation": 0})
    a = scripted_actions(env)[0]
    a[0] = np.nan
    obs, reward, terminated, truncated, info = env.step(a)
    assert terminated and reward == 0.0 and "non-finite" in info["invalid_action"]
    env.reset(seed=2, options={"variation": 0})
    far = np.array([0.7, 0.5, 0.62, 1, 0, 0, 0, 1, 0])
    *_, terminated, _, info = env.step(far)
    assert terminated and "out of reach" in info["invalid_action"]


def test_episode_truncates_after_25_key_actions(env):
    obs, _ = env.reset(seed=3, options={"variation": 0})
    state = obs["robot_state"]
    stay = np.concatenate([state[14:17], state[17:21], [1.0, 0.0]])
    for k in range(25):
        *_, terminated, truncated, _ = env.step(stay)
        assert not terminated
        assert truncated == (k == 24)


def test_camera_observations():
    env = TaskEnv("push_buttons", cameras=("front", "wrist"), image_size=64)
    obs, _ = env.reset(seed=0)
    assert obs["front_rgb"].shape == (64, 64, 3) and obs["wrist_depth"].shape == (64, 64)
    assert env.observation_space.contains(obs)
    env.close()
    with pytest.raises(ValueError, match="unknown cameras"):
        TaskEnv("push_buttons", cameras=("ceiling",))
