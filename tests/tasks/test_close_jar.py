"""close_jar: the lid rests on the neck, and only the target jar counts."""

import numpy as np
import pytest

from eril.tasks.close_jar import JAR_HEIGHT, LID_HALF_HEIGHT
from eril.tasks.demo import DemoRunner


@pytest.fixture(scope="module")
def runner():
    return DemoRunner("close_jar")


def drop_lid_on(runner, jar: str, offset=(0.0, 0.0)) -> np.ndarray:
    task, sim = runner.task, runner.sim
    top = task.body_pos(sim, jar) + [offset[0], offset[1], JAR_HEIGHT + LID_HALF_HEIGHT + 0.01]
    local = task.root_rotation().T @ (top - task.root_pos)
    task.place_free(sim, "lid", local)
    sim.forward()
    sim.settle(500)
    return task.body_pos(sim, "lid")


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.008, 0.0), (0.0, -0.008)])
def test_lid_dropped_on_the_target_jar_rests_on_its_neck(runner, offset):
    runner.reset(3, 7)
    target = f"jar{runner.task.target}"
    lid = drop_lid_on(runner, target, offset)
    rest = runner.task.body_pos(runner.sim, target)[2] + JAR_HEIGHT + LID_HALF_HEIGHT
    assert lid[2] == pytest.approx(rest, abs=0.002)  # on the neck, not fallen in or off
    assert runner.task.check_success(runner.sim)


def test_lid_on_the_other_jar_does_not_succeed(runner):
    runner.reset(4, 7)
    drop_lid_on(runner, f"jar{1 - runner.task.target}")
    assert not runner.task.check_success(runner.sim)
