"""reach_and_drag: the stick, not a weld, moves the cube, and only the drag solves the task."""

import numpy as np
import pytest

from eril.tasks.demo import DemoRecord, DemoRunner


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("reach_and_drag")


def test_cube_is_pushed_onto_the_target_by_the_stick(runner, monkeypatch):
    task, sim = runner.task, runner.sim
    assert "cube" not in task.graspable
    runner.reset(3, 0)
    start = task.body_pos(sim, "cube")
    all_waypoints = type(task).waypoints
    monkeypatch.setattr(task, "waypoints", lambda s: all_waypoints(task, s)[:-1])  # all but the drag
    runner.execute_waypoints(DemoRecord(task.name, 3, 0, 0, 1, False))
    assert task.is_grasped(sim, "stick")
    assert np.linalg.norm(task.body_pos(sim, "cube") - start) < 0.005, "the stick disturbed the cube before the drag"
    assert not task.check_success(sim)
    pos, quat = all_waypoints(task, sim)[-1].pose()
    sim.execute(np.concatenate([pos, quat, [0.0, 1.0]]))
    moved = task.root_rotation().T @ (task.body_pos(sim, "cube") - start)
    assert moved[1] < -0.2 and abs(moved[0]) < 0.02, f"cube moved {moved}"
    assert sim.data.xmat[task.body_id("cube")][8] > 0.99, "the cube tipped over"
    assert task.check_success(sim)
