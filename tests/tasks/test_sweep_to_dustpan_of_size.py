"""sweep_to_dustpan_of_size: the broom stands on its post, and the head pushes the dirt into one pan."""

import numpy as np
import pytest

from eril.tasks.demo import DemoRecord, DemoRunner


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("sweep_to_dustpan_of_size")


def test_broom_leans_on_its_post(runner):
    task, sim = runner.task, runner.sim
    runner.reset(0, 5)
    before = task.body_pos(sim, "broom")
    sim.settle(1000)  # 2 s
    assert np.linalg.norm(task.body_pos(sim, "broom") - before) < 1e-3
    assert sim.data.xmat[task.body_id("broom")][8] > 0.9999, "the broom head is not flat on the table"


@pytest.mark.parametrize("variation", [0, 1])
def test_dirt_goes_into_the_chosen_dustpan_only(runner, variation):
    task, sim = runner.task, runner.sim
    runner.reset(variation, 11)
    runner.execute_waypoints(DemoRecord(task.name, variation, 11, 11, 1, False))
    assert task.is_grasped(sim, "broom")
    assert task.dirt_in_dustpan(sim, variation) == 5
    assert task.dirt_in_dustpan(sim, 1 - variation) == 0
    for i in range(5):  # pushed by contact: the dirt is not held and lies low, inside the pan
        assert not task.is_grasped(sim, f"dirt{i}")
        assert task.body_pos(sim, f"dirt{i}")[2] < task.root_pos[2] + 0.03
