"""``eril diagnose`` on push_buttons with the scripted expert and a deliberately wrong copy of it."""

import numpy as np
import pytest

from eril.evaluate.diagnose import diagnose_episode, first_departure, rotation_error_deg, summarize
from eril.sim.rotations import quat_mul, wxyz_to_xyzw, xyzw_to_wxyz
from eril.tasks.env import TaskEnv

TASK = "push_buttons"


class ExpertPolicy:
    """The task's own waypoints with their flags; ``offset`` [m] added to key action ``wrong_k``."""

    def __init__(self, env: TaskEnv, wrong_k: int | None = None, offset=(0.0, 0.0, 0.0)):
        self.env, self.wrong_k, self.offset = env, wrong_k, np.asarray(offset)
        self.command = 1.0

    def reset(self) -> None:
        self.command = 1.0

    def select_action(self, observation, variation, k):
        waypoints = self.env.task.waypoints(self.env.sim)
        if k >= len(waypoints):
            return np.concatenate([observation["robot_state"][14:21], [1.0, 0.0]])
        wp = waypoints[k]
        pos, quat = wp.pose()
        if wp.gripper is not None:
            self.command = wp.gripper
        if k == self.wrong_k:
            pos = pos + self.offset
        return np.concatenate([pos, quat, [float(self.command > 0.5), float(wp.ignore_collisions)]])


@pytest.fixture(scope="module")
def env():
    return TaskEnv(TASK)


def test_the_expert_departs_from_itself_nowhere(env):
    d = diagnose_episode(env, ExpertPolicy(env), TASK, episode=0, seed=0)
    assert d.success and d.invalid_action is None
    assert d.departures and all(x.position_mm < 1e-6 and x.rotation_deg < 1e-3 for x in d.departures)
    assert not any(x.gripper_differs or x.collision_flag_differs for x in d.departures)
    assert first_departure(d) is None


def test_a_wrong_key_action_is_named_with_its_error(env):
    d = diagnose_episode(env, ExpertPolicy(env, wrong_k=1, offset=(0.0, 0.0, 0.03)), TASK, episode=0, seed=0)
    x = first_departure(d)
    assert x is not None and x.k == 1 and x.waypoint == d.departures[1].waypoint
    assert x.position_mm == pytest.approx(30.0, abs=1e-6)
    table = summarize([d], position_mm=10.0, rotation_deg=10.0)
    assert f"| 1 | {x.waypoint} | 1 | 30.0 / 30.0 |" in table
    if not d.success:
        assert f"k=1 {x.waypoint}: position: 1" in table


def test_rotation_error_ignores_the_half_turn_of_the_symmetric_hand():
    q = np.array([0.0, 1.0, 0.0, 0.0])  # xyzw: pointing down
    half_turn = wxyz_to_xyzw(quat_mul(xyzw_to_wxyz(q), np.array([0.0, 0.0, 0.0, 1.0])))
    assert rotation_error_deg(q, half_turn) == pytest.approx(0.0, abs=1e-6)
    tilt = wxyz_to_xyzw(quat_mul(xyzw_to_wxyz(q), np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])))
    assert rotation_error_deg(q, tilt) == pytest.approx(np.degrees(0.2), abs=1e-6)
