"""Every failure inside one key action ends that episode as an invalid action, never the process.

The issue: toppra found no time-parameterisation for a policy's path, ``TimingError`` escaped
``TaskEnv.step`` and killed the evaluation (and, on resume, again at the same episode).
Each test drives a real episode into one kind of failure and checks that it is recorded, with
its type and message, in ``info["invalid_action"]`` (and, for collection, in the demo record).
"""

import mink.exceptions
import numpy as np
import pytest
import toppra.algorithm

from eril.errors import InvalidActionError
from eril.sim import executor, motion
from eril.sim.timing import TimingError
from eril.tasks.demo import DemoRunner
from eril.tasks.env import TaskEnv


@pytest.fixture(scope="module")
def env():
    env = TaskEnv("push_buttons")
    yield env
    env.close()


def first_action(env, ignore_collisions: float = 1.0) -> np.ndarray:
    """The demo's first waypoint as a key action: a real motion of the arm."""
    pos, quat = env.task.waypoints(env.sim)[0].pose()
    return np.concatenate([pos, quat, [1.0, ignore_collisions]])


def step_first(env, action=None, after_reset=None):
    env.reset(seed=0, options={"variation": 0})
    if after_reset is not None:
        after_reset()
    action = first_action(env) if action is None else action
    obs, reward, terminated, truncated, info = env.step(action)
    assert terminated and not truncated and reward == 0.0 and not info["success"]
    assert info["work"] == 0.0 and info["motion"] == "invalid"
    assert obs["robot_state"].shape == (21,)  # the episode ends with a valid observation
    return info


def test_timing_error_is_an_invalid_action():
    assert issubclass(TimingError, InvalidActionError)


def test_toppra_without_a_solution_ends_only_the_episode(env, monkeypatch):
    monkeypatch.setattr(toppra.algorithm.TOPPRA, "compute_trajectory", lambda self, *a, **k: None)
    info = step_first(env)
    assert info["invalid_action"].startswith("TimingError: toppra found no feasible time-parameterisation")


def test_toppra_raising_is_converted_to_a_timing_error(env, monkeypatch):
    def explode(self, *args, **kwargs):
        raise ValueError("qpOASES: infeasible")

    monkeypatch.setattr(toppra.algorithm.TOPPRA, "compute_trajectory", explode)
    info = step_first(env)
    assert info["invalid_action"].startswith("TimingError: toppra failed")
    assert "ValueError: qpOASES: infeasible" in info["invalid_action"]


def test_unreachable_target_is_an_ik_failure(env):
    far = np.array([0.7, 0.5, 0.62, 1, 0, 0, 0, 1, 0])  # beyond the Panda's reach: real IK fails
    info = step_first(env, far)
    assert info["invalid_action"].startswith("InvalidActionError:") and "out of reach" in info["invalid_action"]


def test_ik_library_exception_ends_only_the_episode(env, monkeypatch):
    def broken(self, *args, **kwargs):
        raise mink.exceptions.NoSolutionFound("osqp")

    monkeypatch.setattr(executor.InverseKinematics, "solve", broken)
    info = step_first(env)
    assert info["invalid_action"].startswith("NoSolutionFound:")


def test_planner_exception_ends_only_the_episode(env, monkeypatch):
    # The straight line is refused, so the collision-checked planner (OMPL) must run; it fails.
    monkeypatch.setattr(motion.MotionChooser, "_linear_path", lambda self, *a: (None, "forced"))

    def planner_crash(*args, **kwargs):
        raise RuntimeError("OMPL: the state space is empty")

    monkeypatch.setattr(motion, "plan_to_any", planner_crash)
    env.reset(seed=0, options={"variation": 0})
    info = step_first(env, first_action(env, ignore_collisions=0.0))
    assert info["invalid_action"] == "RuntimeError: OMPL: the state space is empty"


def test_unstable_physics_ends_only_the_episode(env):
    # A real instability: a non-finite joint velocity injected at the first control tick.
    def inject():
        env.sim.on_tick = lambda: env.sim.data.qvel.__setitem__(0, np.nan)

    try:
        info = step_first(env, after_reset=inject)
    finally:
        env.sim.on_tick = None
    assert info["invalid_action"].startswith("SimulationError: the simulation became unstable")
    env.reset(seed=0, options={"variation": 0})  # and the env is usable again
    assert np.isfinite(env.sim.data.qvel).all()


def test_collection_retries_and_records_a_timing_failure(monkeypatch):
    monkeypatch.setattr(toppra.algorithm.TOPPRA, "compute_trajectory", lambda self, *a, **k: None)
    record = DemoRunner("push_buttons").run(0, seed=1, max_attempts=2)
    assert not record.success and record.attempts == 2
    assert record.failure.startswith("TimingError: toppra found no feasible")


def test_collection_survives_a_library_exception(monkeypatch):
    def broken(self, *args, **kwargs):
        raise mink.exceptions.NoSolutionFound("osqp")

    monkeypatch.setattr(executor.InverseKinematics, "solve", broken)
    record = DemoRunner("push_buttons").run(0, seed=1, max_attempts=1)
    assert not record.success and record.failure.startswith("NoSolutionFound:")


def test_a_broken_caller_hook_is_not_hidden_as_a_failed_demo():
    # A failure of the caller's own code (e.g. the camera renderer) must surface, not turn every
    # demo into a recorded failure (a dataset with 0 % success and no error).
    def broken_camera(k):
        raise RuntimeError("EGL: no display")

    with pytest.raises(RuntimeError, match="EGL: no display"):
        DemoRunner("push_buttons").run(0, seed=1, max_attempts=3, before_action=broken_camera)
